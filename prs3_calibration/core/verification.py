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
Check a calibration with a few new singular readings instead of redoing it.

Model (linearised at the calibrated parameters ``k``, see docs/design.md section 4): a new
reading ``y_i`` of release ``i`` differs from its prediction ``q*_i(k, locked readings)`` by

    r_i = y_i - q*_i = J_i (k_robot - k) + e_i,

``J = dq*/dk``, ``e_i`` the reading noise with std ``s_i = sigma sqrt(1 + |dq*/dq_locked|^2)``
(the locked readings are noisy too). If the robot is unchanged, ``k_robot - k`` is the
calibration's own error, of covariance ``C``; so ``r ~ N(0, S)`` with
``S = diag(s^2) + J C J^T``, and ``T = r^T S^-1 r`` follows chi-square with ``m`` (number of
readings) degrees of freedom. "Drifted" is ``T`` above its ``1 - false_alarm_rate`` quantile;
the false-alarm rate is exact when the readings' precision is the stated one.

Which parameter moved: for each parameter ``j`` alone, the weighted least-squares change
``dk_j = a_j^T S^-1 r / a_j^T S^-1 a_j`` (``a_j`` the column ``j`` of ``J``), its std
``1 / sqrt(a_j^T S^-1 a_j)`` and the likelihood-ratio statistic ``z_j^2 = dk_j^2 a_j^T S^-1 a_j``
(chi-square with 1 degree of freedom when ``j`` did not move). The candidates are ranked by
``z_j^2``; each change is also expressed as the RMS platform position error it causes over the
working space (``sqrt(dk_j^2 W_jj)``, ``W`` the mean of ``dP/dk^T dP/dk``).

