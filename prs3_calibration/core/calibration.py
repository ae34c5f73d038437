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
Identification of the 12 parameters from singular readings (docs/design.md section 4).

Levenberg-Marquardt (scipy.optimize.least_squares, MINPACK) on the residuals
predicted - measured singular reading, with the analytic envelope Jacobian and fold solves
warm-started from the previous iterate. Optional priors, fixed parameters and absolute
references (measured platform points, core.references) make the problem observable; the result
carries the covariance, condition number and the weakest parameter combination so that a user
sees how far to trust it.
"""

from dataclasses import dataclass, field
import math

import numpy as np
from prs3_calibration.core.gauge import gauge_representative
from prs3_calibration.core.kinematics import KinematicsError
from prs3_calibration.core.model import KinematicParameters, parameter_index, PARAMETER_NAMES
from prs3_calibration.core.model_lookup import model_named, model_of_vector
from prs3_calibration.core.readings import Reading
from prs3_calibration.core.references import absolute_reference, D0_NAMES, gauge_held
from prs3_calibration.core.references import HeightReference, PointReference
from prs3_calibration.core.references import reference_row_count, reference_rows
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.core.threads import one_blas_thread
from scipy.optimize import least_squares, OptimizeResult
import scipy.stats

#: Reading weight (m) used when the encoder noise is unknown; the covariance is then scaled
#: by the reduced chi-square of the fit.
UNKNOWN_NOISE_SCALE = 1e-6
#: Residual (m) given to a reading the trial parameters cannot produce (no singular reading).
UNPRODUCIBLE_RESIDUAL = 0.1
#: Condition number (column-scaled weighted Jacobian) above which a result carries a warning.
CONDITION_WARNING = 1e4
#: Condition number beyond which the problem counts as rank-deficient (no covariance).
RANK_DEFICIENT_CONDITION = 1e10
#: Smallest reading noise (m) assumed when it is estimated from the fit (no encoder resolves
#: finer), so that noise-free data do not make every rounding error an outlier.
UNRESOLVED_NOISE = 1e-9
#: |studentised residual| / sigma above which a reading is reported as not reproducible.
OUTLIER_SIGMA = 6.0
#: Significance level of the model-adequacy chi-square test: with the reading precision known,
#: a fit whose weighted residuals have a chi-square p-value below it is not a success. A robot
#: that matches the model is flagged with this probability (0.1 %).
ADEQUACY_SIGNIFICANCE = 1e-3
#: RMS residual (m) above which a fit of readings of unknown precision is never a success:
#: singular readings of a robot the model represents reproduce to micrometres (the detector's
#: fit RMS is a few micrometres at most), so tens of micrometres mean gross errors in the
#: readings or a robot the model cannot represent.
RESIDUAL_CEILING = 50e-6
#: Locked readings (m) closer than this count as one configuration when the robust fit counts
#: what its kept readings over-determine (repeats differ by encoder noise, plans by mm).
CONFIGURATION_TOLERANCE = 1e-4
#: Largest fraction of the readings the robust fit may set aside as gross errors; beyond it
#: the readings are inconsistent and the calibration fails.
MAX_EXCLUDED_FRACTION = 0.25
#: Default std (m) of the prior that holds the common height (mean d0) at the initial
#: parameters' value when no absolute reference fixes it: their stated tolerance.
DEFAULT_HEIGHT_PRIOR_STD = 1e-3
#: Solver status of a fit ended by its own convergence test (_Problem.converged), beside
#: scipy's least_squares statuses -1 .. 4.
STEP_CONVERGED = 5


class CalibrationError(ValueError):
    """The calibration cannot be run on these inputs; the message says why."""


@dataclass
class CalibrationResult:
    """
    Outcome of :func:`calibrate` (SI units; parameter vectors in the model's name order).

    `std_dev` and `covariance` are 0 for fixed parameters; `correlation` is NaN there.
    `condition_number` is that of the column-scaled weighted Jacobian of the free parameters;
    `weak_direction` its weakest unit combination of parameters. `residuals` (N,) are
    predicted - measured singular readings (m) of every reading at the final parameters (NaN
    where the final model cannot produce one), `rms_residual` (m) their RMS over the readings
    used. `excluded` lists (index, residual m) of the readings set aside as gross errors;
    `readings_used` counts the others. Model adequacy, when the reading precision is known:
    `chi2` of the weighted residuals, `dof` (rows - free parameters), `chi2_per_dof`,
    `adequacy_p_value` and `adequate` (True / False; None, with NaN figures, when the precision
    is unknown). `reference` says what fixes the absolute height: 'measured points' (height or
    point references measuring z), 'prior' (a tight d0 prior), 'held' (a d0 fixed at its
    initial value, or the initial height held to `height_prior_std`), 'gauge convention' (the
    extended model's frames by core.gauge, d01 held) or 'none'; `reference_note` what that
    leaves uncertain, including, when no point reference ties the frame, that absolute
    accuracy in an external frame needs an external registration (measured platform points).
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
    excluded: list = field(default_factory=list)
    chi2: float = math.nan
    dof: int = 0
    chi2_per_dof: float = math.nan
    adequacy_p_value: float = math.nan
    adequate: bool = None
    reference_note: str = ''
    solver_status: int = None


def solver_message(status, max_iterations=None):
    """
    Return the package's sentence for a scipy least_squares `status` (-1 .. 4) or ours (5).

    Statuses > 0 are convergence, 0 the evaluation limit, -1 an improper problem;
    STEP_CONVERGED (5) is the fit's own test (:meth:`_Problem.converged`).
    """
    limit = f' ({max_iterations} iterations)' if max_iterations is not None else ''
    sentences = {
        -1: 'did not converge: the solver refused the problem as posed (improper input)',
        0: f'did not converge: the iteration limit{limit} was reached; allow more iterations '
           'or start nearer the solution',
        1: 'converged: the gradient of the cost fell below the tolerance',
        2: 'converged: the cost stopped decreasing (relative change below the tolerance)',
        3: 'converged: the parameter step fell below the tolerance',
        4: 'converged: both the cost change and the parameter step fell below the tolerance',
        STEP_CONVERGED: 'converged: the next Gauss-Newton step is below '
                        f"{STEP_FRACTION:g} of the parameters' standard deviation",
    }
    try:
        return sentences[int(status)]
    except (KeyError, TypeError, ValueError):
        return f'did not converge: unknown solver status {status!r}'


def describe_direction(direction, names=PARAMETER_NAMES, count=4):
    """Return a readable 'c1 name1 + c2 name2 ...' for the largest entries of a unit vector."""
    order = np.argsort(-np.abs(direction))[:count]
    return ' '.join(f'{direction[i]:+.2f} {names[i]}' for i in order)


def _checked_names(names, what, model=None):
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

    def __init__(self, readings, sigma, initial, basis, priors, references, progress, counter):
        self.released = np.array([r.released for r in readings], dtype=int)
        self.q_locked = np.array([r.q_locked for r in readings]).reshape(-1, 2)
        self.measured = np.array([r.value for r in readings])
        self.sigma = np.asarray(sigma, dtype=float)
        self.model = initial.model
        self.initial = initial.as_vector()
        self.basis = basis
        self.priors = priors
        self.references = list(references)
        self.progress = progress
        self.counter = counter
        self.folds = None
        self.cache = {}

    def full(self, x):
        """Return the parameter vector k = initial + basis x (x = 0 at the start)."""
        return self.initial + self.basis @ x

    def evaluate(self, x):
        """Return (residual vector, Jacobian wrt x) at x, cached by value."""
        key = np.asarray(x, dtype=float).tobytes()
        if key in self.cache:
            return self.cache[key]
        k = self.full(x)
        params = self.model.parameters(k)
        folds = solve_folds(params, self.released, self.q_locked, warm=self.folds,
                            allow_invalid=True)
        self.folds = folds
        residual, jac = observation_system(k, folds, self.measured, self.sigma, self.priors,
                                           self.references)
        invalid = np.flatnonzero(~folds.valid)
        if invalid.size:
            # No singular reading here: a large, flat residual, so that one reading the
            # parameters cannot produce neither blocks a step nor pulls the fit.
            residual[invalid] = UNPRODUCIBLE_RESIDUAL / self.sigma[invalid]
            jac[invalid] = 0.0
        result = residual, jac @ self.basis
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
        self.counter['iterations'] += 1
        cost = 0.5 * float(residual @ residual)
        self.counter['costs'].append(cost)
        if self.progress is not None:
            rms = float(np.sqrt(np.nanmean((self.folds.q_star - self.measured) ** 2)))
            self.progress(self.counter['iterations'], cost, rms)
        if self.converged(residual, jac):
            raise _Converged(np.array(x, dtype=float), residual, jac)
        return jac

    def converged(self, residual, jac):
        """
        Return whether x is the fit: its Gauss-Newton step is below STEP_FRACTION of the std.

        In the metric of the information matrix the full Gauss-Newton step from x has length
        |J p| = |Q^T r| (J = QR), in units of the readings' precision; the parameters' std is
        one such unit, scaled by sqrt(chi2 / dof) when the precision is estimated from the
        fit (as here: the test must also hold when the stated precision is wrong). Rows of
        readings with no fold (flat, zero Jacobian) do not count in chi2.
        """
        count = self.measured.size
        usable = np.ones(residual.size, dtype=bool)
        usable[:count] = self.folds.valid
        dof = np.count_nonzero(usable) - jac.shape[1]
        if dof <= 0 or not np.all(np.isfinite(jac)):
            return False
        chi2 = float(residual[usable] @ residual[usable])
        q, _ = np.linalg.qr(jac[usable])
        step = float(np.linalg.norm(q.T @ residual[usable]))
        return step <= STEP_FRACTION * math.sqrt(chi2 / dof)

    @property
    def rows(self):
        return self.measured.size + len(self.priors) + reference_row_count(self.references)


class _Converged(Exception):
    """Raised from the Jacobian callback at a converged x (MINPACK has no stop callback)."""

    def __init__(self, x, residual, jac):
        super().__init__('converged')
        self.x, self.residual, self.jac = x, residual, jac


def observation_system(k, folds, measured, sigma, priors, references):
    """
    Return the weighted residuals (rows,) and Jacobian (rows, P) of a calibration at k (P,).

    Rows: the singular readings of `folds` against `measured` (m), weighted by the effective
    std sigma sqrt(1 + |dq*/dq_locked|^2) (errors in variables: the locked readings' noise
    propagates through the fold), `sigma` (m) one value or one per reading; then each prior
    {name: (value, std)}; then each measured coordinate of the references (core.references).
    Shared by calibrate() and planning.predict_accuracy().
    """
    k = np.asarray(k, dtype=float)
    scale = sigma * np.sqrt(1.0 + np.sum(folds.dq_dlocked ** 2, axis=1))
    rows = [(folds.q_star - measured) / scale]
    jacs = [folds.dq_dk / scale[:, None]]
    for name, (value, std) in priors.items():
        index = model_of_vector(k).parameter_index(name)
        rows.append(np.array([(k[index] - value) / std]))
        unit = np.zeros((1, k.size))
        unit[0, index] = 1.0 / std
        jacs.append(unit)
    residual, jac = reference_rows(k, references)
    rows.append(residual)
    jacs.append(jac)
    return np.concatenate(rows), np.vstack(jacs)


def _basis(free, hold_height, model):
    """
    Return the (P, n) map from fit coordinates to parameter changes, and the held direction.

    Each free parameter is a coordinate; holding the common height makes the last d0 follow
    the others (d03 = 3 mean(d0) - d01 - d02), so the mean d0 stays at its initial value.
    The held direction (P,) is the common d0 shift (None when nothing is held).
    """
    names = [n for n in free if not (hold_height and n == D0_NAMES[-1])]
    basis = np.zeros((model.size, len(names)))
    for column, name in enumerate(names):
        basis[model.parameter_index(name), column] = 1.0
        if hold_height and name in D0_NAMES:
            basis[model.parameter_index(D0_NAMES[-1]), column] = -1.0
    if not hold_height:
        return basis, None
    common = np.zeros(model.size)
    common[[model.parameter_index(n) for n in D0_NAMES]] = 1.0
    return basis, common


def _reading_sigma(readings, noise_std):
    """Return (sigma per reading (N,) m, precision known?, description of the source)."""
    count = len(readings)
    if noise_std is not None:
        return np.full(count, float(noise_std)), True, f'given noise_std {noise_std:.3g} m'
    stds = [r.std for r in readings]
    if count and all(s is not None for s in stds):
        return np.array(stds, dtype=float), True, 'per-reading std'
    return np.full(count, UNKNOWN_NOISE_SCALE), False, 'unknown'


def _checked_references(references):
    """Return `references` as a list; CalibrationError names an item of another type."""
    references = list(references)
    for n, reference in enumerate(references):
        if not isinstance(reference, (HeightReference, PointReference)):
            raise CalibrationError(f'references[{n}]: expected a HeightReference or '
                                   f'PointReference, got {type(reference).__name__}')
    return references


def _checked_priors(priors, model=None):
    priors = dict(priors or {})
    try:
        _checked_names(priors, 'priors', model)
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
    return priors


def _priors_in_gauge(priors, initial, gauge):
    """
    Return (priors, initial) of an extended-model fit: a d01 prior sets the gauge's d01.

    The gauge convention (core.gauge) holds the `gauge` names, d01 at a reference value, a
    homing value when there is one: a prior on a held d01 moves `initial` to the
    gauge-equivalent robot with that d01 and is not a residual row (held, it would only add its
    misfit to the chi-square). Priors on the other held parameters raise CalibrationError:
    the convention fixes them.
    """
    held = [n for n in priors if n in gauge and n != 'd01']
    if held:
        raise CalibrationError(f'priors on {", ".join(held)}: the extended model\'s gauge '
                               'convention holds them (core.gauge); give priors on d01 (a '
                               'homing value) or on the free parameters only')
    if 'd01' not in priors or 'd01' not in gauge:
        return priors, initial
    priors = dict(priors)
    value, _ = priors.pop('d01')
    return priors, gauge_representative(initial, reference=initial.replace(d01=value))


@one_blas_thread
def calibrate(readings, initial, fixed=(), priors=None, references=(), noise_std=None,
              progress=None, max_iterations=100, height_prior_std=DEFAULT_HEIGHT_PRIOR_STD,
              model='12'):
    """
    Identify the kinematic parameters from singular readings by Levenberg-Marquardt.

    `readings`: :class:`Reading` objects (or (released, q) pairs / dicts). `initial`: the
    KinematicParameters to start from (e.g. nominal). `fixed`: names held at `initial`.
    `priors`: {name: (value, std)} (m or rad). `references`: HeightReference / PointReference
    items (core.references; with the extended model a z coordinate frees d01 of the gauge).
    `noise_std`: reading noise (m); when None and every reading has a `std`, those are the
    precision. Residuals are weighted for the locked readings' noise too (errors in
    variables); with a known precision the covariance is absolute and a chi-square test
    (ADEQUACY_SIGNIFICANCE) decides whether the model fits; without it the covariance is
    scaled by the fit's reduced chi-square and a fit whose RMS residual exceeds
    RESIDUAL_CEILING fails. Readings with gross errors are found by a robust fit, set aside
    (at most MAX_EXCLUDED_FRACTION of them) and named in the result. `height_prior_std` (m,
    default DEFAULT_HEIGHT_PRIOR_STD = 1 mm; None to disable): without an absolute reference
    (references, a homing prior on a d0, a fixed d0), the common d0 is held at `initial`'s
    value by a prior of this std. `progress(iteration, cost, rms_m)` is called once per
    Jacobian evaluation; `max_iterations` bounds each fit (as 2 x max_iterations residual
    evaluations). Returns :class:`CalibrationResult`; raises CalibrationError when the inputs
    cannot be calibrated (no free parameter, too few readings, readings the model cannot
    produce near `initial`, unknown names). `model` '12' or 'extended' (docs/design.md
    section 8): a 12-parameter `initial` is embedded in the extended model, whose gauge is held
    by the convention of core.gauge (its 15 held parameters at `initial`'s gauge
    representative); the result's parameters are then that model's. Nothing is downgraded.
    """
    try:
        model = model_named(model)
        initial = model.embed(initial)
    except ValueError as error:
        raise CalibrationError(str(error)) from None
    readings = _as_readings(readings)
    try:
        fixed = _checked_names(fixed, 'fixed', model)
    except ValueError as error:
        raise CalibrationError(str(error)) from None
    references = _checked_references(references)
    gauge = gauge_held(model, fixed, references)
    if gauge:
        initial = gauge_representative(initial, reference=initial)
    priors = _checked_priors(priors, model)
    if gauge:
        priors, initial = _priors_in_gauge(priors, initial, gauge)
    if noise_std is not None and not (math.isfinite(noise_std) and noise_std > 0.0):
        raise CalibrationError(f'noise_std must be > 0 m or None, got {noise_std!r}')
    if height_prior_std is not None and not (math.isfinite(height_prior_std)
                                             and height_prior_std > 0.0):
        raise CalibrationError(f'height_prior_std must be > 0 m or None, got '
                               f'{height_prior_std!r}')
    free = tuple(n for n in model.parameter_names if n not in fixed and n not in gauge)
    if not free:
        raise CalibrationError(f'all {model.size} parameters are fixed: nothing to '
                               'calibrate; hold fewer of ' + ' '.join(model.parameter_names))
    reference, note, hold_height = absolute_reference(model, fixed, priors, references,
                                                      height_prior_std)
    basis, held_direction = _basis(free, hold_height, model)
    n_free = basis.shape[1]
    reference_rows_count = reference_row_count(references)
    if len(readings) + len(priors) + reference_rows_count < n_free:
        raise CalibrationError(
            f'{len(readings)} readings (+{len(priors)} priors, +{reference_rows_count} '
            f'reference coordinates) for {n_free} free parameters: need at least {n_free} '
            'observations')
    sigma, precision_known, precision_source = _reading_sigma(readings, noise_std)
    counter = {'iterations': 0, 'costs': []}

    def problem_of(kept, previous=None):
        problem = _Problem([readings[i] for i in kept], sigma[kept], initial, basis, priors,
                           references, progress, counter)
        if previous is not None and previous.folds is not None:
            # Warm-start the kept readings' folds from the previous fit's.
            mask = np.isin(previous.kept, kept)
            problem.folds = type(previous.folds)(*(
                getattr(previous.folds, name)[mask]
                for name in previous.folds.__dataclass_fields__))
        problem.kept = kept
        return problem

    kept = np.arange(len(readings))
    problem = problem_of(kept)
    x0 = np.zeros(n_free)
    try:
        problem.evaluate(x0)
    except KinematicsError as error:
        raise CalibrationError(_unproducible(readings, initial, error)) from None
    solution = _least_squares(problem, x0, max_iterations)
    screen = _Screen(problem, solution, precision_known)
    if not screen.rank_deficient and (screen.suspects.size
                                      or not _consistent(problem, solution, precision_known)):
        kept, problem, solution = _set_aside_gross_errors(
            problem, solution, kept, problem_of, precision_known, max_iterations,
            len(readings))
    context = _Context(readings, initial, fixed, priors, references, free, reference, note,
                       precision_known, precision_source, counter, max_iterations,
                       held_direction, height_prior_std)
    return _summarise(problem, solution, kept, context)


@dataclass(frozen=True)
class _Context:
    """What _summarise needs besides the final fit."""

    readings: list
    initial: KinematicParameters
    fixed: tuple
    priors: dict
    references: list
    free: tuple
    reference: str
    reference_note: str
    precision_known: bool
    precision_source: str
    counter: dict
    max_iterations: int
    held_direction: np.ndarray
    height_prior_std: float


#: Scales (m, rad) of the fit coordinates in the LM trust region: the tolerance to which
#: initial parameters are typically known.
STEP_SCALE = (1e-3, math.radians(0.1))
#: An LM fit ends when its last step is below this fraction of the parameters' std.
STEP_FRACTION = 1e-3
#: MINPACK xtol: a trust radius of 1e-10 STEP_SCALE (1e-13 m), far below any std, is met
#: only where rounding stops the cost from decreasing (noise-free readings).
FLOOR_XTOL = 1e-10


def _least_squares(problem, x0, max_iterations):
    """
    Run one Levenberg-Marquardt fit of `problem` from x0.

    Fit coordinates are scaled by STEP_SCALE, so the first trust region (100 scale units)
    lets Gauss-Newton take the few-millimetre steps from nominal at once. The fit ends at
    the first x whose next Gauss-Newton step, in the metric of the information matrix, is
    below STEP_FRACTION of the parameters' standard deviation (:meth:`_Problem.converged`,
    tested at each Jacobian evaluation: status STEP_CONVERGED). MINPACK's own ftol test says
    nearly the same (predicted relative cost reduction |J p|^2 / |r|^2 <= ftol, |r|^2 = chi2 ~
    dof at the minimum, so ftol = STEP_FRACTION^2 / dof), but only after a step was taken
    and its cost compared, which at the rounding floor of the cost takes one to three more
    fold solves. xtol only ends fits at the rounding floor (noise-free readings).
    """
    names = problem.model.parameter_names
    scale = np.array([STEP_SCALE[1] if names[i] in problem.model.angle_names else STEP_SCALE[0]
                      for i in np.argmax(problem.basis, axis=0)])
    dof = max(problem.rows - problem.basis.shape[1], 1)
    try:
        return least_squares(problem.fun, x0, jac=problem.jac, method='lm', x_scale=scale,
                             ftol=max(STEP_FRACTION ** 2 / dof, 1e-15), xtol=FLOOR_XTOL,
                             gtol=1e-15, max_nfev=2 * max_iterations)
    except _Converged as stop:
        return OptimizeResult(x=stop.x, fun=stop.residual, jac=stop.jac,
                              cost=0.5 * float(stop.residual @ stop.residual),
                              status=STEP_CONVERGED, success=True,
                              message=solver_message(STEP_CONVERGED))


class _Screen:
    """Studentised residuals of a fit's readings and those beyond OUTLIER_SIGMA robust sigma."""

    def __init__(self, problem, solution, precision_known):
        residual, jac = problem.evaluate(solution.x)
        count = problem.measured.size
        norms = np.linalg.norm(jac, axis=0)
        norms[norms == 0.0] = 1.0
        singular = np.linalg.svd(jac / norms, compute_uv=False)
        self.rank_deficient = not (singular[-1] > 0
                                   and singular[0] / singular[-1] < RANK_DEFICIENT_CONDITION)
        q, _ = np.linalg.qr(jac)
        leverage = np.clip(np.sum(q ** 2, axis=1), 0.0, 1.0 - 1e-12)
        self.studentised = np.abs(residual / np.sqrt(1.0 - leverage))[:count]
        self.scale = robust_scale(self.studentised, precision_known)
        order = np.argsort(-self.studentised)
        self.suspects = order[self.studentised[order] > OUTLIER_SIGMA * self.scale]


def robust_scale(weighted_residuals, precision_known):
    """
    Return a robust sigma (weighted units) of residuals: 1.4826 x median |r|, floored.

    The floor is the stated precision (1) when it is known, else UNRESOLVED_NOISE: no
    encoder resolves finer, so noise-free data do not make rounding errors outliers.
    """
    floor = 1.0 if precision_known else UNRESOLVED_NOISE / UNKNOWN_NOISE_SCALE
    values = np.abs(np.asarray(weighted_residuals, dtype=float))
    return max(1.4826 * float(np.median(values)), floor) if values.size else floor


def _set_aside_gross_errors(problem, solution, kept, problem_of, precision_known,
                            max_iterations, total):
    """
    Return (kept indices, problem, solution) after setting aside readings with gross errors.

    A robust pass (a least-trimmed-squares fit, :func:`_trimmed_fit`) finds a fit the bulk
    of the readings agree on, from the fit of all and from the initial parameters;
    :func:`_settle` then sets aside the readings that fit does not
    reproduce. As several subsets can be consistent on a plan with few distinct
    configurations, the readings set aside are offered back one by one, the best reproduced
    first: one the others stay consistent with rejoins them (the most readings kept wins).
    The set-aside stands only if the readings kept are consistent (:func:`_consistent`): a
    misfit that setting readings aside does not remove is the model's (or the readings' as a
    whole), and is reported as such on the fit of all. Setting aside more than
    MAX_EXCLUDED_FRACTION of the readings is refused: the fit on all is returned.
    """
    limit = int(math.floor(MAX_EXCLUDED_FRACTION * total))
    whole, start = problem, (kept, problem, solution)
    try:
        starts = (solution.x, np.zeros_like(solution.x))
        x = _trimmed_fit(whole, starts, kept, problem_of, total - limit, max_iterations)
        fit = _settle(whole, x, kept, problem_of, precision_known, max_iterations, limit)
        if fit is None or not _consistent(fit[1], fit[2], precision_known):
            return start
        for _ in range(limit):
            kept, problem, solution = fit
            if kept.size == total:
                break
            aside = np.setdiff1d(start[0], kept)
            residual = np.abs(whole.evaluate(solution.x)[0][:total])
            for reading in aside[np.argsort(residual[aside], kind='stable')]:
                trial = problem_of(np.union1d(kept, [reading]), whole)
                trial_solution = _least_squares(trial, solution.x, max_iterations)
                if _consistent(trial, trial_solution, precision_known):
                    fit = _settle(whole, trial_solution.x, trial.kept, problem_of,
                                  precision_known, max_iterations, limit)
                    break
            if fit is None or fit[0].size <= kept.size or not _consistent(
                    fit[1], fit[2], precision_known):
                fit = kept, problem, solution
                break
    except (KinematicsError, ValueError):
        return start           # the robust fit left the valid range
    kept, problem, solution = fit
    if kept.size == total or not _redundant(whole, kept, problem.basis.shape[1]):
        return start
    return kept, problem, solution


def _configurations(problem, rows):
    """Return the number of distinct configurations among `problem`'s readings `rows`."""
    cells = np.round(problem.q_locked[rows] / CONFIGURATION_TOLERANCE)
    return len({(int(j), *cell) for j, cell in zip(problem.released[rows], cells)})


def _redundant(whole, kept, n_free):
    """
    Return whether the readings kept still over-determine the model as a robust fit needs.

    A trimmed fit can only tell gross errors from the bulk while the bulk's distinct
    configurations outnumber (all distinct configurations + free parameters) / 2, the
    breakdown bound of least trimmed squares: with fewer, dropping the configurations a model
    cannot follow leaves a fit that is exact only for want of readings to contradict it (a
    12-configuration plan, 11 free parameters: any 11 fit exactly). Repeats of one
    configuration count once: they check each other, not the model.
    """
    everything = np.arange(whole.measured.size)
    index = np.searchsorted(whole.kept, kept)
    return 2 * _configurations(whole, index) >= _configurations(whole, everything) + n_free + 1


def _settle(whole, x, kept, problem_of, precision_known, max_iterations, limit, rounds=5):
    """
    Return (kept, problem, solution) once the readings a fit reproduces no longer change.

    From parameters x, every reading of `whole` beyond OUTLIER_SIGMA robust sigma at the
    current fit is set aside (with the precision unknown, only those also beyond
    RESIDUAL_CEILING) and the others, including any set aside before that the fit now
    reproduces, are refitted by a plain LM. None when more than `limit` would be set aside.
    """
    total = whole.measured.size
    problem, solution = None, None
    for _ in range(rounds):
        residual = whole.evaluate(x)[0][:total]
        gross = np.abs(residual) > OUTLIER_SIGMA * robust_scale(residual, precision_known)
        if not precision_known:
            # With no stated precision, a gross error is one no encoder reading error explains:
            # tens of micrometres off is a misfit of the model (a wrongly held parameter, a
            # robot the model cannot represent), which setting readings aside would hide.
            gross &= np.abs(whole.folds.q_star - whole.measured) > RESIDUAL_CEILING
        if np.count_nonzero(gross) > limit:
            return None
        chosen = whole.kept[~gross]
        if solution is not None and np.array_equal(chosen, kept):
            break
        kept = chosen
        problem = problem_of(kept, whole)
        solution = _least_squares(problem, x, max_iterations)
        x = solution.x
    return kept, problem, solution


def _consistent(problem, solution, precision_known):
    """
    Return whether a fit reproduces its readings as well as they can be reproduced.

    With the precision known: the chi-square adequacy test passes; unknown: the RMS
    residual is within RESIDUAL_CEILING.
    """
    residual = problem.evaluate(solution.x)[0]
    if precision_known:
        return bool(_adequacy(residual, problem.basis.shape[1], True)[4])
    differences = problem.folds.q_star - problem.measured
    return bool(np.sqrt(np.mean(differences ** 2)) <= RESIDUAL_CEILING)


def _trimmed_fit(problem, starts, kept, problem_of, keep_count, max_iterations, steps=10):
    """
    Return the least-trimmed-squares fit of `problem`'s readings, by concentration steps.

    From each start (fit coordinates), each step refits (plain LM, from the last fit) the
    `keep_count` readings with the smallest residuals at the current parameters, until that
    subset no longer changes: the trimmed sum of squares never increases (Rousseeuw and Van
    Driessen's C-step), so readings with gross errors, having the largest residuals, drop out
    of the fit step by step. C-steps find a local minimum: the fit of all readings can be a
    compromise far from the bulk's, so several starts are tried (the fit of all and the
    initial parameters) and the smallest trimmed sum of squares wins.
    """
    count = problem.measured.size
    keep_count = min(keep_count, count)
    best, best_cost = None, math.inf
    for x in starts:
        try:
            residual = problem.evaluate(x)[0][:count]
            subset = None
            for _ in range(steps):
                chosen = np.sort(np.argsort(np.abs(residual), kind='stable')[:keep_count])
                if subset is not None and np.array_equal(chosen, subset):
                    break
                subset = chosen
                x = _least_squares(problem_of(kept[subset], problem), x, max_iterations).x
                residual = problem.evaluate(x)[0][:count]
        except (KinematicsError, ValueError):
            continue           # this start left the valid range
        cost = float(np.sum(np.sort(residual ** 2)[:keep_count]))
        if cost < best_cost:
            best, best_cost = x, cost
    if best is None:
        raise ValueError('no start of the trimmed fit stayed in the valid range')
    return best


def _unproducible(readings, params, error):
    bad = []
    for n, reading in enumerate(readings):
        try:
            solve_folds(params, reading.released, reading.q_locked)
        except KinematicsError:
            bad.append(n)
    return (f'readings {bad} cannot be produced by the initial parameters (no singular '
            f'reading for their locked readings): {error}')


def _all_residuals(params, readings):
    """Return predicted - measured singular readings (N,) m at `params`, NaN where none."""
    released = np.array([r.released for r in readings], dtype=int)
    q_locked = np.array([r.q_locked for r in readings]).reshape(-1, 2)
    measured = np.array([r.value for r in readings])
    folds = solve_folds(params, released, q_locked, allow_invalid=True)
    return np.where(folds.valid, folds.q_star - measured, np.nan)


def _adequacy(residual, n_free, precision_known):
    """Return (chi2, dof, chi2 per dof, p-value, adequate) of the weighted residual rows."""
    dof = residual.size - n_free
    chi2 = float(residual @ residual)
    if not precision_known or dof <= 0:
        return chi2, dof, (chi2 / dof if dof > 0 else math.nan), math.nan, None
    p_value = float(scipy.stats.chi2.sf(chi2, dof))
    return chi2, dof, chi2 / dof, p_value, bool(p_value >= ADEQUACY_SIGNIFICANCE)


def _summarise(problem, solution, kept, context):
    x = solution.x
    warnings = []
    try:
        residual, jac = problem.evaluate(x)
    except (KinematicsError, ValueError) as error:
        raise CalibrationError(f'calibration ended at invalid parameters: {error}') from None
    params = problem.model.parameters(problem.full(x))
    names = problem.model.parameter_names
    differences = problem.folds.q_star - problem.measured
    residuals = np.full(len(context.readings), np.nan)
    residuals[kept] = differences
    excluded_index = np.setdiff1d(np.arange(len(context.readings)), kept)
    if excluded_index.size:
        residuals[excluded_index] = _all_residuals(
            params, [context.readings[i] for i in excluded_index])
    excluded = [(int(i), float(residuals[i])) for i in excluded_index]
    n_rows, n_free = jac.shape
    column_norm = np.linalg.norm(jac, axis=0)
    column_norm[column_norm == 0.0] = 1.0
    _, singular, vt = np.linalg.svd(jac / column_norm, full_matrices=False)
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else math.inf
    weak = problem.basis @ (vt[-1] / column_norm)
    weak /= np.linalg.norm(weak)
    chi2, dof, chi2_per_dof, p_value, adequate = _adequacy(residual, n_free,
                                                           context.precision_known)
    rank_deficient = not condition < RANK_DEFICIENT_CONDITION
    if not rank_deficient:
        inverse = np.linalg.inv(jac.T @ jac)
        if not context.precision_known:
            inverse *= chi2_per_dof
            if dof <= 0:
                warnings.append('as many observations as free parameters: no noise estimate, '
                                'standard deviations unknown (NaN)')
        covariance = problem.basis @ inverse @ problem.basis.T
        if context.held_direction is not None:
            covariance += _held_height_covariance(problem, x, jac, context)
    else:
        touched = np.any(problem.basis != 0.0, axis=1)
        covariance = np.where(np.outer(touched, touched), math.inf, 0.0)
    std_dev = np.sqrt(np.diag(covariance))
    with np.errstate(invalid='ignore', divide='ignore'):
        correlation = covariance / np.outer(std_dev, std_dev)
    if condition > CONDITION_WARNING:
        warnings.append(f'ill-conditioned problem (condition number {condition:.3g}); weakest '
                        f'parameter combination: {describe_direction(weak, names)}')
    if context.reference == 'gauge convention':
        warnings.append(context.reference_note)
    if context.reference in ('none', 'held'):
        warnings.append(f'no absolute reference (known d0 or height observation): '
                        f'{context.reference_note}')
    rms = float(np.sqrt(np.mean(differences ** 2))) if differences.size else math.nan
    success, message = _verdict(solution, problem, kept, rank_deficient, condition, weak,
                                excluded, rms, chi2_per_dof, p_value, adequate, context)
    return CalibrationResult(
        parameters=params, std_dev=std_dev, covariance=covariance, correlation=correlation,
        condition_number=condition, weak_direction=weak, rms_residual=rms,
        residuals=residuals, iterations=context.counter['iterations'], success=success,
        message=message, reference=context.reference, free=context.free,
        readings_used=int(kept.size), warnings=warnings,
        cost_history=list(context.counter['costs']), excluded=excluded, chi2=chi2, dof=dof,
        chi2_per_dof=chi2_per_dof, adequacy_p_value=p_value, adequate=adequate,
        reference_note=context.reference_note, solver_status=int(solution.status))


def _held_height_covariance(problem, x, jac, context):
    """
    Return the covariance (P, P) the held common height's tolerance adds to the estimate.

    Moving the held mean d0 by c moves the fit by s c, s = e - B (J^T J)^-1 J^T J e (e the
    common d0 shift, J the weighted Jacobian in fit coordinates, B the basis): the readings
    re-adjust the other parameters. The tolerance height_prior_std then adds std^2 s s^T.
    """
    e = context.held_direction
    k = problem.full(x)
    full_jac = observation_system(k, problem.folds, problem.measured, problem.sigma,
                                  problem.priors, problem.references)[1]
    moved = full_jac @ e
    unscaled = np.linalg.solve(jac.T @ jac, jac.T @ moved)
    sensitivity = e - problem.basis @ unscaled
    return context.height_prior_std ** 2 * np.outer(sensitivity, sensitivity)


def _verdict(solution, problem, kept, rank_deficient, condition, weak, excluded, rms,
             chi2_per_dof, p_value, adequate, context):
    """Return (success, message) of a finished fit, worst problem first."""
    status = solver_message(solution.status, context.max_iterations)
    aside = ''
    if excluded:
        aside = (f'; readings {[i for i, _ in excluded]} set aside as gross errors (residuals '
                 + ', '.join(f'{r * 1e6:+.1f} um' for _, r in excluded)
                 + ') and kept out of the fit')
    if rank_deficient:
        return False, (f'rank-deficient problem (condition number {condition:.3g}): the '
                       f'readings do not determine '
                       f'{describe_direction(weak, problem.model.parameter_names)}; add '
                       'releases of other joints and locked levels, or hold parameters fixed')
    unproducible = [int(kept[j]) for j in np.flatnonzero(~problem.folds.valid)]
    if unproducible:
        return False, (f'readings {unproducible} cannot be produced by the final parameters '
                       '(no singular reading for their locked readings) and could not be set '
                       f'aside (at most {MAX_EXCLUDED_FRACTION:.0%} of the readings)' + aside)
    if solution.status <= 0:
        return False, status + aside
    if adequate is False:
        ratio = math.sqrt(chi2_per_dof)
        return False, (
            f'the model does not fit the readings: RMS weighted residual {ratio:.3g}x the '
            f"readings' precision ({context.precision_source}; chi-square p-value "
            f'{p_value:.2g} < {ADEQUACY_SIGNIFICANCE:g}): the robot has errors the '
            + ('12-parameter model cannot represent; try the extended model '
               "(model='extended')" if problem.model.name == '12' else
               'extended model cannot represent; check the robot for errors beyond it')
            + (f', or free a held parameter ({", ".join(context.fixed)})'
               if context.fixed else '') + aside)
    if not context.precision_known and rms > RESIDUAL_CEILING:
        return False, (
            f'RMS residual {rms * 1e6:.4g} um exceeds {RESIDUAL_CEILING * 1e6:g} um, more than '
            'singular readings of a robot the model represents carry (reading precision '
            'unknown): the readings contain gross errors or the robot has errors the model '
            'cannot represent; give noise_std or per-reading std to test the model, try the '
            "extended model (model='extended')"
            + (f', or free a held parameter ({", ".join(context.fixed)})'
               if context.fixed else '') + aside)
    remaining = _Screen(problem, solution, context.precision_known)
    if remaining.suspects.size:
        suspects = [int(kept[j]) for j in remaining.suspects[:5]]
        differences = problem.folds.q_star - problem.measured
        worst = ', '.join(f'{differences[j] * 1e6:+.1f} um' for j in remaining.suspects[:5])
        return False, (f'readings {suspects} cannot be reproduced by the model near the '
                       f'initial parameters (studentised residual > {OUTLIER_SIGMA:g} robust '
                       f'sigma: {worst}) and could not be set aside (at most '
                       f'{MAX_EXCLUDED_FRACTION:.0%} of the readings): the readings are '
                       'inconsistent; check them' + aside)
    return True, status + aside
