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
Singular readings: the released joint's maximum on the working branch (docs/design.md section 3).

With joints j, k locked, the released joint i and the platform form a 1-DOF loop whose reading
q_i rises to a fold of the closure equations (det(df/dlam) = 0) and falls. The fold is solved
directly by Newton on {f(lam, q_i) = 0, det(df/dlam) = 0}, seeded by tracing the working branch
from the level-platform pose (cold) or by a previous solution (warm). Derivatives come from the
envelope theorem: dq_i*/dk = -(w^T df/dk) / (w^T df/dq_i), w the left null vector of df/dlam.
"""

from dataclasses import dataclass

import numpy as np

from prs3_calibration.core.kinematics import (
    closed, closure_second_terms, closure_step, CLOSURE_TOLERANCE, forward_kinematics,
    geometry, in_working_mode, KinematicsError, loop_terms, newton_converged, PAIR_SIGNS)
from prs3_calibration.core.readings import checked_release, full_readings, LOCKED_JOINTS
from prs3_calibration.core.threads import one_blas_thread

#: Largest warm-start move of the leg angles (rad) still taken as the same fold.
WARM_START_MAX_MOVE = 0.1
#: Largest locked-level step (m) over which a solved fold, with its first-order prediction,
#: seeds a neighbouring release.
NEIGHBOUR_RADIUS = 0.05
#: A branch trace's longest step, in units of its `step` (scaled coordinates).
MAX_STEP_FACTOR = 4.0
#: _PREVIOUS[m]: the pair whose second leg is m (pair k joins legs k and k + 1 mod 3).
_PREVIOUS = [2, 0, 1]
#: _NEXT[k]: the second leg of pair k.
_NEXT = [1, 2, 0]


class NoSingularityError(KinematicsError):
    """No valid fold on the working branch for this release; the message says why."""


def _closure_adjugate(jac):
    """
    Return (adj J (N, 3, 3), det J (N,)) of closure Jacobians df/dlam (N, 3, 3).

    Row k of df/dlam has two non-zero entries, a_k = J[k, k] and b_k = J[k, k + 1 mod 3]
    (pair k joins legs k and k + 1), so both follow from six numbers (exact also where J is
    singular): det J = a0 a1 a2 + b0 b1 b2.
    """
    a0, a1, a2 = jac[:, 0, 0], jac[:, 1, 1], jac[:, 2, 2]
    b0, b1, b2 = jac[:, 0, 1], jac[:, 1, 2], jac[:, 2, 0]
    adj = np.stack([a1 * a2, -b0 * a2, b0 * b1,
                    b1 * b2, a0 * a2, -a0 * b1,
                    -a1 * b2, b0 * b2, a0 * a1], axis=-1).reshape(-1, 3, 3)
    return adj, a0 * a1 * a2 + b0 * b1 * b2


def _fold_system(terms, released, locked_columns=False):
    """
    Return F (N, 4) = [f, det J] and dF/d(lam, q_released) (N, 4, 4).

    With `locked_columns`, also dF/d(locked readings) (N, 4, 2) (locked joints in increasing
    order), the right-hand side of the fold's sensitivity to the locked readings.
    """
    rows = np.arange(released.size)
    jac = terms.jac_lam
    adj, det = _closure_adjugate(jac)
    uu, ru, ew = closure_second_terms(terms)
    weighted = np.swapaxes(adj, -1, -2) * PAIR_SIGNS       # [k, c] = adj[c, k] S[k, c]
    # sum_k sum_c weighted[k, c] S[k, m] x[m, c] = sum_c (S^T weighted)[m, c] x[m, c]
    signed = PAIR_SIGNS.T @ weighted
    ddet_dlam = 2.0 * (np.sum(signed * uu, axis=2) + np.sum(weighted * ew, axis=1))
    ddet_dq = 2.0 * np.sum(signed * ru, axis=2)
    system = np.empty((released.size, 4, 4))
    system[:, :3, :3] = jac
    system[:, :3, 3] = terms.jac_q[rows, :, released]
    system[:, 3, :3] = ddet_dlam
    system[:, 3, 3] = ddet_dq[rows, released]
    value = np.concatenate([terms.f, det[:, None]], axis=1)
    if not locked_columns:
        return value, system
    locked = np.array(LOCKED_JOINTS)[released]
    columns = np.empty((released.size, 4, 2))
    for c in range(2):
        columns[:, :3, c] = terms.jac_q[rows, :, locked[:, c]]
        columns[:, 3, c] = ddet_dq[rows, locked[:, c]]
    return value, system, columns


def _null_vectors(jac):
    """Return unit (left w, right v) null vectors (N, 3) of nearly singular closure Jacobians."""
    adj, _ = _closure_adjugate(jac)
    rows = np.arange(jac.shape[0])
    row = np.argmax(np.linalg.norm(adj, axis=2), axis=1)
    col = np.argmax(np.linalg.norm(adj, axis=1), axis=1)
    w = adj[rows, row, :]
    v = adj[rows, :, col]
    return (w / np.linalg.norm(w, axis=1, keepdims=True),
            v / np.linalg.norm(v, axis=1, keepdims=True))


def _left_parameter_jacobian(terms, w):
    """
    Return w^T df/dk (N, P) without forming df/dk (N, 3, P) (closure_parameter_jacobian).

    df_k = 2 e_k . (dS_k - dS_(k+1)) - d|p_k - p_(k+1)|^2, so w^T df = 2 sum_m c_m . dS_m
    - w^T d|p|^2 with c_m = w_m e_m - w_(m-1) e_(m-1); each dS_m term of the chain rule then
    contracts with c_m first, which turns the (N, 3, 3, P) products into one matrix product.
    """
    g = terms.geometry
    jac = g.jacobian
    e = terms.pair_vec
    c = w[:, :, None] * e - (w[:, :, None] * e)[:, _PREVIOUS, :]              # (N, 3, 3)
    cl, sl = np.cos(terms.lam)[..., None], np.sin(terms.lam)[..., None]
    length = g.leg_length[:, None]
    direction = cl * g.e1 + sl * g.e2
    coefficients = np.concatenate([c, terms.d[..., None] * c, length * cl * c,
                                   length * sl * c], axis=2)                # (N, 3, 12)
    stacked = np.concatenate([jac['origin'], jac['rail'], jac['e1'], jac['e2']], axis=1)
    size = stacked.shape[-1]
    total = coefficients.reshape(-1, 36) @ stacked.reshape(36, size)      # also for N = 0
    total += np.einsum('nmx,mx->nm', c, g.rail) @ jac['d0']
    total += np.einsum('nmx,nmx->nm', c, direction) @ jac['leg_length']
    return 2.0 * total - w @ jac['platform_sq']


@dataclass(frozen=True)
class Folds:
    """
    Singular readings of a batch of releases, with their envelope derivatives.

    `released` (N,); `q_locked` (N, 2) m; `q_star` (N,) m, the singular readings; `lam` (N, 3)
    rad at the fold; `curvature` (N,) d^2 q_i / ds^2 along the unit-speed lam tangent (m/rad^2,
    negative at a maximum); `dq_dk` (N, P) (m per m or rad, in the model's parameter order);
    `dq_dlocked` (N, 2); `cold` (N,) True where no warm start was usable (the fold was traced,
    or walked from a traced neighbour);
    `valid` (N,) False only for releases that have no valid fold (with `allow_invalid`);
    `start` (N,) m the released joints' readings at release and `start_lam` (N, 3) rad the
    working-mode assembly there (warm solves check the start still assembles).
    """

    released: np.ndarray
    q_locked: np.ndarray
    q_star: np.ndarray
    lam: np.ndarray
    curvature: np.ndarray
    dq_dk: np.ndarray
    dq_dlocked: np.ndarray
    cold: np.ndarray
    valid: np.ndarray
    start: np.ndarray
    start_lam: np.ndarray

    @property
    def readings(self):
        """Return the encoder triples (N, 3) at the folds (m)."""
        return full_readings(self.released, self.q_locked, self.q_star)


def _fold_newton(params, released, q_locked, lam, q_rel, max_iter=12, sensitivity=False):
    """
    Newton on the fold system, batched; return (lam, q_released, converged mask).

    With `sensitivity`, also d(lam, q_released)/d(locked readings) (N, 4, 2) from the last
    Newton system (at the fold to within the last step): a first-order predictor of the
    fold at nearby locked readings.
    """
    solved = _fold_and_start_newton(params, released, q_locked, lam, q_rel, None, None,
                                    max_iter, sensitivity)
    return solved[:4] if sensitivity else solved[:3]


def _fold_and_start_newton(params, released, q_locked, lam, q_rel, start_triples, start_lam,
                           max_iter=12, sensitivity=False):
    """
    Return (lam, q_released, converged, slope, start_lam, start_ok): folds and release starts.

    The fold system as :func:`_fold_newton` (`slope` None without `sensitivity`), and, when
    `start_triples` (N, 3) m is given, Newton on the closure at the release starts from
    `start_lam` (N, 3) rad in the same batched evaluations (kinematics.assemble without the
    search: `start_ok` where the start closes in the working mode). Else start_lam and
    start_ok are None.
    """
    geom = geometry(params)
    n = released.size
    lam, q_rel = lam.copy(), q_rel.copy()
    done = np.zeros(n, dtype=bool)
    previous = np.full(n, np.inf)
    with_starts = start_triples is not None
    if with_starts:
        start_lam = np.array(start_lam, dtype=float)
        start_done = np.zeros(n, dtype=bool)
        start_previous = np.full(n, np.inf)
    for _ in range(max_iter):
        with np.errstate(all='ignore'):    # rows that diverged are NaN and stay marked so
            folds = full_readings(released, q_locked, q_rel)
            if with_starts:
                both = loop_terms(params, np.concatenate([lam, start_lam]),
                                  np.concatenate([folds, start_triples]), geom)
                terms, start_terms = _split_terms(both, n)
            else:
                terms = loop_terms(params, lam, folds, geom)
            value, system, *columns = _fold_system(terms, released, sensitivity)
            try:
                step = np.linalg.solve(system, -value[..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = np.stack([np.linalg.lstsq(s, -v, rcond=None)[0]
                                 for s, v in zip(system, value)])
        step[done] = 0.0
        step[~np.all(np.isfinite(step), axis=1)] = np.nan
        lam += step[:, :3]
        q_rel += step[:, 3]
        size = np.max(np.abs(step), axis=1)
        done |= newton_converged(size, previous)
        previous = size
        fold_finished = np.all(done | np.isnan(q_rel))
        if with_starts:
            start_finished = np.all(start_done)
            if not start_finished:
                start_step, start_size = _start_step(start_terms)
                start_lam = np.where(start_done[:, None], start_lam, start_lam + start_step)
                start_done |= (newton_converged(start_size, start_previous)
                               | ~np.isfinite(start_size))
                start_previous = start_size
            if fold_finished and start_finished:
                break
        elif fold_finished:
            break
    slope = None
    if sensitivity:
        with np.errstate(all='ignore'):
            try:
                slope = -np.linalg.solve(system, columns[0])
            except np.linalg.LinAlgError:
                slope = np.zeros((n, 4, 2))
        slope[~np.all(np.isfinite(slope), axis=(1, 2))] = 0.0
    if not with_starts:
        return lam, q_rel, done, slope, None, None
    if not start_finished:      # the starts moved after their last evaluation
        start_terms = loop_terms(params, start_lam, start_triples, geom)
    with np.errstate(invalid='ignore'):
        start_ok = closed(start_terms) & in_working_mode(params, start_lam, start_terms.jac_lam)
    return lam, q_rel, done, slope, start_lam, start_ok


def _start_step(terms):
    """Return the capped closure Newton step and its size at the release starts' `terms`."""
    with np.errstate(all='ignore'):
        try:
            return closure_step(terms)
        except np.linalg.LinAlgError:
            nan = np.full(terms.f.shape[0], np.nan)
            return np.zeros_like(terms.f), nan


def _split_terms(terms, n):
    """Return the LoopTerms of rows [:n] and [n:] of a stacked evaluation."""
    fields = [f for f in terms.__dataclass_fields__ if f != 'geometry']
    head = {f: getattr(terms, f)[:n] for f in fields}
    tail = {f: getattr(terms, f)[n:] for f in fields}
    return (type(terms)(terms.geometry, **head), type(terms)(terms.geometry, **tail))


def _finish(params, released, q_locked, lam, q_rel, cold, start, start_lam, allow_invalid=False,
            context=''):
    """Validate converged folds and attach their envelope derivatives; raise on a bad fold."""
    with np.errstate(invalid='ignore', divide='ignore'):
        return _finish_checked(params, released, q_locked, lam, q_rel, cold, start, start_lam,
                               allow_invalid, context)


def _finish_checked(params, released, q_locked, lam, q_rel, cold, start, start_lam,
                    allow_invalid, context):
    geom = geometry(params)
    rows = np.arange(released.size)
    terms = loop_terms(params, lam, full_readings(released, q_locked, q_rel), geom)
    w, v = _null_vectors(terms.jac_lam)
    f_rel = terms.jac_q[rows, :, released]
    w_f_rel = np.einsum('nk,nk->n', w, f_rel)
    # Second derivative of q_i along the curve at the fold: q'' = -w^T f_lamlam[v, v] / w^T f_q,
    # f_k = |e_k|^2 with e_k = S_k - S_(k+1): f_k[v, v] = 2 |de_k|^2 + 2 e_k . d2e_k.
    moved = terms.leg_dir * v[:, :, None]                  # u_m v_m
    second = terms.leg_second * (v ** 2)[:, :, None]       # w_m v_m^2
    de = moved - moved[:, _NEXT]
    f_vv = 2.0 * (np.einsum('nkx,nkx->nk', de, de)
                  + np.einsum('nkx,nkx->nk', terms.pair_vec, second - second[:, _NEXT]))
    curvature = -np.einsum('nk,nk->n', w, f_vv) / w_f_rel
    in_box = np.all((lam > 0.0) & (lam < geom.lam_upper), axis=1)
    residual = np.max(np.abs(terms.f), axis=1)
    checks = (
        (~np.isfinite(q_rel) | ~(residual <= CLOSURE_TOLERANCE),
         'the fold solve did not converge'),
        (~in_box, 'the fold lies outside the working mode'),
        (~(curvature < 0.0), 'the fold is not a maximum of the released joint'),
    )
    valid = np.ones(released.size, dtype=bool)
    for failed, reason in checks:
        if np.any(failed) and not allow_invalid:
            n = np.flatnonzero(failed)[0]
            raise NoSingularityError(
                f'{reason}{context} (released joint {released[n]}, locked readings '
                f'{q_locked[n].tolist()} m; {np.count_nonzero(failed)} of {released.size})')
        valid &= ~failed
    dq_dk = -_left_parameter_jacobian(terms, w) / w_f_rel[:, None]
    locked = np.array(LOCKED_JOINTS)[released]
    f_locked = np.stack([terms.jac_q[rows, :, locked[:, 0]], terms.jac_q[rows, :, locked[:, 1]]],
                        axis=2)
    dq_dlocked = -np.einsum('nk,nkj->nj', w, f_locked) / w_f_rel[:, None]
    return Folds(released, q_locked, q_rel, lam, curvature, dq_dk, dq_dlocked, cold, valid,
                 start, start_lam)


@dataclass(frozen=True)
class Trace:
    """
    The working branch of one release, sampled from its start up to its first fold.

    `lam` (M, 3) rad and `q_released` (M,) m are points on the closed-loop curve; the last point
    lies just past the fold, where dq_i/ds first turns negative. `seed_lam`, `seed_q` is the
    interpolated fold estimate between the last two points, `bracket` their distance in the
    scaled coordinates (lam in rad, q_i / `scale`, `scale` the mean leg length in m).
    """

    lam: np.ndarray
    q_released: np.ndarray
    seed_lam: np.ndarray
    seed_q: float
    bracket: float
    scale: float

    def near_seed(self, lam, q_released):
        """Return True when (lam, q_released) lies within one bracket length of the seed."""
        offset = np.append(lam - self.seed_lam, (q_released - self.seed_q) / self.scale)
        return bool(np.linalg.norm(offset) <= self.bracket)


def _assemble_start(params, released, q_locked, start):
    """Return lam (3,) of the working-mode assembly at the start of the release."""
    target = full_readings(np.array([released]), q_locked[None, :], start)[0]
    try:
        return forward_kinematics(params, target).lam
    except KinematicsError as error:
        raise NoSingularityError(f'the release start {target.tolist()} m does not assemble in '
                                 f'the working mode: {error}') from None


@one_blas_thread
def trace_release(params, released, q_locked, start=None, step=0.05, max_steps=4000):
    """
    Trace the working branch of a release up to its first fold (pseudo-arclength).

    `released` in {0, 1, 2}; `q_locked` the two locked readings (m) in increasing joint order;
    `start` the released joint's reading at the release (m; default: the mean of the locked
    readings). Steps are in scaled coordinates (lam in rad, q_i / mean leg length): the first
    and longest are MAX_STEP_FACTOR `step`, halved where the corrector fails or strays and
    lengthened again where it converges at once. Returns a :class:`Trace`; raises
    NoSingularityError when the branch leaves the working mode first.
    """
    rel, locked = checked_release(released, q_locked)
    if rel.size != 1:
        raise ValueError('trace_release takes one release; use solve_folds for batches')
    released, q_locked = int(rel[0]), locked[0]
    start = float(np.mean(q_locked)) if start is None else float(start)
    if not np.isfinite(start):
        raise ValueError('start must be a finite reading (m)')
    geom = geometry(params)
    scale = float(np.mean(geom.leg_length))
    lam = _assemble_start(params, released, q_locked, start)
    y = np.append(lam, start / scale)

    def evaluate(y):
        q = full_readings(np.array([released]), q_locked[None, :], y[3] * scale)[0]
        terms = loop_terms(params, y[:3], q, geom)
        return terms.f, np.column_stack([terms.jac_lam, terms.jac_q[:, released] * scale])

    def tangent(jac, previous=None):
        t = np.linalg.svd(jac)[2][-1]
        reference = previous if previous is not None else np.array([0, 0, 0, 1.0])
        return t if t @ reference > 0 else -t

    f, jac = evaluate(y)
    t = tangent(jac)
    if t[3] <= 0.0:
        raise NoSingularityError('the released joint cannot extend from the release start')
    points = [y.copy()]
    h = MAX_STEP_FACTOR * step    # the longest step first: halved where the corrector fails
    for _ in range(max_steps):
        predicted = y + h * t
        y_new, converged, previous = predicted.copy(), False, np.inf
        for iteration in range(8):
            f, jac = evaluate(y_new)
            system = np.vstack([jac, t])
            correction = np.linalg.solve(system, -np.append(f, t @ (y_new - predicted)))
            y_new += correction
            size = np.max(np.abs(correction))
            if newton_converged(size, previous):
                converged = True
                break
            previous = size
        lam_ok = np.all((y_new[:3] > 0.0) & (y_new[:3] < geom.lam_upper))
        if not converged or np.linalg.norm(y_new - predicted) > 0.5 * h:
            h /= 2.0
            if h < 1e-9:
                raise NoSingularityError('branch tracing failed to converge (step below 1e-9)')
            continue
        if not lam_ok:
            raise NoSingularityError('the working branch leaves the working mode '
                                     '(0 < lam < lam_upper) before any fold')
        # The tangent from the corrector's last Jacobian, within one final Newton step
        # (NEWTON_FINAL_STEP) of y_new: accurate far beyond what the step control needs.
        t_new = tangent(jac, t)
        points.append(y_new.copy())
        if t_new[3] <= 0.0:
            frac = t[3] / (t[3] - t_new[3])
            seed = y + frac * (y_new - y)
            pts = np.array(points)
            return Trace(pts[:, :3], pts[:, 3] * scale, seed[:3], float(seed[3] * scale),
                         float(np.linalg.norm(y_new - y)), scale)
        y, t = y_new, t_new
        if iteration <= 1:      # converged in two corrections: lengthen the step
            h = min(MAX_STEP_FACTOR * step, 1.5 * h)
    raise NoSingularityError(f'no fold within {max_steps} tracing steps')


@one_blas_thread
def solve_folds(params, released, q_locked, warm=None, start=None, allow_invalid=False,
                seed_neighbours=True, trace_failed=True):
    """
    Solve the singular readings of a batch of releases, with derivatives.

    `released` (N,) in {0, 1, 2}; `q_locked` (N, 2) m in increasing joint order; `warm` an
    earlier :class:`Folds` of the same releases (e.g. for nearby parameters inside LM) whose
    folds seed Newton directly; entries whose warm solve fails validation or moves more than
    WARM_START_MAX_MOVE are traced cold and flagged in `.cold`. `start` (N,) or scalar: the
    released joints' readings at release (default: mean of the locked readings). Returns
    :class:`Folds`; raises NoSingularityError naming the first bad release, unless
    `allow_invalid`, which marks such releases in `.valid` instead (their values are
    meaningless). Cold releases are solved in batches (`seed_neighbours`): a few are traced,
    the others seeded from the nearest solved release of the same joint in locked-level space
    (see :func:`_cold_folds`); without it every cold release is traced. With `warm` and
    `trace_failed` False, releases whose warm solve fails are not traced but marked invalid
    (needs `allow_invalid`): the folds that follow the parameter change continuously.
    """
    released, q_locked = checked_release(released, q_locked)
    n = released.size
    starts = np.array(np.broadcast_to(np.mean(q_locked, axis=1) if start is None else start,
                                      (n,)), dtype=float)
    start_triples = full_readings(released, q_locked, starts)
    lam = np.full((n, 3), np.nan)
    start_lam = np.full((n, 3), np.nan)
    q_rel = np.full(n, np.nan)
    cold = np.ones(n, dtype=bool)
    if warm is not None:
        if warm.released.shape != (n,) or np.any(warm.released != released):
            raise ValueError('warm start must come from the same releases')
        # The release must still start in the working mode for the fold to be met: the
        # starts are solved in the same batched evaluations as the folds.
        lam_w, q_w, ok, _, start_w, start_ok = _fold_and_start_newton(
            params, released, q_locked, warm.lam, warm.q_star, start_triples, warm.start_lam)
        ok &= np.max(np.abs(lam_w - warm.lam), axis=1) < WARM_START_MAX_MOVE
        ok &= np.all((lam_w > 0.0) & (lam_w < geometry(params).lam_upper), axis=1)
        ok &= start_ok & (np.max(np.abs(start_w - warm.start_lam), axis=1) < WARM_START_MAX_MOVE)
        lam[ok], q_rel[ok], start_lam[ok], cold = lam_w[ok], q_w[ok], start_w[ok], ~ok
    if warm is not None and not trace_failed:
        if not allow_invalid:
            raise ValueError('trace_failed=False marks failed warm solves invalid: it needs '
                             'allow_invalid=True')
    else:
        _cold_folds(params, released, q_locked, starts, start_triples, np.flatnonzero(cold),
                    lam, q_rel, start_lam, allow_invalid, seed_neighbours)
    return _finish(params, released, q_locked, lam, q_rel, cold, starts, start_lam,
                   allow_invalid)


def _cold_folds(params, released, q_locked, starts, start_triples, todo, lam, q_rel, start_lam,
                allow_invalid, seed_neighbours):
    """
    Solve the folds of releases `todo` in place (lam, q_rel, start_lam), without warm starts.

    One release (the nearest its joint's locked-level centroid) is traced; the other joints
    start from its image under the 3-fold symmetry (:func:`_image_origins`; traced too where
    that fails). Every release walks from its joint's origin in locked-level space in steps of
    at most NEIGHBOUR_RADIUS, all walks batched: at each step fold Newton starts from the
    first-order prediction of the fold (its sensitivity to the locked readings), and the
    start assembly from the prediction of the start. A step is accepted under the warm-start
    checks (converged, leg angles within WARM_START_MAX_MOVE of the prediction, in the
    working-mode box, start assembles near its prediction); a release whose walk fails is
    traced (the reference method). The folds met are the same: a fold and its start move
    continuously with the locked readings.
    """
    todo = np.asarray(todo, dtype=int)
    upper = geometry(params).lam_upper

    def trace(i):
        try:
            lam[i], q_rel[i], start_lam[i] = _cold_fold(params, released[i], q_locked[i],
                                                        starts[i])
            return True
        except NoSingularityError:
            if not allow_invalid:
                raise
            return False

    if not seed_neighbours:
        for i in todo:
            trace(i)
        return
    origins, walkers, anchors = {}, [], []

    def trace_anchor(joint, rows):
        """Trace the release of `rows` nearest their centroid that traces; it is the origin."""
        order = np.argsort(np.linalg.norm(q_locked[rows] - q_locked[rows].mean(axis=0), axis=1))
        anchor = next((int(rows[n]) for n in order if trace(rows[n])), None)
        if anchor is not None:
            origins[joint] = (q_locked[anchor], starts[anchor], lam[anchor], q_rel[anchor],
                              start_lam[anchor])
            anchors.append(anchor)

    for joint in range(3):
        rows = todo[released[todo] == joint]
        if rows.size and not origins:
            trace_anchor(joint, rows)
        if rows.size and origins:
            walkers.append((joint, rows))
    origins.update(_image_origins(params, [j for j, _ in walkers if j not in origins], origins))
    for joint, rows in walkers:
        if joint not in origins:    # no image of another joint's fold: trace one of its own
            trace_anchor(joint, rows)
    rows = [r for j, r in walkers if j in origins]
    rows = np.setdiff1d(np.concatenate(rows) if rows else np.zeros(0, dtype=int), anchors)
    if rows.size == 0:
        return
    joints = sorted(origins)
    origin_slopes = _fold_newton(
        params, np.array(joints), np.array([origins[j][0] for j in joints]),
        np.array([origins[j][2] for j in joints]), np.array([origins[j][3] for j in joints]),
        sensitivity=True)[3]
    locked, start, lam_w, q_w, start_w = (
        np.array([origins[j][f] for j in released[rows]], dtype=float) for f in range(5))
    # First-order predictor of each walker's fold (Newton then starts within O(step^2)).
    slope_w = origin_slopes[np.searchsorted(joints, released[rows])]
    walking = np.ones(rows.size, dtype=bool)
    arrived = np.zeros(rows.size, dtype=bool)
    while np.any(walking):
        n = np.flatnonzero(walking)
        gap = q_locked[rows[n]] - locked[n]
        distance = np.linalg.norm(gap, axis=1)
        fraction = np.minimum(1.0, NEIGHBOUR_RADIUS / np.maximum(distance, 1e-300))
        next_locked = locked[n] + fraction[:, None] * gap
        next_start = start[n] + fraction * (starts[rows[n]] - start[n])
        predicted = np.einsum('nij,nj->ni', slope_w[n], next_locked - locked[n])
        previous = full_readings(released[rows[n]], locked[n], start[n])
        triples = full_readings(released[rows[n]], next_locked, next_start)
        start_guess = _closure_predictor(params, start_w[n], previous, triples)
        lam_n, q_n, ok, slope_n, start_n, start_ok = _fold_and_start_newton(
            params, released[rows[n]], next_locked, lam_w[n] + predicted[:, :3],
            q_w[n] + predicted[:, 3], triples, start_guess, sensitivity=True)
        # Continuity: Newton ends near the first-order prediction (within O(step^2)).
        ok &= np.max(np.abs(lam_n - lam_w[n] - predicted[:, :3]), axis=1) < WARM_START_MAX_MOVE
        ok &= np.all((lam_n > 0.0) & (lam_n < upper), axis=1)
        ok &= start_ok & (np.max(np.abs(start_n - start_guess), axis=1) < WARM_START_MAX_MOVE)
        step = n[ok]
        locked[step], start[step] = next_locked[ok], next_start[ok]
        lam_w[step], q_w[step], start_w[step] = lam_n[ok], q_n[ok], start_n[ok]
        slope_w[step] = slope_n[ok]
        done = step[fraction[ok] >= 1.0]
        arrived[done] = True
        walking[done] = False
        walking[n[~ok]] = False
    lam[rows[arrived]], q_rel[rows[arrived]] = lam_w[arrived], q_w[arrived]
    start_lam[rows[arrived]] = start_w[arrived]
    for i in rows[~arrived]:
        trace(i)


def _closure_predictor(params, lam, q, q_next):
    """Return lam (N, 3) rad predicted to first order at readings q_next from a closed (lam, q)."""
    terms = loop_terms(params, lam, q)
    change = np.einsum('nkj,nj->nk', terms.jac_q, q_next - q)
    with np.errstate(all='ignore'):
        try:
            step = np.linalg.solve(terms.jac_lam, -change[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return lam
    return np.where(np.all(np.isfinite(step), axis=1, keepdims=True), lam + step, lam)


def _image_origins(params, joints, origins):
    """
    Return {joint: solved release} for `joints` from another joint's, by the 3-fold symmetry.

    For a symmetric robot, relabelling the branches m -> m + s (s = joint - source mod 3) maps
    a fold of the source joint's release onto a fold of `joint`'s; for a robot near symmetry
    that image seeds fold Newton like a warm start after a parameter change, under the same
    checks (all joints in one batch). A solved release is (locked (2,), start, lam (3,), q,
    start_lam (3,)); joints whose image fails the checks (or with no source) are left out:
    the caller traces them.
    """
    if not origins or not joints:
        return {}
    source, (locked, start, lam, q, start_lam) = next(iter(origins.items()))
    shifts = [(joint - source) % 3 for joint in joints]
    one = np.array([source])
    readings = np.array([np.roll(full_readings(one, locked[None, :], q)[0], s) for s in shifts])
    start_triples = np.array([np.roll(full_readings(one, locked[None, :], start)[0], s)
                              for s in shifts])
    image_locked = np.array([r[list(LOCKED_JOINTS[j])] for r, j in zip(readings, joints)])
    seed_lam = np.array([np.roll(lam, s) for s in shifts])
    seed_start_lam = np.array([np.roll(start_lam, s) for s in shifts])
    rows = np.arange(len(joints))
    lam_n, q_n, ok, _, start_n, start_ok = _fold_and_start_newton(
        params, np.array(joints), image_locked, seed_lam, readings[rows, joints], start_triples,
        seed_start_lam)
    upper = geometry(params).lam_upper
    ok &= (start_ok & np.all((lam_n > 0.0) & (lam_n < upper), axis=1)
           & (np.max(np.abs(lam_n - seed_lam), axis=1) < WARM_START_MAX_MOVE)
           & (np.max(np.abs(start_n - seed_start_lam), axis=1) < WARM_START_MAX_MOVE))
    return {joint: (image_locked[n], start_triples[n, joint], lam_n[n], q_n[n], start_n[n])
            for n, joint in enumerate(joints) if ok[n]}


def _cold_fold(params, released, q_locked, start):
    """Trace one release's branch and Newton-solve its first fold; return (lam, q, lam0)."""
    trace = trace_release(params, released, q_locked, start=start)
    lam, q, _ = _fold_newton(params, np.array([released]), q_locked[None, :],
                             trace.seed_lam[None, :], np.array([trace.seed_q]))
    if not (trace.near_seed(lam[0], q[0]) and q[0] >= trace.q_released.max() - 1e-12):
        raise NoSingularityError(f'the fold Newton left the traced branch (released joint '
                                 f'{released}, locked readings {q_locked.tolist()} m)')
    return lam[0], q[0], trace.lam[0]


def singular_reading(params, released, q_locked, start=None):
    """
    Return the singular reading (m) of joint `released` with the others locked at `q_locked`.

    `released` in {0, 1, 2}; `q_locked` the two other encoder readings (m) in increasing joint
    order; `start` the released joint's reading at release (default: their mean). The value is
    the first fold met along the working branch from the start. Raises NoSingularityError.
    """
    return float(solve_folds(params, released, q_locked, start=start).q_star[0])


def singular_reading_derivatives(params, released, q_locked, start=None):
    """Return (q* (m), dq*/dk (P,), dq*/dq_locked (2,)) for one release (envelope theorem)."""
    folds = solve_folds(params, released, q_locked, start=start)
    return float(folds.q_star[0]), folds.dq_dk[0], folds.dq_dlocked[0]


def _closes(params, q, lam0, max_iter=100, tolerance=1e-15):
    """Paper-style feasibility: minimise |f|^2 (damped Gauss-Newton); return (ok, lam)."""
    geom = geometry(params)
    lam = lam0.copy()
    terms = loop_terms(params, lam, q, geom)
    cost = terms.f @ terms.f
    damping = 1e-12
    for _ in range(max_iter):
        if cost <= tolerance ** 2:
            break
        jac = terms.jac_lam
        normal = jac.T @ jac
        step = np.linalg.solve(normal + damping * np.trace(normal) * np.eye(3), -jac.T @ terms.f)
        trial = loop_terms(params, lam + step, q, geom)
        trial_cost = trial.f @ trial.f
        if trial_cost < cost:
            lam, terms, cost = lam + step, trial, trial_cost
            damping = max(damping / 10.0, 1e-15)
        else:
            damping *= 10.0
            if damping > 1e6:
                break
    feasible = cost <= tolerance ** 2 and np.all((lam > 0) & (lam < geom.lam_upper))
    return bool(feasible), lam


def singular_reading_bisection(params, released, q_locked, tol=1e-13, start=None):
    """
    Return the singular reading (m) by the paper's method: bisection on FDS feasibility.

    The lower bracket is the release start (default: the mean of the locked readings); the
    upper bracket grows in steps of 1 to 4 mm until the loop no longer closes in the working
    mode; each test minimises the sum of *squares* of the closure residuals from the last
    feasible assembly, and passes below `tol`-level residuals. Reference only: slow, and a
    later feasible region within one step of the first fold would mislead it.
    """
    rel, locked = checked_release(released, q_locked)
    released, q_locked = int(rel[0]), locked[0]
    lower = float(np.mean(q_locked)) if start is None else float(start)
    first = lower
    lam = _assemble_start(params, released, q_locked, lower)

    def feasible(value, lam):
        q = full_readings(np.array([released]), q_locked[None, :], value)[0]
        return _closes(params, q, lam)

    # Grow the upper bracket in steps of at most 4 mm, and only along the working mode
    # (det > 0): a longer jump, warm-started, can land on a later feasible region.
    width = 1e-3
    while True:
        upper = lower + width
        ok, lam_up = feasible(upper, lam)
        if ok:
            q = full_readings(np.array([released]), q_locked[None, :], upper)[0]
            ok = np.linalg.det(loop_terms(params, lam_up, q).jac_lam) > 0.0
        if not ok:
            break
        lower, lam, width = upper, lam_up, min(2.0 * width, 4e-3)
        if upper - first > 0.5:
            raise NoSingularityError('the loop closes up to 0.5 m above the release start')
    while upper - lower > tol:
        middle = 0.5 * (lower + upper)
        ok, lam_mid = feasible(middle, lam)
        if ok:
            lower, lam = middle, lam_mid
        else:
            upper = middle
    # Where the loop stops closing must be a fold (df/dlam singular), not the branch leaving
    # the working-mode box.
    q = full_readings(np.array([released]), q_locked[None, :], lower)[0]
    singular = np.linalg.svd(loop_terms(params, lam, q).jac_lam, compute_uv=False)
    if not singular[-1] < 1e-4 * singular[0]:
        raise NoSingularityError('the working branch leaves the working mode before any fold')
    return 0.5 * (lower + upper)
