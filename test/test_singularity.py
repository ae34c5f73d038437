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
Test the singular readings (docs/design.md section 3) on the nominal and an asymmetric robot.

The fold solve is checked against the paper's bisection, against an extended-precision solve of
the fold equations written here, against the loop closing just below and not just above it,
against central finite differences of its derivatives and against exact identities of the model
(offsets, scaling, the symmetries of the nominal robot). The paper's geometric picture of the
singularity holds only for equal locks on a symmetric robot, so it is not a test
(docs/design.md section 3).
"""

import math

from bench.extended_precision import extended_precision_fold
import numpy as np
from prs3_calibration import (
    forward_kinematics, KinematicParameters, NoAssemblyError, NoSingularityError,
    singular_reading, singular_reading_bisection, singular_reading_derivatives, solve_folds,
    trace_release)
import pytest
from scipy.optimize import least_squares
from test_kinematics import (
    BAND, reference_closure, reference_distance_error, reference_jacobian, robots, working_mode)

#: Joints locked when joint i is released, in increasing order (the API's convention).
LOCKED = ((1, 2), (0, 2), (0, 1))
#: Accuracy the fold solve reaches (m): a few ulp of q* ~ 0.35 m (ulp 5.6e-17 m).
FOLD_ACCURACY = 1e-15
#: Agreement required between the fold solve and the bisection at tol 1e-13 (m).
BISECTION_AGREEMENT = 1e-12
#: Perturbation of the parameters for warm starts, as between LM iterations (m, rad).
WARM_PERTURBATION = 1e-4


def triples(released, q_locked, q_released):
    """Return the encoder readings, shape (N, 3) (m), of releases by this file's convention."""
    released = np.atleast_1d(released)
    q_locked = np.atleast_2d(q_locked)
    q = np.empty((released.size, 3))
    for n, i in enumerate(released):
        q[n, LOCKED[i][0]], q[n, LOCKED[i][1]] = q_locked[n]
        q[n, i] = np.atleast_1d(q_released)[n if np.size(q_released) > 1 else 0]
    return q


def release_configurations(count, seed):
    """
    Return (released (N,), q_locked (N, 2) m): releases with unequal locks in the band.

    Every joint is released in turn; the locks differ by 5 to 50 mm (with much wider locks the
    asymmetric robot cannot start some releases in the working mode).
    """
    rng = np.random.default_rng(seed)
    locks = []
    while len(locks) < count:
        pair = rng.uniform(*BAND, 2)
        if 0.005 <= abs(pair[0] - pair[1]) <= 0.05:
            locks.append(pair)
    return np.arange(count) % 3, np.array(locks)


@pytest.fixture(scope='module', params=['nominal', 'asymmetric'])
def folds(request):
    """Return (name, params, Folds) of 60 cold-solved releases of one robot."""
    params = robots()[request.param]
    released, q_locked = release_configurations(60, 21 if request.param == 'nominal' else 22)
    return request.param, params, solve_folds(params, released, q_locked)


# -- the fold solve -------------------------------------------------------------------------------
def test_fold_agrees_with_the_bisection(folds):
    name, params, result = folds
    bisection = np.array([singular_reading_bisection(params, i, locks, tol=1e-13)
                          for i, locks in zip(result.released, result.q_locked)])
    difference = np.abs(bisection - result.q_star)
    assert len(difference) >= 60 and set(result.released) == {0, 1, 2}
    assert np.all(np.abs(np.diff(result.q_locked, axis=1)) >= 0.005)   # unequal locks
    worst = int(np.argmax(difference))
    assert difference[worst] <= BISECTION_AGREEMENT, (
        f'{name}: fold {result.q_star[worst]!r} m, bisection {bisection[worst]!r} m for released '
        f'joint {result.released[worst]}, locks {result.q_locked[worst].tolist()} m')


