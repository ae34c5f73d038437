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
Test the FDS and IDS against the model equations of docs/design.md section 2, written anew.

Configurations are generated honestly on two robots (the nominal one and one with every leg
different): random platform poses that the IDS accepts, and random encoder triples in the
reading band that the FDS accepts. Every FDS result is checked with this file's own closure
equations, its own Jacobian and its own rotation convention, not with the code's.
"""

import math

import numpy as np
from prs3_calibration import (
    forward_kinematics, inverse_kinematics, KinematicParameters, NoAssemblyError,
    UnreachablePoseError)
from prs3_calibration.core import kinematics
import pytest
from test_model import asymmetric

#: Round-trip tolerance of the issue (m): the maths allows ~1e-15, the paper reports 1e-9.
ROUND_TRIP_TOLERANCE = 1e-12
#: Backward error of an FDS solution in f (m^2): ~30 ulp of |a_i - a_j|^2 ~ 0.03 m^2.
RESIDUAL_BACKWARD_ERROR = 1e-16
#: Reading band of the locked joints (m), docs/design.md section 6.
BAND = (0.22, 0.31)
PAIRS = ((0, 1), (1, 2), (2, 0))


def robots():
    """Return the two test robots by name."""
    return {'nominal': KinematicParameters.nominal(), 'asymmetric': asymmetric()}


# -- the model, written from docs/design.md section 2 ------------------------------------
def _angles(params):
    k = params.as_vector()
    return np.array([0.0, k[0], k[1]]), k[2], k[3:6], k[6:9], k[9:12]


def reference_joints(params, lam, q):
    """Return (b, a), each (..., 3, 3): revolute and spherical joint centres (m), per branch."""
    th, _, length, gamma, d0 = _angles(params)
    d = np.asarray(q, dtype=float) + d0
    lam = np.asarray(lam, dtype=float)
    b = np.stack([d * np.cos(th) * np.cos(gamma), d * np.sin(th) * np.cos(gamma),
                  d * np.sin(gamma)], axis=-1)
    a = b + np.stack([-length * np.cos(lam) * np.cos(th), -length * np.cos(lam) * np.sin(th),
                      length * np.sin(lam)], axis=-1)
    return b, a


def reference_platform(params):
    """Return a'_i (3, 3) (m): the spherical joints in the platform frame, rows per branch."""
    th, r_p, _, _, _ = _angles(params)
    return r_p * np.stack([np.cos(th), np.sin(th), np.zeros(3)], axis=-1)


def reference_closure(params, lam, q):
    """Return f = (f01, f12, f20) (m^2), f_ij = |a_i - a_j|^2 - |a'_i - a'_j|^2."""
    _, a = reference_joints(params, lam, q)
    ap = reference_platform(params)
    return np.stack([np.sum((a[..., i, :] - a[..., j, :]) ** 2, axis=-1)
                     - np.sum((ap[i] - ap[j]) ** 2) for i, j in PAIRS], axis=-1)


def reference_distance_error(params, lam, q):
    """Return max_ij | |a_i - a_j| - |a'_i - a'_j| | (m), per configuration."""
    _, a = reference_joints(params, lam, q)
    ap = reference_platform(params)
    return np.max(np.stack([np.abs(np.linalg.norm(a[..., i, :] - a[..., j, :], axis=-1)
                                   - np.linalg.norm(ap[i] - ap[j])) for i, j in PAIRS],
                           axis=-1), axis=-1)


def reference_jacobian(params, lam, q):
    """Return df/dlam (..., 3, 3) (m^2/rad): rows (f01, f12, f20), columns lam_0..2."""
    th, _, length, _, _ = _angles(params)
    lam = np.asarray(lam, dtype=float)
    _, a = reference_joints(params, lam, q)
    u = np.stack([length * np.sin(lam) * np.cos(th), length * np.sin(lam) * np.sin(th),
                  length * np.cos(lam)], axis=-1)            # da_i / dlam_i
    jac = np.zeros(a.shape[:-2] + (3, 3))
    for row, (i, j) in enumerate(PAIRS):
        e = a[..., i, :] - a[..., j, :]
        jac[..., row, i] = 2.0 * np.sum(e * u[..., i, :], axis=-1)
        jac[..., row, j] = -2.0 * np.sum(e * u[..., j, :], axis=-1)
    return jac


