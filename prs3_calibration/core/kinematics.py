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
Closure equations of the 3-PRS loop, their derivatives, and the FDS and IDS.

Written once for every kinematic model (core.models; docs/design.md sections 2 and 8): branch
i's spherical joint sits at S_i = a_i + (d0_i + q_i) r_i + l_i (cos lam_i e1_i + sin lam_i e2_i)
(the 12-parameter model: a_i = 0, r_i at azimuth th_i = (0, alpha, beta) and inclination g_i,
e1_i = -h_i, e2_i = z); the closure residuals f = (f01, f12, f20),
f_ij = |S_i - S_j|^2 - |p_i - p_j|^2 (m^2), p_i the platform joints in the platform frame.
Every function takes parameters of either model and is vectorised: `lam` and `q` may carry
any leading batch shape (..., 3).

Platform orientation: R = Rz(phi) Ry(theta) Rx(psi); `psi` and `theta` are the tilt angles the
IDS takes, `phi` and the horizontal position are the dependent (parasitic) motions.
"""

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from prs3_calibration.core.model_lookup import model_named
from prs3_calibration.core.threads import one_blas_thread

#: Leg pairs of the closure equations, in residual order.
PAIRS = ((0, 1), (1, 2), (2, 0))
#: PAIR_SIGNS[k, m] = +1 / -1 when branch m is the first / second branch of pair k, else 0.
PAIR_SIGNS = np.array([[1.0, -1.0, 0.0], [0.0, 1.0, -1.0], [-1.0, 0.0, 1.0]])
#: Closure residual (m^2) below which a loop counts as closed.
CLOSURE_TOLERANCE = 1e-13
_EZ = np.array([0.0, 0.0, 1.0])
_NEXT = [1, 2, 0]
_BRANCHES, _NEXT_BRANCHES = np.arange(3), np.array(_NEXT)


class KinematicsError(ValueError):
    """Base class of the kinematic failures (a ValueError: the input cannot be served)."""


class NoAssemblyError(KinematicsError):
    """The loop cannot close in the working mode for these encoder readings."""


class UnreachablePoseError(KinematicsError):
    """No working-mode encoder readings reach the requested platform pose."""


@dataclass(frozen=True)
class Geometry:
    """
    Per-robot constants derived from the parameters of either model (radians, metres).

    Per branch i (rows): `origin` a_i, `rail` r_i, `e1`, `e2` the leg's zero and quarter-turn
    directions on its joint circle, `leg_length`, `d0`, `platform` p_i in the platform frame,
    `platform_sq` |p_i - p_j|^2 per pair, `lam_upper` the working-mode bound on lam (where the
    leg is normal to its rail). `azimuth`, `radial` h_i and `gamma` describe the rails;
    `start_radius` feeds the level start. `jacobian` ({field: (..., P)}) is the exact
    derivative of the fields with respect to the model's parameters.
    """

    model: object
    vector: np.ndarray
    origin: np.ndarray
    rail: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    leg_length: np.ndarray
    d0: np.ndarray
    platform: np.ndarray
    platform_sq: np.ndarray
    lam_upper: np.ndarray
    azimuth: np.ndarray
    radial: np.ndarray
    gamma: np.ndarray
    start_radius: np.ndarray

    @cached_property
    def leg_e1(self):
        """Return l_i e1_i (3, 3) m: the leg vector at lam_i = 0, rows."""
        return self.leg_length[:, None] * self.e1

    @cached_property
    def leg_e2(self):
        """Return l_i e2_i (3, 3) m: the leg vector at lam_i = 90 deg, rows."""
        return self.leg_length[:, None] * self.e2

    @cached_property
    def next_rail(self):
        """Return the rails r_(i+1) (3, 3), rows: the second branch of each pair."""
        return self.rail[_NEXT_BRANCHES]

    @cached_property
    def jacobian(self):
        """Return {field: d field / dk} (trailing axis: the model's parameters), exact."""
        jac = self.model.geometry_jacobian(self.vector)
        diff = PAIR_SIGNS @ self.platform
        jac['platform_sq'] = 2.0 * np.einsum('kx,kxp->kp', diff,
                                             np.einsum('km,mxp->kxp', PAIR_SIGNS,
                                                       jac['platform']))
        return jac


def geometry(params):
    """Return the :class:`Geometry` of `params` (parameters of any kinematic model)."""
    key = (params.model.name, params.as_vector().tobytes())
    return _cached_geometry(key)


@lru_cache(maxsize=64)
def _cached_geometry(key):
    name, raw = key
    model = model_named(name)
    vector = np.frombuffer(raw, dtype=float).copy()
    fields = {n: np.array(v, dtype=float) for n, v in model.geometry_map(vector).items()}
    fields.update(model.describe(vector))
    diff = PAIR_SIGNS @ fields['platform']
    fields['platform_sq'] = np.einsum('kx,kx->k', diff, diff)
    for value in fields.values():
        value.setflags(write=False)
    vector.setflags(write=False)
    return Geometry(model=model, vector=vector, **fields)


@dataclass(frozen=True)
class LoopTerms:
    """
    The closure residuals and first derivatives at a batch of loop states.

    Shapes (batch ...): `joints` S_i (..., 3, 3); `leg_dir` u_i = dS_i/dlam_i (..., 3, 3);
    `leg_second` d^2 S_i / dlam_i^2 (..., 3, 3);
    `pair_vec` e_k = a_i - a_j (..., 3, 3); `f` (..., 3) m^2; `jac_lam` df/dlam (..., 3, 3)
    m^2/rad; `jac_q` df/dq (..., 3, 3) m (also df/dd0).
    """

    geometry: Geometry
    lam: np.ndarray
    d: np.ndarray
    joints: np.ndarray
    leg_dir: np.ndarray
    leg_second: np.ndarray
    pair_vec: np.ndarray
    f: np.ndarray
    jac_lam: np.ndarray
    jac_q: np.ndarray


def loop_terms(params, lam, q, geom=None):
    """Evaluate the closure residuals and their first derivatives (see :class:`LoopTerms`)."""
    g = geometry(params) if geom is None else geom
    lam = np.asarray(lam, dtype=float)
    d = np.asarray(q, dtype=float) + g.d0
    cl, sl = np.cos(lam), np.sin(lam)
    # einsum broadcasts the (..., 3) angles over the (3, 3) leg vectors faster than `*` does.
    circle = np.einsum('...m,mx->...mx', cl, g.leg_e1) + np.einsum('...m,mx->...mx', sl, g.leg_e2)
    joints = np.einsum('...m,mx->...mx', d, g.rail) + circle + g.origin
    leg_dir = np.einsum('...m,mx->...mx', cl, g.leg_e2) - np.einsum('...m,mx->...mx', sl, g.leg_e1)
    # Pair k joins branches PAIRS[k] = (k, k + 1 mod 3): e_k = S_k - S_(k+1) (PAIR_SIGNS rows),
    # so row k of each Jacobian has two non-zero entries: +2 e_k.x_k and -2 e_k.x_(k+1).
    pair_vec = joints - joints[..., _NEXT_BRANCHES, :]
    f = np.einsum('...kx,...kx->...k', pair_vec, pair_vec) - g.platform_sq
    jac_lam = np.zeros(lam.shape + (3,))
    jac_lam[..., _BRANCHES, _BRANCHES] = np.einsum('...kx,...kx->...k', pair_vec, leg_dir)
    jac_lam[..., _BRANCHES, _NEXT_BRANCHES] = -np.einsum('...kx,...kx->...k', pair_vec,
                                                         leg_dir[..., _NEXT_BRANCHES, :])
    jac_lam *= 2.0
    jac_q = np.zeros(lam.shape + (3,))
    jac_q[..., _BRANCHES, _BRANCHES] = np.einsum('...kx,kx->...k', pair_vec, g.rail)
    jac_q[..., _BRANCHES, _NEXT_BRANCHES] = -np.einsum('...kx,kx->...k', pair_vec, g.next_rail)
    jac_q *= 2.0
    return LoopTerms(g, lam, d, joints, leg_dir, -circle, pair_vec, f, jac_lam, jac_q)


def closure(params, lam, q):
    """Return the closure residuals f = (f01, f12, f20) (m^2), shape (..., 3)."""
    return loop_terms(params, lam, q).f


def level_start(params, q):
    """
    Return the eq. 9 start lam_i = arccos((d_i cos g_i - r_p) / l_i) (rad), shape (..., 3).

    It is the exact solution for a symmetric robot at equal readings (level platform). The
    arccos argument is clipped to [-1, 1] where a leg cannot reach a level platform.
    """
    g = geometry(params)
    d = np.asarray(q, dtype=float) + g.d0 + np.einsum('mx,mx->m', g.origin, g.rail)
    with np.errstate(invalid='ignore'):
        ratio = (d * np.cos(g.gamma) - g.start_radius) / g.leg_length
    return np.arccos(np.clip(ratio, -1.0, 1.0))


def in_working_mode(params, lam, jac_lam):
    """
    Return a boolean mask (...,): the working mode 0 < lam_i < lam_upper_i, det > 0.

    lam_upper_i is where the leg of branch i is normal to its rail (90 deg - gamma_i in the
    12-parameter model, see :class:`Geometry`).
    """
    lam = np.asarray(lam)
    in_box = np.all((lam > 0.0) & (lam < geometry(params).lam_upper), axis=-1)
    with np.errstate(invalid='ignore'):     # unsolved (NaN) poses are not in the mode
        return in_box & (np.linalg.det(jac_lam) > 0.0)


#: Newton's last step (rad, m): converging quadratically, a step this small below the previous
#: one leaves an error of order its square (1e-18), far below rounding.
NEWTON_FINAL_STEP = 1e-9


def newton_converged(step_size, previous_size):
    """
    Return where Newton has converged, from this and the previous step's size (rad, m).

    Converged: the step is at rounding level (1e-14), or it is below NEWTON_FINAL_STEP and
    below 1e-3 of the step before (quadratic convergence observed: the error left is of order
    the step squared). A slowly converging entry goes on to the rounding level.
    """
    return (step_size < 1e-14) | ((step_size < NEWTON_FINAL_STEP)
                                  & (step_size < 1e-3 * previous_size))


def solve_closure(params, q, lam0, max_iter=40, max_step=0.2):
    """
    Newton-solve f(lam; q) = 0 from `lam0`, batched; return (lam, converged mask).

    Steps are capped at `max_step` rad so Newton stays in the basin it starts in. Converged
    entries have |f| <= CLOSURE_TOLERANCE; no working-mode check is made here.
    """
    lam, converged, _ = _newton_closure(params, q, lam0, max_iter, max_step)
    return lam, converged


def _newton_closure(params, q, lam0, max_iter=40, max_step=0.2):
    """Return (lam, converged mask, LoopTerms at lam): :func:`solve_closure` and its terms."""
    q = np.asarray(q, dtype=float)
    lam = np.array(np.broadcast_to(lam0, q.shape), dtype=float)
    geom = geometry(params)
    done = np.zeros(q.shape[:-1], dtype=bool)
    previous = np.full(q.shape[:-1], np.inf)
    for _ in range(max_iter):
        terms = loop_terms(params, lam, q, geom)
        try:
            step, size = closure_step(terms, max_step)
        except np.linalg.LinAlgError:
            break
        lam = np.where(done[..., None], lam, lam + step)
        # An entry whose step is not finite cannot move: it stops (and fails the check below).
        done |= newton_converged(size, previous) | ~np.isfinite(size)
        previous = size
        if np.all(done):
            break
    terms = loop_terms(params, lam, q, geom)
    return lam, closed(terms), terms


def closure_step(terms, max_step=0.2):
    """
    Return (Newton step (..., 3) rad, its size (...)) on the closure at `terms`.

    The step is capped at `max_step` rad (Newton stays in the basin it starts in); where it
    is not finite it is 0 and its size is not finite. Raises LinAlgError on a singular system.
    """
    step = np.linalg.solve(terms.jac_lam, -terms.f[..., None])[..., 0]
    size = np.max(np.abs(step), axis=-1)
    finite = np.isfinite(size)[..., None]
    scale = np.minimum(1.0, max_step / np.maximum(size, 1e-300))[..., None]
    return np.where(finite, step * scale, 0.0), size


def closed(terms):
    """Return where the loop at `terms` closes: finite residuals within CLOSURE_TOLERANCE."""
    return np.all(np.isfinite(terms.f), axis=-1) & (
        np.max(np.abs(terms.f), axis=-1) <= CLOSURE_TOLERANCE)


@dataclass(frozen=True)
class Assembly:
    """
    A closed loop: leg angles, spherical-joint centres and the platform pose.

    `lam` (3,) rad; `joints` (3, 3) spherical joint centres in the base frame (m), rows;
    `position` (3,) platform centre (m); `rotation` (3, 3); `q` (3,) encoder readings (m).
    Batched results carry a leading batch shape on every array.
    """

    q: np.ndarray
    lam: np.ndarray
    joints: np.ndarray
    position: np.ndarray
    rotation: np.ndarray

    @property
    def tilt(self):
        """Return (psi, theta) (rad): the tilt angles of R = Rz(phi) Ry(theta) Rx(psi)."""
        return euler_tilt(self.rotation)

    @property
    def heading(self):
        """Return phi (rad), the parasitic rotation about the vertical."""
        r = self.rotation
        return np.arctan2(r[..., 1, 0], r[..., 0, 0])


def _triangle_frame(points):
    """Return an orthonormal frame (..., 3, 3) (columns) attached to three points (..., 3, 3)."""
    x = points[..., 1, :] - points[..., 0, :]
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.cross(x, points[..., 2, :] - points[..., 0, :])
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def platform_pose(params, joints):
    """Return (position (..., 3) m, rotation (..., 3, 3)) mapping a'_i onto the joints a_i."""
    platform = geometry(params).platform
    rotation = _triangle_frame(joints) @ _triangle_frame(platform).T
    position = joints.mean(axis=-2) - np.einsum('...ij,j->...i', rotation, platform.mean(axis=0))
    return position, rotation


def euler_tilt(rotation):
    """Return (psi, theta) (rad) of R = Rz(phi) Ry(theta) Rx(psi), batched."""
    r = np.asarray(rotation)
    theta = np.arctan2(-r[..., 2, 0], np.hypot(r[..., 2, 1], r[..., 2, 2]))
    psi = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    return psi, theta


def rotation_zyx(phi, theta, psi):
    """Return R = Rz(phi) Ry(theta) Rx(psi), batched over the angles' common shape (rad)."""
    phi, theta, psi = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (phi, theta, psi)))
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack([
        np.stack([cf * ct, cf * st * sp - sf * cp, cf * st * cp + sf * sp], axis=-1),
        np.stack([sf * ct, sf * st * sp + cf * cp, sf * st * cp - cf * sp], axis=-1),
        np.stack([-st, ct * sp, ct * cp], axis=-1),
    ], axis=-2)