def test_fold_matches_an_extended_precision_solve(folds):
    name, params, result = folds
    for n in range(12):
        x, residual = extended_precision_fold(params, result.released[n], result.q_locked[n],
                                              result.lam[n], result.q_star[n])
        assert np.max(np.abs(residual[:3])) <= 1e-18 and abs(residual[3]) <= 1e-18
        assert np.max(np.abs(x[:3] - result.lam[n])) <= 1e-12   # the same fold, polished
        error = abs(float(x[3] - np.longdouble(result.q_star[n])))
        assert error <= FOLD_ACCURACY, f'{name}: q* off by {error:.2e} m in release {n}'


def test_fold_is_a_closed_singular_loop_in_the_working_mode(folds):
    name, params, result = folds
    q = triples(result.released, result.q_locked, result.q_star)
    assert np.allclose(result.readings, q, rtol=0.0, atol=0.0)
    assert np.max(reference_distance_error(params, result.lam, q)) <= 1e-14
    singular_values = np.linalg.svd(reference_jacobian(params, result.lam, q), compute_uv=False)
    assert np.all(singular_values[:, -1] <= 1e-12 * singular_values[:, 0]), name
    assert np.all((result.lam > 0.0) & (result.lam + params.gamma < 0.5 * np.pi)), name
    assert np.all(result.q_star > result.q_locked.mean(axis=1)), name  # above the release start


def test_fold_is_a_maximum(folds):
    """
    The loop closes (working mode) a nanometre below q*, and cannot close a nanometre above.

    Above the fold, projecting f on the left null vector w of df/dlam bounds every nearby
    residual: |f| >= |w^T df/dq_i| delta to first order, since the second-order term has the
    same sign there. The working-side solution below lies at arc length s = sqrt(2 delta / |c|)
    from the fold (c the curvature, in m/rad^2), which checks the reported curvature to O(s).
    """
    name, params, result = folds
    assert np.all(result.curvature < 0.0), name
    delta = 1e-9
    below = triples(result.released, result.q_locked, result.q_star - delta)
    above = triples(result.released, result.q_locked, result.q_star + delta)
    assembly = forward_kinematics(params, below)
    assert np.all(working_mode(params, assembly.lam, below)), name
    arc = np.linalg.norm(assembly.lam - result.lam, axis=1)
    estimate = -2.0 * delta / arc ** 2
    assert np.max(np.abs(estimate / result.curvature - 1.0)) <= 1e-3, name
    for n in range(20):
        with pytest.raises(NoAssemblyError):
            forward_kinematics(params, above[n])
        jac = reference_jacobian(params, result.lam[n], triples(
            result.released[n], result.q_locked[n], result.q_star[n])[0])
        w = np.linalg.svd(jac)[0][:, -1]
        rail_step = (reference_closure(params, result.lam[n], above[n])
                     - reference_closure(params, result.lam[n], below[n])) / (2.0 * delta)
        bound = abs(w @ rail_step) * delta
        fit = least_squares(lambda lam: reference_closure(params, lam, above[n]), result.lam[n],
                            jac=lambda lam: reference_jacobian(params, lam, above[n]),
                            xtol=1e-15, ftol=1e-15, gtol=1e-15, method='lm')
        assert np.linalg.norm(fit.fun) >= 0.5 * bound > 0.0, (name, n)


# -- derivatives ----------------------------------------------------------------------------------
def relative_errors(estimate, exact):
    """
    Return |estimate - exact| relative to each entry, or to 1 % of the vector's scale.

    Some entries are ~1e-4 of the vector's largest; judged against themselves they would only
    measure the finite-difference noise, so entries below 1 % of the scale are judged against it.
    """
    scale = np.max(np.abs(exact), axis=-1, keepdims=True)
    return np.abs(estimate - exact) / np.maximum(np.abs(exact), 1e-2 * scale)