def reference_rotation(phi, theta, psi):
    """Return R = Rz(phi) Ry(theta) Rx(psi) for scalar angles (rad)."""
    c, s = math.cos, math.sin
    rz = np.array([[c(phi), -s(phi), 0.0], [s(phi), c(phi), 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[c(theta), 0.0, s(theta)], [0.0, 1.0, 0.0], [-s(theta), 0.0, c(theta)]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c(psi), -s(psi)], [0.0, s(psi), c(psi)]])
    return rz @ ry @ rx


def working_mode(params, lam, q):
    """Return the working-mode mask: 0 < lam_i, lam_i + gamma_i < 90 deg, det(df/dlam) > 0."""
    lam = np.asarray(lam)
    box = np.all((lam > 0.0) & (lam + params.gamma < 0.5 * np.pi), axis=-1)
    return box & (np.linalg.det(reference_jacobian(params, lam, q)) > 0.0)


def all_box_solutions(params, q, starts_per_axis=7, iterations=60):
    """
    Return every closure solution (M, 3) in the box 0 < lam_i < 90 deg - gamma_i, by brute force.

    Newton (this file's equations, steps capped at 0.1 rad) from a grid of starts over the box;
    duplicates (within 1e-8 rad) are merged.
    """
    box = 0.5 * np.pi - params.gamma
    axes = [np.linspace(0.02, top - 0.02, starts_per_axis) for top in box]
    lam = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
    q = np.broadcast_to(np.asarray(q, dtype=float), lam.shape)
    for _ in range(iterations):
        f = reference_closure(params, lam, q)
        with np.errstate(all='ignore'):
            step = np.linalg.solve(reference_jacobian(params, lam, q), -f[..., None])[..., 0]
        size = np.max(np.abs(step), axis=-1, keepdims=True)
        step = np.where(np.isfinite(size), step * np.minimum(1.0, 0.1 / np.maximum(size, 1e-300)),
                        0.0)
        lam = lam + step
    closed = np.max(np.abs(reference_closure(params, lam, q)), axis=-1) < 1e-14
    closed &= np.all((lam > 0.0) & (lam < box), axis=-1)
    solutions = []
    for candidate in lam[closed]:
        if not any(np.max(np.abs(candidate - s)) < 1e-8 for s in solutions):
            solutions.append(candidate)
    return np.array(solutions).reshape(-1, 3)