def _checked_readings(q):
    try:
        q = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'encoder readings q must be numbers (m), got {q!r}') from None
    if q.ndim == 0 or q.shape[-1] != 3:
        raise ValueError(f'encoder readings q must have shape (..., 3), got {q.shape}')
    if not np.all(np.isfinite(q)):
        raise ValueError('encoder readings q must be finite (m)')
    return q


def _assemble_by_search(params, q, per_axis=6):
    """
    Return the working-mode lam (3,) at one triple q by multi-start Newton over the box.

    The working mode is the unique closure solution in 0 < lam_i < lam_upper_i with
    det(df/dlam) > 0 (docs/design.md 2), so any start that converges there finds it; a grid of
    starts covers configurations near a fold, where Newton from eq. 9 lands on a neighbour.
    """
    fractions = (np.arange(per_axis) + 0.5) / per_axis
    grid = np.stack(np.meshgrid(fractions, fractions, fractions, indexing='ij'), axis=-1)
    starts = grid.reshape(-1, 3) * geometry(params).lam_upper
    triples = np.broadcast_to(q, starts.shape)
    lam, converged = solve_closure(params, triples, starts)
    ok = converged & in_working_mode(params, lam, loop_terms(params, lam, triples).jac_lam)
    if not np.any(ok):
        raise NoAssemblyError(f'no working-mode assembly for encoder readings {q.tolist()} m')
    return lam[np.flatnonzero(ok)[0]]