def test_envelope_derivatives_match_central_differences(folds):
    """
    Central differences of q* agree with the envelope derivatives to 1e-7 relative.

    Step from the maths: q* carries noise eps ~1e-16 m, so the difference has noise ~eps / h and
    truncation ~h^2 |q'''| / 6 with |q'''| ~ 500 (m per unit^3, seen at h = 1e-5); the optimum
    h = (3 eps / |q'''|)^(1/3) ~ 1e-6 gives ~2e-10 against derivatives of scale ~1.7.
    """
    name, params, result = folds
    h = 1e-6
    k = params.as_vector()

    def q_star(vector, q_locked):
        # Warm-started from the fixture's folds, as LM does (checked equal to cold solves below).
        moved = solve_folds(KinematicParameters.from_vector(vector), result.released, q_locked,
                            warm=result)
        assert not np.any(moved.cold)
        return moved.q_star

    numeric = np.empty((len(result.q_star), 12))
    for p in range(12):
        step = np.zeros(12)
        step[p] = h
        numeric[:, p] = (q_star(k + step, result.q_locked)
                         - q_star(k - step, result.q_locked)) / (2.0 * h)
    error = relative_errors(numeric, result.dq_dk)
    assert np.max(error) <= 1e-7, f'{name}: dq*/dk off by {np.max(error):.2e} relative'
    numeric_locked = np.empty((len(result.q_star), 2))
    for j in range(2):
        step = np.zeros(2)
        step[j] = h
        numeric_locked[:, j] = (q_star(k, result.q_locked + step)
                                - q_star(k, result.q_locked - step)) / (2.0 * h)
    error = relative_errors(numeric_locked, result.dq_dlocked)
    assert np.max(error) <= 1e-7, f'{name}: dq*/dq_locked off by {np.max(error):.2e} relative'


def test_derivatives_obey_the_model_identities(folds):
    """
    Exact identities: only d_i = q_i + d0_i enters the model, and it is homogeneous in lengths.

    dq*/dd0_released = -1; dq*/dd0_j = dq*/dq_j for a locked joint j; scaling every length
    (r_p, l, d0, locked readings) by s scales q* by s, so by Euler's theorem the lengths
    weighted by their derivatives sum to q*.
    """
    name, params, result = folds
    rows = np.arange(len(result.q_star))
    locked = np.array(LOCKED)[result.released]
    assert np.max(np.abs(result.dq_dk[rows, 9 + result.released] + 1.0)) <= 1e-14, name
    assert np.max(np.abs(result.dq_dk[rows[:, None], 9 + locked] - result.dq_dlocked)) <= 1e-14
    lengths = [2, 3, 4, 5, 9, 10, 11]   # r_p, l1..l3, d01..d03
    euler = (result.dq_dk[:, lengths] @ params.as_vector()[lengths]
             + np.sum(result.dq_dlocked * result.q_locked, axis=1))
    assert np.max(np.abs(euler - result.q_star)) <= 1e-14, name


def test_nominal_robot_symmetries():
    """
    The nominal robot is symmetric under the mirror th -> -th and the rotation by 120 deg.

    Mirror: releasing joint 0 with locks (a, b) equals locks (b, a), with branches 1 and 2 swapped
    and alpha, beta trading places with a sign change. Rotation: releasing joint 0 with
    (q1, q2) = (a, b) equals releasing joint 1 with (q2, q0) = (a, b) and joint 2 with
    (q0, q1) = (a, b), branches renumbered.
    """
    params = KinematicParameters.nominal()
    _, q_locked = release_configurations(12, 31)
    zeros = np.zeros(12, dtype=int)
    first = solve_folds(params, zeros, q_locked)
    mirrored = solve_folds(params, zeros, q_locked[:, ::-1])
    assert np.max(np.abs(first.q_star - mirrored.q_star)) <= FOLD_ACCURACY
    swap = [1, 0, 2, 3, 5, 4, 6, 8, 7, 9, 11, 10]
    sign = np.array([-1.0, -1.0] + [1.0] * 10)
    assert np.max(np.abs(first.dq_dk - sign * mirrored.dq_dk[:, swap])) <= 1e-13
    assert np.max(np.abs(first.dq_dlocked - mirrored.dq_dlocked[:, ::-1])) <= 1e-13
    rotated = {1: solve_folds(params, zeros + 1, q_locked[:, ::-1]),
               2: solve_folds(params, zeros + 2, q_locked)}
    for released, other in rotated.items():
        assert np.max(np.abs(first.q_star - other.q_star)) <= FOLD_ACCURACY, released
        branches = (np.arange(3) + released) % 3     # branch m of the first is branches[m] here
        for block in (3, 6, 9):                  # l, gamma, d0
            assert np.max(np.abs(first.dq_dk[:, block:block + 3]
                                 - other.dq_dk[:, block + branches])) <= 1e-13
        assert np.max(np.abs(first.dq_dk[:, 2] - other.dq_dk[:, 2])) <= 1e-13  # r_p


