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
Measurement plans and the accuracy they promise, before the robot moves (docs/design.md 4).

Candidates are releases (released joint, two locked readings) over the feasible band that stay
feasible when the parameters vary by a few mm / tenths of a degree. Plans: the paper's (3 joints
x 4 equal levels), a regular grid, and a greedy optimal plan that minimises the predicted RMS
platform position error over the working space. core.pose_error measures the pose errors of a
calibrated model against the true robot.
"""

from dataclasses import dataclass
import math

import numpy as np
from prs3_calibration.core.calibration import observation_system
from prs3_calibration.core.gauge import gauge_held_names
from prs3_calibration.core.kinematics import assemble, forward_kinematics, geometry
from prs3_calibration.core.model import TWELVE_PARAMETER_MODEL
from prs3_calibration.core.model_lookup import model_named
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.readings import full_readings
from prs3_calibration.core.references import gauge_held
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.core.threads import one_blas_thread

#: Locked encoder levels (m) of the nominal robot's working space (docs/design.md section 6).
LOCK_BAND = (0.22, 0.31)
#: Band (m) searched for candidate locked readings; feasibility screening trims it.
CANDIDATE_BAND = (0.20, 0.34)
#: Lattice step (m) of the candidate locked readings.
CANDIDATE_STEP = 0.0075
#: Parameter variation under which candidates must stay feasible (m, rad).
VARIATION = (3e-3, math.radians(0.5))
#: Margin (rad) every leg angle keeps from the working-mode bounds at start and fold.
ANGLE_MARGIN = math.radians(0.5)


def _variation(model, names, variation=VARIATION):
    """Return the +-variation (m or rad) of each named parameter of `model`."""
    return np.array([variation[1] if n in model.angle_names else variation[0] for n in names])


def _perturbations(params, count, seed, variation=VARIATION):
    """Return `count` parameter sets within +-variation of `params` (corners included)."""
    rng = np.random.default_rng(seed)
    model = params.model
    scale = _variation(model, model.parameter_names, variation)
    signs = rng.choice([-1.0, 1.0], size=(count, model.size))
    out = []
    for s in signs:
        try:
            out.append(model.parameters(params.as_vector() + s * scale))
        except ValueError:
            continue
    return out


def _margins_ok(params, lam):
    upper = geometry(params).lam_upper - ANGLE_MARGIN
    return np.all((lam > ANGLE_MARGIN) & (lam < upper), axis=-1)


def _feasible(params, released, q_locked, variations, seed):
    """Return a mask of releases feasible for `params` and all its perturbations."""
    starts = full_readings(released, q_locked, q_locked.mean(axis=1))
    # The starts are near-level (eq. 9 is exact for a level platform): one Newton from eq. 9
    # decides, with no multi-start search, which is costly exactly where nothing assembles.
    start_lam, assembled = assemble(params, starts, search=False)
    index = np.flatnonzero(assembled & _margins_ok(params, start_lam))
    folds = solve_folds(params, released[index], q_locked[index], allow_invalid=True)
    keep = folds.valid & _margins_ok(params, folds.lam)
    index, folds = index[keep], _subset(folds, keep)
    for robot in _perturbations(params, variations, seed):
        lam, assembled = assemble(robot, starts[index], lam0=start_lam[index],
                                  search=False)
        # Warm solves from the unperturbed folds; only those that fail and still start in
        # the working mode are traced (the others are dropped whatever their fold).
        warm = solve_folds(robot, released[index], q_locked[index], allow_invalid=True,
                           warm=folds, trace_failed=False)
        retry = np.flatnonzero(~warm.valid & assembled)
        if retry.size:
            traced = solve_folds(robot, released[index[retry]], q_locked[index[retry]],
                                 allow_invalid=True)
            warm = _replaced(warm, retry, traced)
        keep = (warm.valid & _margins_ok(robot, warm.lam) & assembled
                & _margins_ok(robot, lam))
        index, folds = index[keep], _subset(folds, keep)
    ok = np.zeros(released.size, dtype=bool)
    ok[index] = True
    return ok


def _subset(folds, mask):
    return type(folds)(*(getattr(folds, name)[mask] for name in folds.__dataclass_fields__))


def _replaced(folds, rows, other):
    """Return `folds` with entries `rows` taken from `other` (Folds of those rows)."""
    fields = {}
    for name in folds.__dataclass_fields__:
        values = getattr(folds, name).copy()
        values[rows] = getattr(other, name)
        fields[name] = values
    return type(folds)(**fields)


@one_blas_thread
def candidate_configurations(params, band=CANDIDATE_BAND, step=CANDIDATE_STEP, variations=8,
                             seed=0):
    """
    Return the feasible candidate releases as a :class:`Plan`.

    Both locked readings run over `band` (m) in `step` (m), equal and different levels, for
    each released joint. A candidate is kept when its release starts in the working mode and
    reaches a valid fold with every leg angle ANGLE_MARGIN away from the working-mode bounds,
    for `params` and for `variations` random corner perturbations of VARIATION.
    """
    levels = np.round(np.arange(band[0], band[1] + 1e-9, step), 9)  # readable plan files
    pairs = np.array([(a, b) for a in levels for b in levels])
    released = np.repeat(np.arange(3), len(pairs))
    q_locked = np.tile(pairs, (3, 1))
    ok = _feasible(params, released, q_locked, variations, seed)
    return Plan(released[ok], q_locked[ok])


def paper_plan(params, levels=4, band=LOCK_BAND):
    """Return the paper's plan: each joint released with both others at `levels` equal levels."""
    values = np.linspace(band[0], band[1], levels)
    released = np.repeat(np.arange(3), levels)
    q_locked = np.tile(np.column_stack([values, values]), (3, 1))
    ok = solve_folds(params, released, q_locked, allow_invalid=True).valid
    if not np.all(ok):
        raise ValueError(f'paper plan levels {values.tolist()} m are not all feasible')
    return Plan(released, q_locked)