def assemble(params, q, lam0=None, search=True):
    """
    Return (lam (..., 3) rad, ok (...) mask): working-mode assemblies at readings q (m).

    Newton on the 3x3 closure system from the eq. 9 start (or `lam0`); a result in the box
    0 < lam_i < lam_upper_i with det(df/dlam) > 0 is the working mode (docs/design.md 2). With
    `search`, entries Newton misses (far from the start, near a fold, strongly tilted or
    asymmetric robots) are searched by multi-start Newton over the box. Never raises for a loop
    that does not close: `ok` is False there.
    """
    q = _checked_readings(q)
    start = level_start(params, q) if lam0 is None else lam0
    lam, converged, terms = _newton_closure(params, q, start)
    ok = converged & in_working_mode(params, lam, terms.jac_lam)
    if search and not np.all(ok):
        flat_q, flat_lam = q.reshape(-1, 3), lam.reshape(-1, 3).copy()
        flat_ok = ok.reshape(-1).copy()
        for n in np.flatnonzero(~flat_ok):
            try:
                flat_lam[n] = _assemble_by_search(params, flat_q[n])
                flat_ok[n] = True
            except NoAssemblyError:
                pass
        lam, ok = flat_lam.reshape(q.shape), flat_ok.reshape(q.shape[:-1])
    return lam, ok