# -- warm starts, batches, options ----------------------------------------------------------------
def test_warm_start_equals_the_cold_solve(folds):
    name, params, result = folds
    rng = np.random.default_rng(41)
    for _ in range(2):
        moved = KinematicParameters.from_vector(
            params.as_vector() + rng.uniform(-WARM_PERTURBATION, WARM_PERTURBATION, 12))
        warm = solve_folds(moved, result.released, result.q_locked, warm=result)
        cold = solve_folds(moved, result.released, result.q_locked)
        fell_back = np.count_nonzero(warm.cold)
        assert not fell_back, f'{name}: {fell_back} warm solves fell back to tracing'
        assert np.all(cold.cold)
        assert np.max(np.abs(warm.q_star - cold.q_star)) <= 1e-13, name
        assert np.max(np.abs(warm.lam - cold.lam)) <= 1e-12, name
        assert np.max(np.abs(warm.dq_dk - cold.dq_dk)) <= 1e-12, name
        assert np.max(np.abs(warm.dq_dlocked - cold.dq_dlocked)) <= 1e-12, name
        assert np.max(np.abs(warm.q_star - result.q_star)) > 1e-7   # the folds did move


def test_batched_cold_folds_equal_tracing_every_release(folds):
    # The fixture's cold folds walk from one traced release per joint (seed_neighbours).
    name, params, result = folds
    traced = solve_folds(params, result.released, result.q_locked, seed_neighbours=False)
    assert np.max(np.abs(traced.q_star - result.q_star)) <= 1e-13, name
    assert np.max(np.abs(traced.lam - result.lam)) <= 1e-12, name
    assert np.max(np.abs(traced.start_lam - result.start_lam)) <= 1e-12, name
    assert np.max(np.abs(traced.dq_dk - result.dq_dk)) <= 1e-12, name


def test_warm_and_cold_solves_agree_on_which_releases_have_a_fold():
    """
    A warm start must not change the answer: here the cold solve (rightly) finds no fold.

    Parameters a few mm / mrad off nominal (as early LM steps are): the release start of joint 1
    with locks (0.2244, 0.3099) m has no working-mode assembly there (no solution of the closure
    in the box has det(df/dlam) > 0), so the release has no singular reading. Warm-started from
    the nominal robot's fold, the solve still reports one.
    """
    nominal = KinematicParameters.nominal()
    moved = KinematicParameters.from_vector([
        2.0920160177863267, 4.188872960642494, 0.09747878478382518, 0.29742167926722635,
        0.29902873824352133, 0.298063992438049, 0.5236249397934585, 0.5262660971581101,
        0.5218890016574947, 0.10293248304500953, 0.09909599968102588, 0.10201374319994379])
    q_locked = np.array([[0.22438819396544513, 0.3099258503558564]])
    start = triples(1, q_locked, q_locked.mean())[0]
    with pytest.raises(NoAssemblyError):
        forward_kinematics(moved, start)
    with pytest.raises(NoSingularityError):
        solve_folds(moved, [1], q_locked)
    cold = solve_folds(moved, [1], q_locked, allow_invalid=True)
    warm = solve_folds(moved, [1], q_locked, warm=solve_folds(nominal, [1], q_locked),
                       allow_invalid=True)
    assert not cold.valid[0]
    assert warm.valid[0] == cold.valid[0], (
        f'warm start reports a fold at {warm.q_star[0]!r} m where the cold solve finds none')