Planning a verification: a change ``dk`` shifts the readings by ``d = J dk``; the test then
sees a non-central chi-square with non-centrality ``d^T S^-1 d``, so its detection probability
is known before the robot moves. :func:`verification_plan` picks releases greedily so that the
least detectable of the given changes is detected as often as asked.
"""

from dataclasses import dataclass, field
import math

import numpy as np
from prs3_calibration.core.calibration import observation_system
from prs3_calibration.core.model import ANGLE_PARAMETERS, PARAMETER_NAMES
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.readings import Reading
from prs3_calibration.core.singularity import solve_folds
from scipy.stats import chi2, ncx2

#: Default probability of reporting "drifted" for an unchanged robot.
DEFAULT_FALSE_ALARM_RATE = 0.01
#: Default detection probability a verification plan aims for.
DEFAULT_POWER = 0.99
#: Most releases a verification plan proposes by default.
DEFAULT_MAX_RELEASES = 9
#: How many candidate parameters a result lists.
CANDIDATES_LISTED = 3
#: Changes of the acceptance figures: 5 um in a leg length or d0, 0.002 deg in a rail angle.
REFERENCE_CHANGES = {'l': 5e-6, 'd0': 5e-6, 'gamma': math.radians(0.002)}


class VerificationError(ValueError):
    """The verification cannot be run on these inputs; the message says why."""


def checked_covariance(covariance):
    """Return `covariance` as a finite symmetric (12, 12) array, else raise naming the fault."""
    try:
        matrix = np.array(covariance, dtype=float)
    except (TypeError, ValueError):
        raise VerificationError('covariance must be a 12 x 12 matrix of numbers') from None
    if matrix.shape != (12, 12):
        raise VerificationError(f'covariance must be 12 x 12 (PARAMETER_NAMES order), got shape '
                                f'{matrix.shape}')
    if not np.all(np.isfinite(matrix)):
        raise VerificationError('covariance has non-finite entries: the calibration was '
                                'rank-deficient, so it cannot be verified (calibrate again with '
                                'an absolute reference)')
    # Inverses are symmetric only to rounding: compare against the largest entry.
    if np.max(np.abs(matrix - matrix.T), initial=0.0) > 1e-9 * np.max(np.abs(matrix),
                                                                      initial=0.0):
        raise VerificationError('covariance must be symmetric')
    return 0.5 * (matrix + matrix.T)


def _checked_noise(noise_std):
    if noise_std is None or not (math.isfinite(noise_std) and noise_std > 0.0):
        raise VerificationError(f"the readings' noise std must be > 0 m, got {noise_std!r}")
    return float(noise_std)


def _checked_rate(false_alarm_rate):
    if not (0.0 < false_alarm_rate < 0.5):
        raise VerificationError(f'false_alarm_rate must be in (0, 0.5), got {false_alarm_rate!r}')
    return float(false_alarm_rate)


def _system(params, released, q_locked, measured, noise_std, covariance, warm=None):
    """Return (whitened residual r (m,), whitened J (m, 12), S (m, m), scale (m,) m)."""
    folds = solve_folds(params, released, q_locked, warm=warm)
    measured = folds.q_star if measured is None else measured
    residual, jac = observation_system(params.as_vector(), folds, measured, noise_std, {}, ())
    scale = noise_std * np.sqrt(1.0 + np.sum(folds.dq_dlocked ** 2, axis=1))
    # observation_system gives predicted - measured; the drift model uses measured - predicted.
    whitened = -residual
    s = np.eye(len(whitened)) + jac @ covariance @ jac.T
    return whitened, jac, s, scale


def position_weights(space):
    """Return W (12, 12): mean squared platform position error of dk is dk^T W dk (m^2)."""
    jac = space.position_jacobian
    return np.einsum('mxi,mxj->ij', jac, jac) / jac.shape[0]


@dataclass(frozen=True)
class ParameterChange:
    """
    One parameter's change as the sole explanation of the residuals (SI units).

    `name`; `change` (m or rad) and its `std`; `statistic` z^2 (chi-square, 1 dof, if the
    parameter did not move); `position_rms` the RMS platform position error the change causes
    over the working space (m); `relative_likelihood` exp((z^2 - z_max^2) / 2), 1 for the best.
    """

    name: str
    change: float
    std: float
    statistic: float
    position_rms: float
    relative_likelihood: float

    def describe(self):
        """Return e.g. 'l2 +5.1 +- 0.9 um (pose 6.3 um RMS), z^2 31.4'."""
        if self.name in ANGLE_PARAMETERS:
            value = (f'{math.degrees(self.change):+.4f} +- {math.degrees(self.std):.4f} deg')
        else:
            value = f'{self.change * 1e6:+.2f} +- {self.std * 1e6:.2f} um'
        return (f'{self.name} {value} (platform position {self.position_rms * 1e6:.2f} um RMS), '
                f'z^2 {self.statistic:.1f}, relative likelihood {self.relative_likelihood:.2g}')


@dataclass(frozen=True)
class VerificationResult:
    """
    Outcome of :func:`verify`.

    `drifted` the decision; `statistic` T and `threshold` its critical value, `dof` the
    number of readings, `p_value` P(chi2_dof > T); `false_alarm_rate` the test level;
    `residuals` measured - predicted singular readings (m); `expected_std` their std under
    "unchanged" (noise and calibration uncertainty, m); `reading_shift_rms` the RMS reading
    shift beyond the noise, sqrt(max(0, mean(r^2 - expected^2))) (m); `candidates` the
    :class:`ParameterChange` items, most likely first; `position_shift` the RMS platform
    position error of the most likely single-parameter change (m); `noise_std` (m).
    """

    drifted: bool
    statistic: float
    threshold: float
    dof: int
    p_value: float
    false_alarm_rate: float
    residuals: np.ndarray
    expected_std: np.ndarray
    reading_shift_rms: float
    candidates: list = field(default_factory=list)
    position_shift: float = 0.0
    noise_std: float = 0.0

    @property
    def message(self):
        """Return a one-paragraph account of the decision."""
        verdict = 'DRIFTED' if self.drifted else 'still valid'
        text = (f'{verdict}: chi-square {self.statistic:.2f} for {self.dof} readings '
                f'(threshold {self.threshold:.2f} at a {self.false_alarm_rate:.2%} false-alarm '
                f'rate, p = {self.p_value:.3g}); residual RMS '
                f'{float(np.sqrt(np.mean(self.residuals ** 2))) * 1e6:.2f} um against '
                f'{float(np.sqrt(np.mean(self.expected_std ** 2))) * 1e6:.2f} um expected')
        if self.drifted and self.candidates:
            text += (f'; platform position error moved by about {self.position_shift * 1e6:.1f}'
                     f' um RMS if one parameter changed; most likely: '
                     + '; '.join(c.describe() for c in self.candidates[:CANDIDATES_LISTED]))
        return text


def verify(params, covariance, readings, noise_std, false_alarm_rate=DEFAULT_FALSE_ALARM_RATE,
           space=None, warm=None):
    """
    Test whether `readings` still agree with the calibration (`params`, `covariance`).

    `params` KinematicParameters; `covariance` (12, 12) of the calibration (m, rad; zeros for
    held parameters); `readings` :class:`Reading` items (or (released, q) pairs / dicts);
    `noise_std` the readings' encoder noise (m); `space` a planning Workspace for the pose
    figures (default: 200 random configurations of `params`); `warm` the Folds of the same
    releases (e.g. at the planned locked readings) to start the fold solves from, for repeated
    verifications. Returns
    :class:`VerificationResult`; raises VerificationError on unusable inputs.
    """
    from prs3_calibration.core.planning import workspace

    covariance = checked_covariance(covariance)
    noise_std = _checked_noise(noise_std)
    false_alarm_rate = _checked_rate(false_alarm_rate)
    try:
        readings = [r if isinstance(r, Reading) else
                    Reading.from_dict(r) if isinstance(r, dict) else Reading(*r)
                    for r in readings]
    except (TypeError, ValueError) as error:
        raise VerificationError(f'bad reading: {error}') from None
    if not readings:
        raise VerificationError('no readings to verify with')
    released = np.array([r.released for r in readings])
    q_locked = np.array([r.q_locked for r in readings])
    measured = np.array([r.value for r in readings])
    try:
        whitened, jac, s, scale = _system(params, released, q_locked, measured, noise_std,
                                          covariance, warm)
    except ValueError as error:       # KinematicsError: a reading the model cannot produce
        raise VerificationError(f'the calibrated model has no singular reading for some '
                                f"readings' locked values: {error}") from None
    count = len(readings)
    solved = np.linalg.solve(s, np.column_stack([whitened, jac]))
    s_inv_r, s_inv_j = solved[:, 0], solved[:, 1:]
    statistic = float(whitened @ s_inv_r)
    threshold = float(chi2.isf(false_alarm_rate, count))
    expected_std = scale * np.sqrt(np.diag(s))
    residuals = whitened * scale
    shift = float(np.sqrt(max(0.0, float(np.mean(residuals ** 2 - expected_std ** 2)))))
    space = workspace(params) if space is None else space
    weights = position_weights(space)
    information = np.einsum('mj,mj->j', jac, s_inv_j)
    score = jac.T @ s_inv_r
    candidates = []
    with np.errstate(divide='ignore', invalid='ignore'):
        change = np.where(information > 0.0, score / information, 0.0)
        z2 = np.where(information > 0.0, score ** 2 / information, 0.0)
    best = float(np.max(z2))
    for j in np.argsort(-z2):
        if information[j] <= 0.0:
            continue
        candidates.append(ParameterChange(
            PARAMETER_NAMES[j], float(change[j]), float(1.0 / math.sqrt(information[j])),
            float(z2[j]), float(abs(change[j]) * math.sqrt(weights[j, j])),
            float(math.exp(0.5 * (z2[j] - best)))))
    return VerificationResult(
        drifted=statistic > threshold, statistic=statistic, threshold=threshold, dof=count,
        p_value=float(chi2.sf(statistic, count)), false_alarm_rate=false_alarm_rate,
        residuals=residuals, expected_std=expected_std, reading_shift_rms=shift,
        candidates=candidates, position_shift=candidates[0].position_rms if candidates else 0.0,
        noise_std=noise_std)


def detection_probability(noncentrality, dof, false_alarm_rate=DEFAULT_FALSE_ALARM_RATE):
    """Return P(chi-square test of `dof` readings rejects) for a drift of that non-centrality."""
    threshold = chi2.isf(false_alarm_rate, dof)
    return float(ncx2.sf(threshold, dof, noncentrality)) if noncentrality > 0.0 else \
        float(false_alarm_rate)


def false_alarm_rate_at(precision_ratio, dof, false_alarm_rate=DEFAULT_FALSE_ALARM_RATE):
    """
    Return the false-alarm rate when the readings' real noise is `precision_ratio` x the stated.

    Linear in the noise part only (the calibration part of S is left out): an upper estimate.
    """
    threshold = chi2.isf(false_alarm_rate, dof)
    return float(chi2.sf(threshold / precision_ratio ** 2, dof))


def reference_changes(params=None):
    """
    Return {label: dk (12,)}: each single-parameter change of the acceptance figures.

    5 um in each leg length l1-l3 and each d01-d03, 0.002 deg in each rail inclination.
    """
    out = {}
    for j, name in enumerate(PARAMETER_NAMES):
        group = 'd0' if name.startswith('d0') else name.rstrip('123')
        if group in REFERENCE_CHANGES:
            step = np.zeros(12)
            step[j] = REFERENCE_CHANGES[group]
            value = (f'{math.degrees(step[j]):g} deg' if name in ANGLE_PARAMETERS
                     else f'{step[j] * 1e6:g} um')
            out[f'{name} {value}'] = step
    return out


def pose_changes(params, drift, space=None, names=PARAMETER_NAMES):
    """
    Return {label: dk (12,)}: each parameter of `names` alone, moving the platform by `drift`.

    Each change is sized so that the RMS platform position error over the working space
    (`space`, default 200 random configurations) is `drift` (m).
    """
    from prs3_calibration.core.planning import workspace

    space = workspace(params) if space is None else space
    weights = position_weights(space)
    out = {}
    for name in names:
        j = PARAMETER_NAMES.index(name)
        if weights[j, j] <= 0.0:
            continue
        step = np.zeros(12)
        step[j] = drift / math.sqrt(weights[j, j])
        value = (f'{math.degrees(step[j]):.4g} deg' if name in ANGLE_PARAMETERS
                 else f'{step[j] * 1e6:.3g} um')
        out[f'{name} {value}'] = step
    return out


@dataclass(frozen=True)
class VerificationPlan:
    """
    A proposed verification plan with the detection probability of each change.

    `plan` (releases, in an easy order), `false_alarm_rate`, and for each change to detect
    (label -> dk) its `detection` probability and `noncentrality`. `reached` says whether every
    change is detected with at least the asked probability.
    """

    plan: Plan
    false_alarm_rate: float
    detection: dict
    noncentrality: dict
    reached: bool

    @property
    def weakest(self):
        """Return (label, probability) of the least detectable change."""
        label = min(self.detection, key=self.detection.get)
        return label, self.detection[label]


def _noncentralities(rows, covariance, shifts):
    """Return d^T S^-1 d for each column of `shifts` (m, K), S = I + rows C rows^T."""
    s = np.eye(len(rows)) + rows @ covariance @ rows.T
    return np.einsum('mk,mk->k', shifts, np.linalg.solve(s, shifts))


def _greedy_picks(rows, covariance, shifts, max_releases, enough):
    """
    Return candidate indices picked one by one to raise the smallest non-centrality.

    Adding candidate c to picks P raises each d^T S^-1 d by (d_c - b^T S_P^-1 d_P)^2 / schur_c
    (b = S[P, c], schur_c = S[c, c] - b^T S_P^-1 b): the block inverse, for all c at once. A
    candidate may repeat: its repeated reading has fresh noise, so S gains a unit diagonal.
    `enough(count, smallest)` ends the search early.
    """
    # Calibration part only: each new reading adds its own unit noise variance.
    shared = rows @ covariance @ rows.T
    picks, current = [], np.zeros(shifts.shape[1])
    for count in range(1, max_releases + 1):
        if picks:
            s_p = shared[np.ix_(picks, picks)] + np.eye(len(picks))
            b = shared[picks, :]                                     # (p, C)
            u = np.linalg.solve(s_p, b)
            schur = 1.0 + np.diag(shared) - np.einsum('pc,pc->c', b, u)
            innovation = shifts - u.T @ shifts[picks]                # (C, K)
        else:
            schur, innovation = 1.0 + np.diag(shared), shifts
        smallest = np.min(current + innovation ** 2 / schur[:, None], axis=1)
        best = int(np.argmax(smallest))
        picks.append(best)
        current = _noncentralities(rows[picks], covariance, shifts[picks])
        if enough(count, float(np.min(current))):
            break
    return picks


def verification_plan(params, covariance, noise_std, changes, candidates=None,
                      false_alarm_rate=DEFAULT_FALSE_ALARM_RATE, power=DEFAULT_POWER,
                      max_releases=DEFAULT_MAX_RELEASES):
    """
    Propose the shortest verification plan that detects each of `changes` with `power`.

    `changes` {label: dk (12,)} (e.g. :func:`reference_changes` or :func:`pose_changes`);
    `candidates` a Plan of feasible releases (default: planning.candidate_configurations).
    Greedy: each step adds the candidate (repeats allowed) that most raises the smallest
    non-centrality over the changes; it stops as soon as every change reaches `power` at the
    chi-square test of that many readings, or at `max_releases`. Returns
    :class:`VerificationPlan`.
    """
    from prs3_calibration.core.planning import candidate_configurations

    covariance = checked_covariance(covariance)
    noise_std = _checked_noise(noise_std)
    false_alarm_rate = _checked_rate(false_alarm_rate)
    if not changes:
        raise VerificationError('no change to detect was given')
    if not (0.0 < power < 1.0):
        raise VerificationError(f'power must be in (0, 1), got {power!r}')
    if max_releases < 1:
        raise VerificationError(f'max_releases must be >= 1, got {max_releases!r}')
    candidates = candidate_configurations(params) if candidates is None else candidates
    _, rows, _, _ = _system(params, candidates.released, candidates.q_locked, None, noise_std,
                            covariance)
    labels = list(changes)
    steps = np.column_stack([np.asarray(changes[label], dtype=float) for label in labels])
    shifts = rows @ steps                                  # (C, K) whitened reading shifts
    picks = _greedy_picks(
        rows, covariance, shifts, int(max_releases),
        lambda count, smallest: detection_probability(smallest, count, false_alarm_rate) >= power)
    lam = _noncentralities(rows[picks], covariance, shifts[picks])
    detection = {label: detection_probability(float(v), len(picks), false_alarm_rate)
                 for label, v in zip(labels, lam)}
    order = sorted(picks, key=lambda i: (candidates.released[i], *candidates.q_locked[i]))
    return VerificationPlan(
        plan=candidates.take(order), false_alarm_rate=false_alarm_rate, detection=detection,
        noncentrality={label: float(v) for label, v in zip(labels, lam)},
        reached=min(detection.values()) >= power)