@one_blas_thread
def forward_kinematics(params, q, lam0=None):
    """
    Solve the FDS: the working-mode assembly at encoder readings `q` (m), shape (..., 3).

    See :func:`assemble` for the method. Raises NoAssemblyError when the loop cannot close in
    the working mode.
    """
    q = _checked_readings(q)
    lam, ok = assemble(params, q, lam0)
    if not np.all(ok):
        bad = np.atleast_2d(q.reshape(-1, 3))[np.flatnonzero(~ok.reshape(-1))[0]]
        raise NoAssemblyError(f'the loop does not close in the working mode for encoder '
                              f'readings {bad.tolist()} m ({np.count_nonzero(~ok)} of '
                              f'{ok.size} configurations)')
    terms = loop_terms(params, lam, q)
    position, rotation = platform_pose(params, terms.joints)
    return Assembly(q, lam, terms.joints, position, rotation)


def _plane_residuals(geom, position, rotation):
    """Return each joint's distance from its leg plane (m), (..., 3), and the joints."""
    joints = position[..., None, :] + np.einsum('...ij,mj->...mi', rotation, geom.platform)
    normal = np.stack([-geom.radial[:, 1], geom.radial[:, 0], np.zeros(3)], axis=1)
    return np.einsum('...mx,mx->...m', joints, normal), joints, normal