def test_single_readings_equal_the_batch(folds):
    name, params, result = folds
    for n in range(6):
        i, locks = int(result.released[n]), result.q_locked[n]
        assert abs(singular_reading(params, i, locks) - result.q_star[n]) <= FOLD_ACCURACY
        value, dq_dk, dq_dlocked = singular_reading_derivatives(params, i, locks)
        assert abs(value - result.q_star[n]) <= FOLD_ACCURACY
        assert np.max(np.abs(dq_dk - result.dq_dk[n])) <= 1e-13
        assert np.max(np.abs(dq_dlocked - result.dq_dlocked[n])) <= 1e-13


def test_a_lower_release_start_meets_the_same_fold(folds):
    """The branch rises monotonically to the first fold, so any lower start meets the same one."""
    name, params, result = folds
    for n in range(3):
        i, locks = int(result.released[n]), result.q_locked[n]
        start = locks.mean() - 0.01
        assert abs(singular_reading(params, i, locks, start=start)
                   - result.q_star[n]) <= FOLD_ACCURACY, name
        assert abs(singular_reading_bisection(params, i, locks, start=start)
                   - result.q_star[n]) <= BISECTION_AGREEMENT, name
        with pytest.raises(NoSingularityError):   # no release starts beyond its fold
            singular_reading(params, i, locks, start=result.q_star[n] + 1e-4)


def test_allow_invalid_marks_only_the_release_without_a_fold():
    params = KinematicParameters.nominal()
    released = np.array([0, 2, 1])
    q_locked = np.array([[0.25, 0.27], [0.60, 0.60], [0.23, 0.26]])
    marked = solve_folds(params, released, q_locked, allow_invalid=True)
    assert marked.valid.tolist() == [True, False, True]
    good = solve_folds(params, released[[0, 2]], q_locked[[0, 2]])
    assert np.max(np.abs(marked.q_star[[0, 2]] - good.q_star)) <= FOLD_ACCURACY
    with pytest.raises(NoSingularityError):
        solve_folds(params, released, q_locked)


# -- tracing --------------------------------------------------------------------------------------
def test_tracing_never_exceeds_the_fold_and_reaches_it(folds):
    """
    The traced 1-DOF curve (two joints locked) rises to the fold and stops just past it.

    Every traced point closes the loop; the released reading rises strictly up to the last
    point, never above q*; det(df/dlam) is positive before the fold and negative at the last
    point, so the fold lies between the last two points; q* is within one step of the highest.
    """
    name, params, result = folds
    for n in range(6):
        i, locks = int(result.released[n]), result.q_locked[n]
        trace = trace_release(params, i, locks)
        q = triples(np.full(len(trace.q_released), i), np.tile(locks, (len(trace.q_released), 1)),
                    trace.q_released)
        assert len(trace.q_released) >= 3, name
        assert abs(trace.q_released[0] - locks.mean()) <= 1e-15   # starts at the release start
        assert np.max(reference_distance_error(params, trace.lam, q)) <= 1e-13, name
        assert np.max(trace.q_released) <= result.q_star[n] + 1e-15, name
        assert np.all(np.diff(trace.q_released[:-1]) > 0.0), name
        det = np.linalg.det(reference_jacobian(params, trace.lam, q))
        assert np.all(det[:-1] > 0.0) and det[-1] < 0.0, name
        assert np.all(working_mode(params, trace.lam[:-1], q[:-1])), name
        scaled = np.column_stack([trace.lam, trace.q_released / trace.scale])
        fold = np.append(result.lam[n], result.q_star[n] / trace.scale)
        step = np.linalg.norm(scaled[-1] - scaled[-2])
        assert np.linalg.norm(fold - scaled[-1]) <= step, name
        assert np.linalg.norm(fold - scaled[-2]) <= step, name
        assert result.q_star[n] - np.max(trace.q_released) <= step * trace.scale, name