def grid_plan(candidates, count):
    """
    Return a regular grid of about `count` releases drawn from `candidates`.

    Per released joint, an m x m lattice (m = round(sqrt(count / 3))) over the candidates'
    locked-reading range, each lattice point replaced by its nearest distinct candidate.
    """
    side = max(2, int(round(math.sqrt(count / 3.0))))
    chosen = []
    for joint in range(3):
        index = np.flatnonzero(candidates.released == joint)
        pairs = candidates.q_locked[index]
        lo, hi = pairs.min(axis=0), pairs.max(axis=0)
        lattice = [(a, b) for a in np.linspace(lo[0], hi[0], side)
                   for b in np.linspace(lo[1], hi[1], side)]
        free = set(range(len(index)))
        for point in lattice:
            order = np.argsort(np.linalg.norm(pairs - point, axis=1))
            pick = next(int(i) for i in order if int(i) in free)
            free.discard(pick)
            chosen.append(index[pick])
    return candidates.take(chosen)


@dataclass(frozen=True)
class Workspace:
    """
    A random set of working-space configurations with the pose sensitivities there.

    `q` (M, 3) m; `position_jacobian` (M, 3, P) d(platform centre)/dk; `rotation_jacobian`
    (M, 3, P) d(rotation vector)/dk, at fixed encoder readings (the model's parameter order);
    `centroid` (M, 3) the spherical joints' centroid (m) and `centroid_jacobian` (M, 3, P)
    its derivative (independent of the platform frame, so of the platform gauge).
    """

    q: np.ndarray
    position_jacobian: np.ndarray
    rotation_jacobian: np.ndarray
    centroid: np.ndarray = None
    centroid_jacobian: np.ndarray = None


@one_blas_thread
def workspace(params, count=200, band=LOCK_BAND, seed=0, step=1e-7):
    """Return a :class:`Workspace` of `count` random configurations with readings in `band`."""
    rng = np.random.default_rng(seed)
    q = np.zeros((0, 3))
    while len(q) < count:
        trial = rng.uniform(band[0], band[1], size=(4 * count, 3))
        lam, ok = assemble(params, trial, search=False)
        q = np.vstack([q, trial[ok & _margins_ok(params, lam)]])
    q = q[:count]
    base = forward_kinematics(params, q)
    model = params.model
    position_jac = np.empty((count, 3, model.size))
    rotation_jac = np.empty((count, 3, model.size))
    centroid_jac = np.empty((count, 3, model.size))
    k = params.as_vector()
    for i in range(model.size):
        dk = np.zeros(model.size)
        dk[i] = step
        plus = forward_kinematics(model.parameters(k + dk), q, lam0=base.lam)
        minus = forward_kinematics(model.parameters(k - dk), q, lam0=base.lam)
        position_jac[:, :, i] = (plus.position - minus.position) / (2 * step)
        centroid_jac[:, :, i] = (plus.joints.mean(axis=1) - minus.joints.mean(axis=1)) / (
            2 * step)
        rotation_jac[:, :, i] = _rotation_vector(
            plus.rotation @ np.swapaxes(minus.rotation, -1, -2)) / (2 * step)
    return Workspace(q, position_jac, rotation_jac, base.joints.mean(axis=1), centroid_jac)