def inverse_kinematics(params, z, psi, theta):
    """
    Solve the IDS: encoder readings q (m), shape (..., 3), for a platform pose.

    `z` platform-centre height (m), `psi`, `theta` tilt angles (rad); the dependent x, y and phi
    follow from the constraint that each spherical joint stays in its leg plane. Raises
    UnreachablePoseError when a leg cannot reach its joint in the working mode.
    """
    return _inverse(params, z, psi, theta)[0]


def _inverse(params, z, psi, theta):
    """Solve the IDS; return (q (..., 3) m, lam (..., 3) rad); raise UnreachablePoseError."""
    q, lam, reason = inverse_kinematics_masked(params, z, psi, theta)
    failed = [why for why in np.asarray(reason).reshape(-1) if why]
    if failed:
        raise UnreachablePoseError(f'{failed[0]} ({len(failed)} of {np.size(reason)} poses)')
    return q, lam


def inverse_kinematics_masked(params, z, psi, theta, max_iter=30):
    """
    Solve the IDS for a batch of poses without raising for unreachable ones.

    Returns (q (..., 3) m, lam (..., 3) rad, reason (...) str array: '' where reachable, else
    why not). See :func:`inverse_kinematics` for the arguments. The closed-form solution of
    the nearest 12-parameter robot starts Newton on the 9 equations S_i(lam_i, q_i) = P + R p_i
    in (x, y, phi, q, lam) of the model itself (for a 12-parameter robot the start is exact).
    """
    z, psi, theta = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (z, psi, theta)))
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(psi)) and np.all(np.isfinite(theta))):
        raise ValueError('pose z (m), psi and theta (rad) must be finite')
    q, lam, reason, xyphi = _inverse_12(params.approximate_12(), z, psi, theta, max_iter)
    geom = geometry(params)
    unknowns = np.concatenate([xyphi, q, lam], axis=-1)
    tilt_rotation = rotation_zyx(np.zeros_like(z), theta, psi)
    for _ in range(max_iter):
        residual, jac = _pose_closure(geom, unknowns, z, tilt_rotation)
        with np.errstate(all='ignore'):
            try:
                step = np.linalg.solve(jac, -residual[..., None])[..., 0]
            except np.linalg.LinAlgError:   # an exactly singular entry: least squares for all
                step = np.einsum('...ij,...j->...i', np.linalg.pinv(jac), -residual)
        step = np.where(np.isfinite(step), step, 0.0)
        unknowns = unknowns + step
        if np.max(np.abs(step), initial=0.0) < 1e-15:
            break
    residual, _ = _pose_closure(geom, unknowns, z, tilt_rotation)
    q, lam = unknowns[..., 3:6], unknowns[..., 6:9]
    closed = np.max(np.abs(residual), axis=-1, initial=0.0) <= 1e-12
    final = np.full(z.shape, '', dtype=object)
    unexplained = 'no platform position places every joint on its leg circle'
    final[~closed] = np.where(reason[~closed] == '', unexplained, reason[~closed])
    working = in_working_mode(params, lam, loop_terms(params, lam, q, geom).jac_lam)
    final[~working & (final == '')] = ('the pose is outside the working mode '
                                       '(0 < lam_i < lam_upper_i, det(df/dlam) > 0)')
    return q, lam, final