# -- bad input ------------------------------------------------------------------------------------
SOLVERS = {
    'singular_reading': lambda params, i, locks: singular_reading(params, i, locks),
    'singular_reading_derivatives': singular_reading_derivatives,
    'singular_reading_bisection': singular_reading_bisection,
    'trace_release': trace_release,
    'solve_folds': lambda params, i, locks: solve_folds(params, [i], [locks]),
}


@pytest.mark.parametrize('solver', sorted(SOLVERS))
@pytest.mark.parametrize('released', [3, -1, 1.5, math.nan, None])
def test_a_bad_released_index_raises_naming_it(solver, released):
    with pytest.raises(ValueError) as error:
        SOLVERS[solver](KinematicParameters.nominal(), released, (0.25, 0.26))
    assert 'released' in str(error.value)


def unraised(values):
    """Return (solver, value) pairs of SOLVERS that do not raise ValueError naming `released`."""
    missed = []
    for solver in sorted(SOLVERS):
        for value in values:
            try:
                SOLVERS[solver](KinematicParameters.nominal(), value, (0.25, 0.26))
            except ValueError as error:
                if 'released' in str(error):
                    continue
            missed.append((solver, value))
    return missed


def test_a_boolean_released_index_is_rejected():
    """True is not joint 1: a flag passed by mistake must not select a joint."""
    missed = unraised([True, False, np.bool_(True)])
    assert not missed, f'accepted or unclear for booleans: {missed}'


def test_a_non_numeric_released_index_raises_naming_it():
    missed = unraised(['one'])
    assert not missed, f'no clear error naming released for: {missed}'


def test_a_two_dimensional_released_array_raises_naming_it():
    with pytest.raises(ValueError, match='released'):
        solve_folds(KinematicParameters.nominal(), [[0, 1]], [[0.25, 0.26], [0.25, 0.26]])


@pytest.mark.parametrize('solver', sorted(SOLVERS))
@pytest.mark.parametrize('q_locked, named', [
    ((0.25,), 'q_locked'),
    ((0.25, 0.26, 0.27), 'q_locked'),
    ((0.25, math.nan), 'finite'),
    ((math.inf, 0.25), 'finite'),
])
def test_malformed_locked_readings_raise_naming_them(solver, q_locked, named):
    with pytest.raises(ValueError) as error:
        SOLVERS[solver](KinematicParameters.nominal(), 0, q_locked)
    assert named in str(error.value)
    assert not isinstance(error.value, NoSingularityError)


@pytest.mark.parametrize('solver', sorted(SOLVERS))
@pytest.mark.parametrize('q_locked', [(0.60, 0.60), (0.10, 0.12), (0.22, 0.40)])
def test_locked_readings_out_of_reach_raise_no_singularity(solver, q_locked):
    with pytest.raises(NoSingularityError) as error:
        SOLVERS[solver](KinematicParameters.nominal(), 1, q_locked)
    assert 'not reachable' in str(error.value) or 'working mode' in str(error.value)
    assert isinstance(error.value, ValueError)   # callers catch one error type


def test_batch_shapes_are_checked():
    params = KinematicParameters.nominal()
    with pytest.raises(ValueError, match='q_locked'):
        solve_folds(params, [0, 1], [[0.25, 0.26]])
    with pytest.raises(ValueError, match='one release'):
        trace_release(params, [0, 1], [[0.25, 0.26], [0.25, 0.26]])
    folds = solve_folds(params, [0], [[0.25, 0.26]])
    with pytest.raises(ValueError, match='same releases'):
        solve_folds(params, [1], [[0.25, 0.26]], warm=folds)
    with pytest.raises(ValueError, match='start'):
        singular_reading(params, 0, (0.25, 0.26), start=math.nan)


def test_an_empty_batch_gives_empty_folds():
    folds = solve_folds(KinematicParameters.nominal(), np.zeros(0, dtype=int), np.zeros((0, 2)))
    assert folds.q_star.shape == (0,) and folds.dq_dk.shape == (0, 12)
    assert folds.dq_dlocked.shape == (0, 2)