def _rotation_vector(rotation):
    """Return the rotation vectors (..., 3) (rad) of rotation matrices (..., 3, 3)."""
    cos = np.clip((np.trace(rotation, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.stack([rotation[..., 2, 1] - rotation[..., 1, 2],
                     rotation[..., 0, 2] - rotation[..., 2, 0],
                     rotation[..., 1, 0] - rotation[..., 0, 1]], axis=-1)
    with np.errstate(invalid='ignore', divide='ignore'):
        factor = np.where(angle > 1e-12, angle / (2.0 * np.sin(angle)), 0.5)
    return axis * factor[..., None]


def _observation_rows(params, plan, noise_std, priors, references):
    """Return the weighted Jacobian rows (rows, P) of a plan's readings, priors, references."""
    folds = solve_folds(params, plan.released, plan.q_locked)
    return observation_system(params.as_vector(), folds, folds.q_star, noise_std,
                              priors or {}, references)[1]


@dataclass(frozen=True)
class AccuracyPrediction:
    """
    Predicted accuracy of a plan (m, rad; vectors in the model's order, 0 where fixed).

    `position_rms` RMS platform-centre error over the working space; `position_rms_relative`
    the same with the common vertical offset removed; `orientation_rms` RMS rotation error;
    `position_rms_aligned` the RMS error of the spherical joints' centroid left after the best
    rigid motion of the base frame (the gauge-aligned figure of the extended model).
    """

    std_dev: np.ndarray
    covariance: np.ndarray
    condition_number: float
    position_rms: float
    position_rms_relative: float
    orientation_rms: float
    position_rms_aligned: float = math.nan


def _free_indices(fixed, model=TWELVE_PARAMETER_MODEL, references=()):
    """Return the indices of the parameters of `model` neither fixed nor held by its gauge."""
    held = gauge_held(model, tuple(fixed), list(references))
    fixed_index = {model.parameter_index(n) for n in tuple(fixed) + held}
    free = np.array([i for i in range(model.size) if i not in fixed_index], dtype=int)
    if not free.size:
        raise ValueError(f'all {model.size} parameters are fixed: nothing to plan for; hold '
                         'fewer of ' + ' '.join(model.parameter_names))
    return free


def _aligned_weight(space, free):
    """Return W (p, p): mean squared joint-centroid error after the best rigid alignment."""
    jac = space.centroid_jacobian[:, :, free].reshape(-1, len(free))
    centred = space.centroid - space.centroid.mean(axis=0)
    # Rigid-motion basis of the platform centres: 3 translations, 3 small rotations w x c.
    rigid = np.concatenate([np.tile(np.eye(3), (len(centred), 1)),
                            np.stack([np.cross(axis, centred) for axis in np.eye(3)],
                                     axis=-1).reshape(-1, 3)], axis=1)
    basis, _ = np.linalg.qr(rigid)
    residual = jac - basis @ (basis.T @ jac)
    return residual.T @ residual / len(centred)


def _pose_weights(space, free):
    """Return (W_abs, W_rel, W_rot) (p, p): mean squared pose error = trace(W Cov)."""
    pj = space.position_jacobian[:, :, free]
    relative = pj.copy()
    relative[:, 2, :] -= pj[:, 2, :].mean(axis=0)
    rj = space.rotation_jacobian[:, :, free]
    count = pj.shape[0]

    def weight(jac):
        return np.einsum('mxi,mxj->ij', jac, jac) / count
    return weight(pj), weight(relative), weight(rj)


@one_blas_thread
def predict_accuracy(plan, params, noise_std, fixed=(), priors=None, references=(),
                     space=None, model=None):
    """
    Predict the parameter std devs and the RMS pose error a plan will reach.

    `noise_std` encoder noise (m); `fixed`, `priors`, `references`, `model` as in
    calibrate() (default: `params`' own model; the extended model's gauge is held as there);
    `space` a :class:`Workspace` of the same model (default: 200 random configurations of
    `params`). Linearised at `params`: the pose error of the calibrated model at readings q
    is -dFDS/dk dk.
    """
    params = _in_model(params, model)
    free = _free_indices(fixed, params.model, references)
    rows = _observation_rows(params, plan, noise_std, priors, references)[:, free]
    information = rows.T @ rows
    norms = np.linalg.norm(rows, axis=0)
    singular = np.linalg.svd(rows / norms, compute_uv=False)
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else math.inf
    size = params.model.size
    covariance = np.zeros((size, size))
    covariance[np.ix_(free, free)] = np.linalg.pinv(information)
    space = workspace(params) if space is None else space
    w_abs, w_rel, w_rot = _pose_weights(space, free)
    cov = covariance[np.ix_(free, free)]
    aligned = float(np.sqrt(np.trace(_aligned_weight(space, free) @ cov)))
    return AccuracyPrediction(
        std_dev=np.sqrt(np.diag(covariance)), covariance=covariance, condition_number=condition,
        position_rms=float(np.sqrt(np.trace(w_abs @ cov))),
        position_rms_relative=float(np.sqrt(np.trace(w_rel @ cov))),
        orientation_rms=float(np.sqrt(np.trace(w_rot @ cov))), position_rms_aligned=aligned)


def _in_model(params, model):
    """Return `params` embedded in `model` (name or model; None: its own)."""
    return params if model is None else model_named(model).embed(params)


@one_blas_thread
def optimal_plan(params, count, noise_std=1e-6, fixed=('d01',), priors=None, references=(),
                 candidates=None, criterion='pose', space=None, max_exchange_passes=10,
                 model=None, progress=None):
    """
    Return a greedy optimal plan of `count` releases chosen from `candidates`.

    `criterion` 'pose' adds, one at a time, the candidate that most reduces the predicted RMS
    platform position error (trace(W Cov), Sherman-Morrison updates); 'd-optimal' the one that
    most increases det(information); exchange passes (Fedorov) then swap picks for better
    candidates until none helps. Candidates may repeat. The search starts from a weak prior
    (VARIATION) so the first picks are defined; the returned plan is sorted by released joint
    and locked readings, an easy order to run. `model` (default: `params`' own) as in
    calibrate(): for the extended model the gauge is held and 'pose' minimises the
    gauge-aligned platform position error (`fixed` d01 is then part of the gauge).
    `progress(done, total)`, if given, is called after each greedy pick and each exchange slot
    (total: count * (1 + max_exchange_passes); done reaches total at the end, also when the
    exchanges stop early).
    """
    if criterion not in ('pose', 'd-optimal'):
        raise ValueError(f"criterion must be 'pose' or 'd-optimal', got {criterion!r}")
    params = _in_model(params, model)
    gauge = gauge_held_names(params.model)
    fixed = tuple(n for n in fixed if n not in gauge)
    # Before the (slow) candidates: fail fast.
    free = _free_indices(fixed, params.model, references)
    candidates = candidate_configurations(params) if candidates is None else candidates
    space = workspace(params) if space is None else space
    rows = _observation_rows(params, candidates, noise_std, None, ())[:, free]
    extra = _observation_rows(params, Plan(np.zeros(0, int), np.zeros((0, 2))), noise_std,
                              priors, references)[:, free] if (priors or references) else None
    weak = _variation(params.model, [params.model.parameter_names[i] for i in free])
    information = np.diag(1.0 / weak ** 2)
    if extra is not None:
        information += extra.T @ extra
    cov = np.linalg.inv(information)
    weight = _aligned_weight(space, free) if gauge else _pose_weights(space, free)[0]

    def gains(cov):
        a = cov @ rows.T                                   # (p, C)
        denominator = 1.0 + np.einsum('cp,pc->c', rows, a)
        if criterion == 'pose':
            return np.einsum('pc,pq,qc->c', a, weight, a) / denominator, a, denominator
        return denominator, a, denominator

    def score(cov):
        return float(np.trace(weight @ cov)) if criterion == 'pose' else -np.linalg.slogdet(
            np.linalg.inv(cov))[1]

    total, done = count * (1 + max_exchange_passes), 0
    picks = []
    for _ in range(count):
        gain, a, denominator = gains(cov)
        best = int(np.argmax(gain))
        picks.append(best)
        cov = cov - np.outer(a[:, best], a[:, best]) / denominator[best]
        done += 1
        if progress is not None:
            progress(done, total)
    # Exchange passes (Fedorov): swap a pick for a better candidate while the criterion drops.
    for _ in range(max_exchange_passes):
        improved = False
        for slot in range(count):
            done += 1
            if progress is not None:
                progress(done, total)
            row = rows[picks[slot]]
            a_out = cov @ row
            cov_without = cov + np.outer(a_out, a_out) / (1.0 - row @ a_out)
            gain, a, denominator = gains(cov_without)
            best = int(np.argmax(gain))
            if best == picks[slot]:
                continue
            trial = cov_without - np.outer(a[:, best], a[:, best]) / denominator[best]
            if score(trial) < score(cov) * (1.0 - 1e-9):
                picks[slot], cov, improved = best, trial, True
        if not improved:
            break
    if progress is not None and done < total:
        progress(total, total)
    picks = sorted(picks, key=lambda i: (candidates.released[i], *candidates.q_locked[i]))
    return candidates.take(picks)