def _pose_closure(geom, unknowns, z, tilt_rotation):
    """Return S_i(lam_i, q_i) - (P + R p_i) (..., 9) and its Jacobian (..., 9, 9)."""
    x, y, phi = unknowns[..., 0], unknowns[..., 1], unknowns[..., 2]
    q, lam = unknowns[..., 3:6], unknowns[..., 6:9]
    cf, sf = np.cos(phi), np.sin(phi)
    zero, one = np.zeros_like(phi), np.ones_like(phi)
    heading = np.stack([np.stack([cf, -sf, zero], -1), np.stack([sf, cf, zero], -1),
                        np.stack([zero, zero, one], -1)], axis=-2)
    rotated = np.einsum('...ij,mj->...mi', heading @ tilt_rotation, geom.platform)
    position = np.stack([x, y, z], axis=-1)
    cl, sl = np.cos(lam)[..., None], np.sin(lam)[..., None]
    length = geom.leg_length[:, None]
    circle = length * (cl * geom.e1 + sl * geom.e2)
    joints = geom.origin + (q + geom.d0)[..., None] * geom.rail + circle
    residual = joints - position[..., None, :] - rotated                 # (..., 3, 3)
    jac = np.zeros(z.shape + (3, 3, 9))
    jac[..., :, 0, 0] = -1.0
    jac[..., :, 1, 1] = -1.0
    jac[..., :, :, 2] = -np.cross(_EZ, rotated)
    leg_dir = length * (cl * geom.e2 - sl * geom.e1)
    for m in range(3):
        jac[..., m, :, 3 + m] = geom.rail[m]
        jac[..., m, :, 6 + m] = leg_dir[..., m, :]
    return residual.reshape(z.shape + (9,)), jac.reshape(z.shape + (9, 9))