# -- honest working-mode configurations --------------------------------------------------------
def poses_the_ids_accepts(params, count, seed):
    """Return (z, psi, theta, q) of random poses the IDS accepts (m, rad, rad, m)."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.30, 0.41, count)       # the level platform tops out near 0.40 m
    psi, theta = rng.uniform(-0.3, 0.3, (2, count))
    kept, readings = [], []
    for n in range(count):
        try:
            readings.append(inverse_kinematics(params, z[n], psi[n], theta[n]))
        except UnreachablePoseError:
            continue
        kept.append(n)
    return z[kept], psi[kept], theta[kept], np.array(readings)


def fds_accepts(params, q):
    """
    Return a mask (N,): True where forward_kinematics assembles q[n] (m), batched.

    One batched call; where it raises, the batch is halved until the rejected triples are found
    (cheap when few are rejected).
    """
    try:
        forward_kinematics(params, q)
    except NoAssemblyError:
        if len(q) == 1:
            return np.zeros(1, dtype=bool)
        half = len(q) // 2
        return np.concatenate([fds_accepts(params, q[:half]), fds_accepts(params, q[half:])])
    return np.ones(len(q), dtype=bool)


def readings_the_fds_accepts(params, count, seed):
    """Return (accepted (M, 3), rejected (K, 3)) random encoder triples in the band (m)."""
    candidates = np.random.default_rng(seed).uniform(*BAND, (count, 3))
    accepted = np.zeros(count, dtype=bool)
    for n, q in enumerate(candidates):  # one by one: every rejection costs a continuation
        try:
            forward_kinematics(params, q)
        except NoAssemblyError:
            continue
        accepted[n] = True
    return candidates[accepted], candidates[~accepted]


@pytest.fixture(scope='module', params=['nominal', 'asymmetric'])
def robot(request):
    """
    Return the configurations of one robot as a dict.

    `name`, `params`; `poses` (z, psi, theta, q) that the IDS accepts and `assembled`, the mask
    of those the FDS assembles; `accepted` and `rejected` random triples of the band.
    """
    params = robots()[request.param]
    seed = 11 if request.param == 'nominal' else 12
    poses = poses_the_ids_accepts(params, 2400, seed)
    accepted, rejected = readings_the_fds_accepts(params, 500, seed + 100)
    return {'name': request.param, 'params': params, 'poses': poses,
            'assembled': fds_accepts(params, poses[3]), 'accepted': accepted,
            'rejected': rejected}


def assembled_poses(robot):
    """Return (z, psi, theta, q) of the IDS configurations that the FDS assembles."""
    return tuple(values[robot['assembled']] for values in robot['poses'])


# -- tests ----------------------------------------------------------------------------------------
def test_closure_is_the_design_equation():
    rng = np.random.default_rng(1)
    for params in robots().values():
        lam = rng.uniform(0.2, 1.0, (50, 3))
        q = rng.uniform(*BAND, (50, 3))
        assert np.max(np.abs(kinematics.closure(params, lam, q)
                             - reference_closure(params, lam, q))) <= 1e-15


def test_enough_honest_configurations(robot):
    z, _, _, q = assembled_poses(robot)
    assert len(z) >= 1000, f'{robot["name"]}: only {len(z)} random poses assemble'
    assert len(robot['accepted']) >= 400, f'{robot["name"]}: too few random triples assemble'
    # The configurations cover the band, not a corner of it.
    assert q.min() < BAND[0] and q.max() > BAND[1]


def test_fds_assembles_every_configuration_the_ids_reaches(robot):
    z, psi, theta, q = robot['poses']
    missed = np.flatnonzero(~robot['assembled'])
    assert missed.size == 0, (
        f'{robot["name"]}: the FDS rejects {missed.size} of {len(z)} working-mode readings, '
        f'e.g. q = {q[missed[0]].tolist()} m of the pose z = {z[missed[0]]!r} m, '
        f'psi = {psi[missed[0]]!r}, theta = {theta[missed[0]]!r} rad')


def test_fds_assembles_a_working_mode_pose_near_a_cusp():
    """
    Regression: a pose of the asymmetric robot reached by tilting from level in the working mode.

    Three closure solutions lie within ~1 deg there; the FDS must still return the working one.
    """
    params = asymmetric()
    z, psi, theta = 0.3156490128464342, -0.216101238864417, 0.14887586279777565
    # Working mode by continuity: tilting from the level platform at this height keeps
    # det(df/dlam) > 0 and the box all the way (IDS at every step).
    for s in np.linspace(0.0, 1.0, 21):
        q_s, lam_s = kinematics._inverse(params, z, s * psi, s * theta)
        assert working_mode(params, lam_s, q_s), s
    q = inverse_kinematics(params, z, psi, theta)
    assembly = forward_kinematics(params, q)
    psi_back, theta_back = assembly.tilt
    back = inverse_kinematics(params, assembly.position[2], psi_back, theta_back)
    assert np.max(np.abs(back - q)) <= ROUND_TRIP_TOLERANCE


def test_fds_pose_ids_round_trip(robot):
    params = robot['params']
    for q in (assembled_poses(robot)[3], robot['accepted']):
        assembly = forward_kinematics(params, q)
        psi, theta = assembly.tilt
        back = inverse_kinematics(params, assembly.position[:, 2], psi, theta)
        error = np.max(np.abs(back - q))
        assert error <= ROUND_TRIP_TOLERANCE, f'{robot["name"]}: round trip off by {error:.2e} m'


def test_ids_fds_round_trip_recovers_the_pose(robot):
    """
    Pose -> IDS -> FDS gives back the pose, within the FDS conditioning.

    Near a fold the pose is ill-determined by the readings: a backward error of
    RESIDUAL_BACKWARD_ERROR in f moves lam by up to that over the smallest singular value
    sigma of df/dlam, and the pose by ~l / r_p = 3 times that.
    """
    params = robot['params']
    z, psi, theta, q = assembled_poses(robot)
    assembly = forward_kinematics(params, q)
    psi_back, theta_back = assembly.tilt
    sigma = np.linalg.svd(reference_jacobian(params, assembly.lam, q), compute_uv=False)[:, -1]
    allowed = ROUND_TRIP_TOLERANCE + 3.0 * RESIDUAL_BACKWARD_ERROR / sigma
    for label, got, want in (('z', assembly.position[:, 2], z), ('psi', psi_back, psi),
                             ('theta', theta_back, theta)):
        excess = np.abs(got - want) / allowed
        worst = int(np.argmax(excess))
        assert excess[worst] <= 1.0, (
            f'{robot["name"]}: {label} off by {abs(got[worst] - want[worst]):.2e} at pose '
            f'{(z[worst], psi[worst], theta[worst])} (allowed {allowed[worst]:.2e})')
    well_conditioned = sigma > 1e-3
    assert np.count_nonzero(well_conditioned) > 0.5 * len(z)
    for got, want in ((assembly.position[:, 2], z), (psi_back, psi), (theta_back, theta)):
        assert np.max(np.abs(got - want)[well_conditioned]) <= ROUND_TRIP_TOLERANCE


def test_fds_results_close_the_loop_in_the_working_mode(robot):
    name, params = robot['name'], robot['params']
    for q in (assembled_poses(robot)[3], robot['accepted']):
        assembly = forward_kinematics(params, q)
        lam = assembly.lam
        distance = reference_distance_error(params, lam, q)
        assert np.max(distance) <= 1e-12, f'{name}: closure off by {np.max(distance):.2e} m'
        assert np.max(np.abs(reference_closure(params, lam, q))) <= 1e-13
        assert np.all(lam > 0.0), name
        assert np.all(lam + params.gamma < 0.5 * np.pi), name
        assert np.all(np.linalg.det(reference_jacobian(params, lam, q)) > 0.0), name
        _, joints = reference_joints(params, lam, q)
        assert np.max(np.abs(assembly.joints - joints)) <= 1e-15


def test_fds_pose_is_a_rigid_platform_in_the_stated_convention(robot):
    name, params = robot['name'], robot['params']
    assembly = forward_kinematics(params, assembled_poses(robot)[3][:200])
    platform = reference_platform(params)
    psi, theta = assembly.tilt
    for n in range(len(assembly.lam)):
        rotation = assembly.rotation[n]
        assert np.max(np.abs(rotation.T @ rotation - np.eye(3))) <= 1e-14
        assert np.linalg.det(rotation) > 0.0
        moved = assembly.position[n] + platform @ rotation.T
        assert np.max(np.abs(moved - assembly.joints[n])) <= 1e-14, name
        phi = float(assembly.heading[n])
        expected = reference_rotation(phi, float(theta[n]), float(psi[n]))
        assert np.max(np.abs(expected - rotation)) <= 1e-14, name


def test_fds_finds_the_unique_working_mode_solution(robot):
    """
    Brute force: the FDS result is the one solution in the box with det(df/dlam) > 0.

    And where the FDS rejects a triple of the band, no such solution exists (docs/design.md 2).
    """
    name, params = robot['name'], robot['params']
    for q in robot['accepted'][:10]:
        solutions = all_box_solutions(params, q)
        working = solutions[np.linalg.det(reference_jacobian(params, solutions, q)) > 0.0]
        assert len(working) == 1, f'{name}: {len(working)} working solutions at {q}'
        lam = forward_kinematics(params, q).lam
        assert np.max(np.abs(working[0] - lam)) <= 1e-10, f'{name}: another mode at {q}'
    for q in robot['rejected'][:10]:
        solutions = all_box_solutions(params, q)
        dets = np.linalg.det(reference_jacobian(params, solutions, q))
        assert not np.any(dets > 0.0), f'{name}: FDS rejected an assembly at {q.tolist()} m'


def test_batched_fds_equals_single_solves(robot):
    params = robot['params']
    q = np.concatenate([assembled_poses(robot)[3][:15], robot['accepted'][:15]])
    batch = forward_kinematics(params, q)
    for n in range(len(q)):
        single = forward_kinematics(params, q[n])
        assert single.lam.shape == (3,) and single.joints.shape == (3, 3)
        assert np.max(np.abs(single.lam - batch.lam[n])) <= 1e-14
        assert np.max(np.abs(single.position - batch.position[n])) <= 1e-15
    shaped = forward_kinematics(params, q.reshape(5, 6, 3))
    assert shaped.lam.shape == (5, 6, 3) and shaped.rotation.shape == (5, 6, 3, 3)
    assert np.max(np.abs(shaped.lam.reshape(30, 3) - batch.lam)) <= 1e-14


def test_batched_ids_broadcasts_and_equals_single_solves():
    params = asymmetric()
    z = np.linspace(0.33, 0.38, 7)
    q = inverse_kinematics(params, z, 0.05, -0.04)
    assert q.shape == (7, 3)
    for n in range(7):
        assert np.max(np.abs(inverse_kinematics(params, z[n], 0.05, -0.04) - q[n])) <= 1e-15


@pytest.mark.parametrize('q', [(0.6, 0.6, 0.6), (0.10, 0.10, 0.10), (0.31, 0.22, 0.22)])
def test_an_encoder_triple_beyond_reach_raises(q):
    for name, params in robots().items():
        solutions = all_box_solutions(params, q)
        dets = np.linalg.det(reference_jacobian(params, solutions, q))
        assert not np.any(dets > 0.0), f'{name}: {q} has a working-mode assembly'
        with pytest.raises(NoAssemblyError) as error:
            forward_kinematics(params, q)
        assert 'working mode' in str(error.value)
        assert isinstance(error.value, ValueError)  # callers catch one error type
        with pytest.raises(NoAssemblyError):
            forward_kinematics(params, [(0.25, 0.26, 0.27), q])


@pytest.mark.parametrize('q, named', [
    ((0.25, math.nan, 0.25), 'finite'),
    ((0.25, math.inf, 0.25), 'finite'),
    ((0.25, 0.25), 'shape'),
    ((0.25, 0.25, 0.25, 0.25), 'shape'),
    (np.full((3, 2), 0.25), 'shape'),
    (0.25, 'shape'),
    (('a', 'b', 'c'), 'q'),
])
def test_fds_rejects_malformed_readings_naming_the_problem(q, named):
    with pytest.raises(ValueError) as error:
        forward_kinematics(KinematicParameters.nominal(), q)
    assert named in str(error.value)
    assert not isinstance(error.value, NoAssemblyError)


@pytest.mark.parametrize('pose', [(0.5, 0.0, 0.0), (0.37, 1.2, 0.0), (0.37, 0.0, -1.2),
                                  (0.05, 0.0, 0.0)])
def test_ids_raises_on_unreachable_poses(pose):
    with pytest.raises(UnreachablePoseError):
        inverse_kinematics(KinematicParameters.nominal(), *pose)


@pytest.mark.parametrize('pose', [(math.nan, 0.0, 0.0), (0.37, math.inf, 0.0),
                                  (0.37, 0.0, math.nan)])
def test_ids_rejects_non_finite_poses(pose):
    with pytest.raises(ValueError, match='finite'):
        inverse_kinematics(KinematicParameters.nominal(), *pose)
