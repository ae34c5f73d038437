# Copyright 2026 The prs3_calibration authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Identification of the 12 parameters from singular readings (DESIGN.md section 4).

Levenberg-Marquardt (scipy.optimize.least_squares, MINPACK) on the residuals
predicted - measured singular reading, with the analytic envelope Jacobian and fold solves
warm-started from the previous iterate. Optional priors, fixed parameters and absolute height
references make the problem observable; the result carries the covariance, condition number and
the weakest parameter combination so that a user sees how far to trust it.
"""

from dataclasses import dataclass, field
import math

import numpy as np
from prs3_calibration.core.gauge import gauge_held_names, gauge_representative
from prs3_calibration.core.kinematics import forward_kinematics, KinematicsError
from prs3_calibration.core.model import KinematicParameters, parameter_index, PARAMETER_NAMES
from prs3_calibration.core.models import model_named, model_of_vector
from prs3_calibration.core.singularity import LOCKED_JOINTS, solve_folds
from scipy.optimize import least_squares
import yaml

#: Reading weight (m) used when the encoder noise is unknown; the covariance is then scaled
#: by the reduced chi-square of the fit.
UNKNOWN_NOISE_SCALE = 1e-6
#: Condition number (column-scaled weighted Jacobian) above which a result carries a warning.
CONDITION_WARNING = 1e4
#: Condition number beyond which the problem counts as rank-deficient (no covariance).
RANK_DEFICIENT_CONDITION = 1e10
#: Smallest reading noise (m) assumed when it is estimated from the fit (no encoder resolves
#: finer), so that noise-free data do not make every rounding error an outlier.
UNRESOLVED_NOISE = 1e-9
#: |studentised residual| / sigma above which a reading is reported as not reproducible.
OUTLIER_SIGMA = 6.0
#: Prior standard deviation (m) below which a prior on a d0 counts as a homing reference.
HOMING_PRIOR_STD = 1e-5
_D0_NAMES = ('d01', 'd02', 'd03')


class CalibrationError(ValueError):
    """The calibration cannot be run on these inputs; the message says why."""


@dataclass(frozen=True, eq=False)
class Reading:
    """
    One singular reading: `released` joint (0, 1, 2) and all three encoder readings `q` (m).

    `q[released]` is the singular reading; the two others are the locked readings.
    """

    released: int
    q: np.ndarray

    def __post_init__(self):
        released = self.released
        if isinstance(released, (bool, np.bool_)) or not isinstance(released, (int, np.integer)):
            raise ValueError(f'reading released joint must be an integer 0, 1 or 2, got '
                             f'{released!r}')
        if not 0 <= released <= 2:
            raise ValueError(f'reading released joint must be 0, 1 or 2, got {released}')
        try:
            q = np.array(self.q, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'reading q must be 3 numbers (m), got {self.q!r}') from None
        if q.shape != (3,):
            raise ValueError(f'reading q must have 3 entries (m), got shape {q.shape}')
        if not np.all(np.isfinite(q)):
            raise ValueError(f'reading q must be finite (m), got {q.tolist()}')
        q.setflags(write=False)
        object.__setattr__(self, 'released', int(released))
        object.__setattr__(self, 'q', q)

    def __eq__(self, other):
        if not isinstance(other, Reading):
            return NotImplemented
        return self.released == other.released and bool(np.array_equal(self.q, other.q))

    __hash__ = None

    @property
    def q_locked(self):
        """Return the two locked readings (m) in increasing joint order."""
        return self.q[list(LOCKED_JOINTS[self.released])]

    @property
    def value(self):
        """Return the singular reading (m)."""
        return float(self.q[self.released])

    def to_dict(self):
        """Return a JSON-ready dict {'released': int, 'q': [m, m, m]}."""
        return {'released': self.released, 'q': [float(v) for v in self.q]}

    @classmethod
    def from_dict(cls, data):
        """Build a reading from {'released': ..., 'q': [...]} (other keys are metadata)."""
        if not isinstance(data, dict) or 'released' not in data or 'q' not in data:
            raise ValueError('reading must be a mapping with keys "released" and "q"')
        return cls(data['released'], data['q'])


@dataclass(frozen=True)
class HeightReference:
    """
    An absolute observation: platform-centre height `z` (m) measured at readings `q` (m).

    `std` is the measurement's standard deviation (m), > 0.
    """

    q: np.ndarray
    z: float
    std: float

    def __post_init__(self):
        q = np.array(self.q, dtype=float)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ValueError(f'height reference q must be 3 finite readings (m), got {self.q!r}')
        if not math.isfinite(self.z):
            raise ValueError(f'height reference z must be finite (m), got {self.z!r}')
        if not (math.isfinite(self.std) and self.std > 0.0):
            raise ValueError(f'height reference std must be > 0 m, got {self.std!r}')
        object.__setattr__(self, 'q', q)


@dataclass
class CalibrationResult:
    """
    Outcome of :func:`calibrate` (SI units; 12-vectors in PARAMETER_NAMES order).

    `std_dev` and `covariance` are 0 for fixed parameters; `correlation` is NaN there.
    `condition_number` is that of the column-scaled weighted Jacobian of the free parameters;
    `weak_direction` its weakest unit combination of parameters (12,). `rms_residual` (m) is
    the RMS of predicted - measured singular readings; `residuals` (N,) those differences (m).
    `reference` says what fixes the absolute height: 'fixed d0', 'prior d0', 'height
    reference' or 'none'.
    """

    parameters: KinematicParameters
    std_dev: np.ndarray
    covariance: np.ndarray
    correlation: np.ndarray
    condition_number: float
    weak_direction: np.ndarray
    rms_residual: float
    residuals: np.ndarray
    iterations: int
    success: bool
    message: str
    reference: str
    free: tuple
    readings_used: int
    warnings: list = field(default_factory=list)
    cost_history: list = field(default_factory=list)


def describe_direction(direction, names=PARAMETER_NAMES, count=4):
    """Return a readable 'c1 name1 + c2 name2 ...' for the largest entries of a unit vector."""
    order = np.argsort(-np.abs(direction))[:count]
    return ' '.join(f'{direction[i]:+.2f} {names[i]}' for i in order)


def _check_names(names, what, model=None):
    names = tuple(names)
    for name in names:
        # raises naming the unknown parameter
        (parameter_index if model is None else model.parameter_index)(name)
    if len(set(names)) != len(names):
        raise CalibrationError(f'{what}: a parameter is named twice: {", ".join(names)}')
    return names


def _as_readings(readings):
    out = []
    for n, reading in enumerate(readings):
        if isinstance(reading, Reading):
            out.append(reading)
            continue
        try:
            out.append(Reading.from_dict(reading) if isinstance(reading, dict)
                       else Reading(*reading))
        except (TypeError, ValueError) as error:
            raise CalibrationError(f'reading {n}: {error}') from None
    return out


class _Problem:
    """Residuals and Jacobian of one calibration, with warm-started fold solves."""

    def __init__(self, readings, initial, free, priors, references, noise_std, progress):
        self.model = initial.model
        self.released = np.array([r.released for r in readings])
        self.q_locked = np.array([r.q_locked for r in readings])
        self.measured = np.array([r.value for r in readings])
        self.initial = initial.as_vector()
        self.free = np.array([self.model.parameter_index(n) for n in free], dtype=int)
        self.priors = priors
        self.references = list(references)
        self.sigma = UNKNOWN_NOISE_SCALE if noise_std is None else float(noise_std)
        self.noise_known = noise_std is not None
        self.progress = progress
        self.folds = None
        self.cache = {}
        self.iteration = 0
        self.cost_history = []

    def full(self, x):
        k = self.initial.copy()
        k[self.free] = x
        return k

    def evaluate(self, x):
        """Return (residual vector, Jacobian wrt x) at x, cached by value."""
        key = np.asarray(x, dtype=float).tobytes()
        if key in self.cache:
            return self.cache[key]
        k = self.full(x)
        params = self.model.parameters(k)
        folds = solve_folds(params, self.released, self.q_locked, warm=self.folds)
        self.folds = folds
        residual, jac = observation_system(k, folds, self.measured, self.sigma, self.priors,
                                           self.references)
        result = residual, jac[:, self.free]
        self.cache = {key: result}
        return result

    def fun(self, x):
        try:
            residual = self.evaluate(x)[0]
        except (KinematicsError, ValueError):
            # Outside the parameters' valid range or no fold: a large cost makes LM step back.
            return np.full(self.rows, 1e6)
        return residual

    def jac(self, x):
        residual, jac = self.evaluate(x)
        self.iteration += 1
        cost = 0.5 * float(residual @ residual)
        self.cost_history.append(cost)
        if self.progress is not None:
            rms = float(np.sqrt(np.mean((self.folds.q_star - self.measured) ** 2)))
            self.progress(self.iteration, cost, rms)
        return jac

    @property
    def rows(self):
        return self.measured.size + len(self.priors) + len(self.references)


def observation_system(k, folds, measured, sigma, priors, references):
    """
    Return the weighted residuals (rows,) and Jacobian (rows, 12) of a calibration at k.

    Rows: the singular readings of `folds` against `measured` (m), weighted by the effective
    std sigma sqrt(1 + |dq*/dq_locked|^2) (errors in variables: the locked readings' noise
    propagates through the fold); then each prior {name: (value, std)}; then each
    HeightReference. Shared by calibrate() and planning.predict_accuracy().
    """
    scale = sigma * np.sqrt(1.0 + np.sum(folds.dq_dlocked ** 2, axis=1))
    rows = [(folds.q_star - measured) / scale]
    jacs = [folds.dq_dk / scale[:, None]]
    for name, (value, std) in priors.items():
        index = model_of_vector(k).parameter_index(name)
        rows.append(np.array([(k[index] - value) / std]))
        unit = np.zeros((1, k.size))
        unit[0, index] = 1.0 / std
        jacs.append(unit)
    for reference in references:
        z, dz = height_and_gradient(k, reference.q)
        rows.append(np.array([(z - reference.z) / reference.std]))
        jacs.append(dz[None, :] / reference.std)
    return np.concatenate(rows), np.vstack(jacs)


def height_and_gradient(k, q, step=1e-7):
    """
    Return the platform-centre height (m) at readings q and its gradient wrt k (12,).

    Central differences: each costs one FDS (no nested fold solve), accurate to ~1e-9.
    """
    def height(vector):
        return float(forward_kinematics(model_of_vector(vector).parameters(vector),
                                        q).position[2])
    gradient = np.empty(k.size)
    for i in range(k.size):
        dk = np.zeros(k.size)
        dk[i] = step
        gradient[i] = (height(k + dk) - height(k - dk)) / (2.0 * step)
    return height(k), gradient


def _reference_kind(fixed, priors, references):
    if any(name in fixed for name in _D0_NAMES):
        return 'fixed d0'
    if any(name in _D0_NAMES and std <= HOMING_PRIOR_STD for name, (_, std) in priors.items()):
        return 'prior d0'
    if references:
        return 'height reference'
    return 'none'


def calibrate(readings, initial, fixed=(), priors=None, references=(), noise_std=None,
              progress=None, max_iterations=100, model='12'):
    """
    Identify the kinematic parameters from singular readings by Levenberg-Marquardt.

    `readings`: :class:`Reading` objects (or (released, q) pairs / dicts). `initial`: the
    KinematicParameters to start from (e.g. nominal). `fixed`: names held at `initial`.
    `priors`: {name: (value, std)} (m or rad). `references`: :class:`HeightReference` items.
    `noise_std`: reading noise (m); residuals are weighted for the locked readings' noise
    too (errors in variables); with it the covariance is absolute, without it (None) it is
    scaled by the fit's reduced chi-square, i.e. the noise is estimated from the residuals.
    `progress(iteration, cost, rms_m)` is called once per LM iteration; `max_iterations`
    bounds them (as 2 x max_iterations residual evaluations, an LM iteration costing one or
    two). Returns :class:`CalibrationResult`; raises CalibrationError when the inputs cannot
    be calibrated (too few readings, readings the model cannot produce near `initial`,
    unknown names). `model` '12' or 'extended' (docs/design.md section 8): a 12-parameter
    `initial` is embedded in the extended model, whose gauge is held by the convention of
    core.gauge (its 15 held parameters at `initial`'s gauge representative); the result's
    parameters are then that model's.
    """
    try:
        model = model_named(model)
        initial = model.embed(initial)
    except ValueError as error:
        raise CalibrationError(str(error)) from None
    gauge = gauge_held_names(model)
    if gauge:
        initial = gauge_representative(initial, reference=initial)
    readings = _as_readings(readings)
    priors = dict(priors or {})
    try:
        fixed = _check_names(fixed, 'fixed', model)
        _check_names(priors, 'priors', model)
    except ValueError as error:
        raise CalibrationError(str(error)) from None
    for name, prior in priors.items():
        try:
            value, std = (float(v) for v in prior)
        except (TypeError, ValueError):
            raise CalibrationError(f'prior {name}: expected (value, std), got {prior!r}') from None
        if not (math.isfinite(value) and math.isfinite(std) and std > 0.0):
            raise CalibrationError(f'prior {name}: value must be finite and std > 0, got '
                                   f'{prior!r}')
        priors[name] = (value, std)
    if noise_std is not None and not (math.isfinite(noise_std) and noise_std > 0.0):
        raise CalibrationError(f'noise_std must be > 0 m or None, got {noise_std!r}')
    references = list(references)
    free = tuple(n for n in model.parameter_names if n not in fixed and n not in gauge)
    rows = len(readings) + len(priors) + len(references)
    if rows < len(free):
        raise CalibrationError(
            f'{len(readings)} readings (+{len(priors)} priors, +{len(references)} references) '
            f'for {len(free)} free parameters: need at least {len(free)} observations')
    problem = _Problem(readings, initial, free, priors, references, noise_std, progress)
    x0 = initial.as_vector()[problem.free]
    try:
        problem.evaluate(x0)
    except KinematicsError as error:
        raise CalibrationError(_unproducible(readings, initial, error)) from None
    solution = least_squares(problem.fun, x0, jac=problem.jac, method='lm', x_scale='jac',
                             ftol=1e-15, xtol=1e-15, gtol=1e-15,
                             max_nfev=2 * max_iterations)
    return _summarise(problem, solution, readings, initial, fixed, priors, references, free,
                      gauge)


def _unproducible(readings, params, error):
    bad = []
    for n, reading in enumerate(readings):
        try:
            solve_folds(params, reading.released, reading.q_locked)
        except KinematicsError:
            bad.append(n)
    return (f'readings {bad} cannot be produced by the initial parameters (no singular '
            f'reading for their locked readings): {error}')


def _summarise(problem, solution, readings, initial, fixed, priors, references, free,
               gauge=()):
    x = solution.x
    warnings = []
    try:
        residual, jac = problem.evaluate(x)
    except (KinematicsError, ValueError) as error:
        raise CalibrationError(f'calibration ended at invalid parameters: {error}') from None
    params = problem.model.parameters(problem.full(x))
    size, names = problem.model.size, problem.model.parameter_names
    differences = problem.folds.q_star - problem.measured
    n_rows, n_free = jac.shape
    column_norm = np.linalg.norm(jac, axis=0)
    column_norm[column_norm == 0.0] = 1.0
    _, singular, vt = np.linalg.svd(jac / column_norm, full_matrices=False)
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else math.inf
    weak = np.zeros(size)
    weak[problem.free] = vt[-1] / column_norm
    weak /= np.linalg.norm(weak)
    covariance = np.zeros((size, size))
    rank_deficient = not condition < RANK_DEFICIENT_CONDITION
    if not rank_deficient:
        inverse = np.linalg.inv(jac.T @ jac)
        if not problem.noise_known:
            dof = n_rows - n_free
            chi2 = float(residual @ residual)
            inverse *= chi2 / dof if dof > 0 else math.nan
            if dof <= 0:
                warnings.append('as many observations as free parameters: no noise estimate, '
                                'standard deviations unknown (NaN)')
        covariance[np.ix_(problem.free, problem.free)] = inverse
    else:
        covariance[np.ix_(problem.free, problem.free)] = math.inf
    std_dev = np.sqrt(np.diag(covariance))
    with np.errstate(invalid='ignore', divide='ignore'):
        correlation = covariance / np.outer(std_dev, std_dev)
    if condition > CONDITION_WARNING:
        warnings.append(f'ill-conditioned problem (condition number {condition:.3g}); weakest '
                        f'parameter combination: {describe_direction(weak, names)}')
    reference = _reference_kind(fixed, priors, references)
    if gauge:
        reference = 'gauge convention'
        warnings.append('extended model: the base and platform frames are those of the gauge '
                        'convention (d01 held at its initial value); absolute accuracy in '
                        'an external frame needs an external registration (measured platform '
                        'points), which encoder-only readings cannot give')
    elif reference == 'none':
        warnings.append('no absolute reference (known d0 or height observation): the platform '
                        'height is weakly determined (common d0 shift)')
    success = bool(solution.success)
    message = solution.message if isinstance(solution.message, str) else str(solution.message)
    if not success:
        message = f'Levenberg-Marquardt did not converge: {message}'
    # A rank-deficient fit has no meaningful leverages, so outliers are not looked for there.
    suspects = [] if rank_deficient else _suspect_readings(residual, jac, len(readings),
                                                           problem.noise_known)
    if rank_deficient:
        success = False
        message = (f'rank-deficient problem (condition number {condition:.3g}): the readings '
                   f'do not determine {describe_direction(weak, names)}; add releases of other '
                   'joints and locked levels, or hold parameters fixed')
    elif suspects:
        success = False
        worst = ', '.join(f'{differences[i] * 1e6:+.1f} um' for i in suspects)
        message = (f'readings {suspects} cannot be reproduced by the model near the initial '
                   f'parameters (studentised residual > {OUTLIER_SIGMA:g} sigma: {worst}); '
                   'remove or re-measure them'
                   + (f', or free a held parameter ({", ".join(fixed)})' if fixed else ''))
    return CalibrationResult(
        parameters=params, std_dev=std_dev, covariance=covariance, correlation=correlation,
        condition_number=condition, weak_direction=weak,
        rms_residual=float(np.sqrt(np.mean(differences ** 2))), residuals=differences,
        iterations=problem.iteration, success=success, message=message, reference=reference,
        free=free, readings_used=len(readings), warnings=warnings,
        cost_history=list(problem.cost_history))


def _suspect_readings(residual, jac, count, noise_known, most=5):
    """
    Return up to `most` reading indices whose studentised residual exceeds OUTLIER_SIGMA.

    Studentising (r_i / sqrt(1 - h_ii), h the hat matrix) keeps a gross error from hiding
    behind the fit it has dragged along; the worst comes first. With the noise unknown, sigma
    is estimated robustly (1.4826 x median), never below UNRESOLVED_NOISE.
    """
    q, _ = np.linalg.qr(jac)
    leverage = np.clip(np.sum(q ** 2, axis=1), 0.0, 1.0 - 1e-12)
    studentised = np.abs(residual / np.sqrt(1.0 - leverage))[:count]
    sigma = 1.0 if noise_known else max(1.4826 * float(np.median(studentised)),
                                        UNRESOLVED_NOISE / UNKNOWN_NOISE_SCALE)
    order = np.argsort(-studentised)
    return [int(i) for i in order[:most] if studentised[i] > OUTLIER_SIGMA * sigma]


def load_references(path):
    """
    Load absolute references from YAML; return (priors dict, list of HeightReference).

    Layout (m, rad)::

        priors:                      # e.g. a homing reference for d01
          d01: {value: 0.102, std: 1.0e-6}
        heights:                     # platform-centre heights measured at encoder triples
          - {q: [0.25, 0.26, 0.27], z: 0.392, std: 2.0e-6}

    Raises ValueError naming the file and the malformed entry.
    """
    try:
        with open(path) as stream:
            data = yaml.safe_load(stream)
    except OSError as error:
        raise ValueError(f'cannot read reference file {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ValueError(f'{path}: not valid YAML: {error}') from None
    data = {} if data is None else data
    if not isinstance(data, dict) or set(data) - {'priors', 'heights'}:
        raise ValueError(f'{path}: expected a mapping with keys "priors" and/or "heights"')
    priors = {}
    for name, entry in (data.get('priors') or {}).items():
        try:
            parameter_index(name)
            priors[name] = (float(entry['value']), float(entry['std']))
        except (TypeError, KeyError, ValueError) as error:
            raise ValueError(f'{path}: priors.{name}: expected {{value, std}} for a known '
                             f'parameter ({error})') from None
        if not priors[name][1] > 0.0:
            raise ValueError(f'{path}: priors.{name}.std must be > 0')
    heights = []
    for n, entry in enumerate(data.get('heights') or []):
        try:
            heights.append(HeightReference(entry['q'], float(entry['z']), float(entry['std'])))
        except (TypeError, KeyError, ValueError) as error:
            raise ValueError(f'{path}: heights[{n}]: expected {{q, z, std}} ({error})') from None
    return priors, heights