def _inverse_12(params, z, psi, theta, max_iter):
    """Closed-form IDS of a 12-parameter robot; return (q, lam, reason, (x, y, phi))."""
    geom = geometry(params)
    xyphi = np.zeros(z.shape + (3,))
    for _ in range(max_iter):
        position = np.stack([xyphi[..., 0], xyphi[..., 1], z], axis=-1)
        rotation = rotation_zyx(xyphi[..., 2], theta, psi)
        residual, joints, normal = _plane_residuals(geom, position, rotation)
        # d(joint)/dphi = ez x (joint - position) for a rotation about the vertical.
        dphi = np.cross(_EZ, joints - position[..., None, :])
        jac = np.concatenate([np.broadcast_to(normal[:, :2], residual.shape + (2,)),
                              np.einsum('...mx,mx->...m', dphi, normal)[..., None]], axis=-1)
        step = np.linalg.solve(jac, -residual[..., None])[..., 0]
        xyphi = xyphi + step
        if np.max(np.abs(step), initial=0.0) < 1e-15:
            break
    position = np.stack([xyphi[..., 0], xyphi[..., 1], z], axis=-1)
    rotation = rotation_zyx(xyphi[..., 2], theta, psi)
    residual, joints, _ = _plane_residuals(geom, position, rotation)
    reason = np.full(z.shape, '', dtype=object)
    reason[~np.all(np.abs(residual) <= 1e-12, axis=-1)] = (
        'no platform position keeps every joint in its leg plane')
    # In its leg plane, joint i sits at radius rho and height h; the revolute joint at distance
    # d along the rail solves |a - b| = l. The working mode (lam + gamma < 90 deg) is the root
    # beyond the joint's projection onto the rail.
    rho = np.einsum('...mx,mx->...m', joints, geom.radial)
    height = joints[..., 2]
    cg, sg = np.cos(geom.gamma), np.sin(geom.gamma)
    along = rho * cg + height * sg
    gap = geom.leg_length ** 2 - (rho * sg - height * cg) ** 2
    short = np.any(gap < 0.0, axis=-1)
    reason[short & (reason == '')] = 'a leg is too short to reach its spherical joint'
    d = along + np.sqrt(np.maximum(gap, 0.0))
    lam = np.arctan2(height - d * sg, d * cg - rho)
    return d - geom.d0, lam, reason, xyphi


def closure_second_terms(terms):
    """
    Return second-derivative building blocks at `terms`, each (..., 3, 3).

    `uu[m, c] = u_m . u_c` (m^2), `ru[m, c] = r_m . u_c` (m), `ew[k, c] = e_k . w_c` (m^2) with
    w_c = d^2 a_c / dlam_c^2; from them dJ[k, c]/dlam_m = 2 S[k, c] (S[k, m] uu[m, c] +
    delta_cm ew[k, c]) and dJ[k, c]/dq_m = 2 S[k, c] S[k, m] ru[m, c] (S = PAIR_SIGNS).
    """
    u = terms.leg_dir
    return (_row_dots(u, u), _row_dots(terms.geometry.rail, u),
            _row_dots(terms.pair_vec, terms.leg_second))


def _row_dots(a, b):
    """Return a_m . b_c (..., 3, 3) for rows a_m, b_c of (..., 3, 3) arrays (broadcast)."""
    # Three broadcast products: for 3-vectors faster than einsum or matmul on small batches.
    return (a[..., :, None, 0] * b[..., None, :, 0] + a[..., :, None, 1] * b[..., None, :, 1]
            + a[..., :, None, 2] * b[..., None, :, 2])


def closure_parameter_jacobian(params, terms):
    """
    Return df/dk (..., 3, P) (m^2 per m or rad) in the model's parameter order at `terms`.

    Chain rule through the exact geometry Jacobian: dS_m/dk = da + d dr + r dd0 + c dl +
    l (cos lam de1 + sin lam de2), c the unit leg direction; df_k/dk = 2 e_k . de_k - d|p|^2.
    """
    g = terms.geometry
    jac = g.jacobian
    cl, sl = np.cos(terms.lam)[..., None], np.sin(terms.lam)[..., None]
    direction = cl * g.e1 + sl * g.e2                                  # (..., 3, 3)
    d_joint = (jac['origin'] + terms.d[..., None, None] * jac['rail']
               + g.rail[:, :, None] * jac['d0'][:, None, :]
               + direction[..., None] * jac['leg_length'][:, None, :]
               + g.leg_length[:, None, None] * (cl[..., None] * jac['e1']
                                                + sl[..., None] * jac['e2']))
    d_pair = d_joint - d_joint[..., _NEXT, :, :]
    return 2.0 * (terms.pair_vec[..., None, :] @ d_pair)[..., 0, :] - jac['platform_sq']
