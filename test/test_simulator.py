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
Test the release simulator against the fold solver, the closure equations and mechanics.

The simulator traces its own curve and integrates a Lagrangian: its noiseless peak must equal
the independently solved singular reading, every sample must close the loop, energy must
balance, and stalls and limits must be told apart from passed folds.
"""

import itertools
import math

import numpy as np
from prs3_calibration.core.kinematics import (
    closure, forward_kinematics, loop_terms, NoAssemblyError)
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.readings import LOCKED_JOINTS
from prs3_calibration.core.singularity import NoSingularityError, singular_reading
from prs3_calibration.simulation import simulator
from prs3_calibration.simulation.plan_run import commanded_move, simulate_plan
from prs3_calibration.simulation.simulator import (
    encoder_readings, INTEGRATION_RTOL, ReleaseOutcome, simulate_release, SimulationError)
import pytest

NOMINAL = KinematicParameters.nominal()
ASYMMETRIC = KinematicParameters(
    np.radians(118), np.radians(241), 0.101, (0.298, 0.302, 0.300),
    np.radians([29.5, 30.5, 30.2]), (0.099, 0.101, 0.1))
# Candidate releases over the locked band (0.22-0.31 m), equal and unequal locks, all joints.
CANDIDATES = [(0, (0.25, 0.25)), (1, (0.22, 0.31)), (2, (0.31, 0.22)), (0, (0.30, 0.23)),
              (1, (0.28, 0.26)), (2, (0.23, 0.29)), (0, (0.22, 0.22)), (1, (0.31, 0.31)),
              (2, (0.26, 0.27)), (0, (0.24, 0.30)), (1, (0.29, 0.23)), (2, (0.25, 0.25))]
FINE_RATE_HZ = 100_000.0


def start_triple(released, locked):
    """Return the encoder triple (m) at the start of a release (released joint at the mean)."""
    q = np.empty(3)
    q[list(LOCKED_JOINTS[released])] = locked
    q[released] = np.mean(locked)
    return q


def assembling(robot, candidates):
    """Return the candidates whose start assembles in the working mode on `robot`."""
    chosen = []
    for released, locked in candidates:
        try:
            forward_kinematics(robot, start_triple(released, locked))
        except NoAssemblyError:
            continue
        chosen.append((released, locked))
    return chosen


def moving(result):
    """Return the mask of samples taken while the released joint moves."""
    return (result.t > result.release_time) & (result.t < result.end_time)


@pytest.mark.parametrize('robot_name, robot', [('nominal', NOMINAL), ('asymmetric', ASYMMETRIC)])
def test_noise_free_peak_is_the_singular_reading(robot_name, robot):
    releases = assembling(robot, CANDIDATES)
    assert len(releases) >= 8, f'{robot_name}: only {len(releases)} candidate starts assemble'
    dt = 1.0 / FINE_RATE_HZ
    for released, locked in releases:
        expected = singular_reading(robot, released, locked)
        result = simulate_release(robot, released, locked, rate_hz=FINE_RATE_HZ)
        assert result.outcome is ReleaseOutcome.PASSED_FOLD, (released, locked, result.reason)
        assert abs(result.true_peak - expected) <= 1e-9, (released, locked)
        sampled = result.q_true[:, released]
        top = int(np.argmax(sampled))
        # No sample exceeds the fold; the best one misses it by at most q_ddot dt^2 / 8,
        # q_ddot the released joint's acceleration at the peak (second difference there).
        acceleration = abs(sampled[top - 1] - 2 * sampled[top] + sampled[top + 1]) / dt ** 2
        assert sampled[top] <= expected + 1e-12
        assert expected - sampled[top] <= acceleration * dt ** 2 / 8 * 1.01 + 1e-13
        assert abs(sampled[top] - expected) <= 1e-9
        assert abs(result.t[top] - result.peak_time) <= dt / 2 + 1e-12


def test_start_value_follows_the_singular_reading_convention():
    locked = (0.24, 0.28)
    start = 0.27
    result = simulate_release(ASYMMETRIC, 1, locked, start=start)
    assert result.start == start
    assert result.q_true[0, 1] == start
    assert abs(result.true_peak - singular_reading(ASYMMETRIC, 1, locked, start=start)) <= 1e-9


@pytest.mark.parametrize('released, locked', [(0, (0.25, 0.27)), (2, (0.23, 0.29))])
def test_every_sample_closes_the_loop_and_the_platform_descends(released, locked):
    result = simulate_release(ASYMMETRIC, released, locked)
    # Recomputed with the kinematics module, not the simulator's own residual.
    residual = np.max(np.abs(closure(ASYMMETRIC, result.lam, result.q_true)), axis=1)
    assert residual.max() <= 1e-12
    assert np.array_equal(residual, result.residual)
    motion = moving(result)
    assert np.count_nonzero(motion) > 100
    assert np.all(np.diff(result.height[motion]) < 0.0)
    assert np.all(result.height[motion] < result.height[0])
    locked_joints = list(LOCKED_JOINTS[released])
    assert np.all(result.q_true[:, locked_joints] == np.asarray(locked))


def test_hold_before_release_is_at_rest_then_the_joint_extends_to_the_fold_and_retracts():
    result = simulate_release(NOMINAL, 0, (0.25, 0.26), hold_before=0.05, hold_after=0.03)
    before = result.t <= result.release_time
    assert np.count_nonzero(before) == 51        # 50 ms at 1 kHz, both ends included
    assert np.all(result.q_true[before] == result.q_true[0])
    assert np.all(result.velocity[before] == 0.0)
    after = result.t >= result.end_time
    assert np.all(result.q_true[after] == result.q_true[-1])
    assert np.all(result.velocity[after] == 0.0)
    assert result.t[-1] >= result.end_time + 0.03 - 1e-3
    q = result.q_true[:, 0]
    top = int(np.argmax(q))
    assert np.all(np.diff(q[:top + 1]) >= 0.0) and np.all(np.diff(q[top:]) <= 0.0)
    assert q[-1] == pytest.approx(result.true_peak - result.physics.retract_margin, abs=1e-12)
    velocity = result.velocity[:, 0]
    assert np.all(velocity[moving(result) & (result.t < result.peak_time)] > 0.0)
    assert np.all(velocity[moving(result) & (result.t > result.peak_time)] < 0.0)


def test_velocity_is_the_derivative_of_the_readings():
    result = simulate_release(NOMINAL, 1, (0.24, 0.27), rate_hz=10_000.0)
    dt = 1.0 / result.rate_hz
    q, velocity = result.q_true[:, 1], result.velocity[:, 1]
    inside = np.flatnonzero(moving(result))[2:-2]
    central = (q[inside + 1] - q[inside - 1]) / (2 * dt)
    # Central differences err by q''' dt^2 / 6; q''' from the third differences.
    jerk = np.abs(np.diff(q, 3)).max() / dt ** 3
    assert np.max(np.abs(central - velocity[inside])) <= jerk * dt ** 2 / 6 * 1.5 + 1e-9


@pytest.mark.parametrize('options', [{}, {'damping': 0.0}, {'coulomb_friction': 0.5},
                                     {'slider_mass': 0.0, 'damping': 100.0}])
def test_energy_balances(options):
    result = simulate_release(NOMINAL, 2, (0.26, 0.24), rate_hz=10_000.0, **options)
    physics = result.physics
    # Samples farther from the two kinks (release, lock) than the difference stencils reach.
    motion = np.flatnonzero((result.t > result.release_time + 3.5 / result.rate_hz)
                            & (result.t < result.end_time - 3.5 / result.rate_hz))
    # Energies recomputed here from the kinematics: the platform's three vertex masses and
    # the slider, velocities by central differences of their positions.
    joints = loop_terms(NOMINAL, result.lam, result.q_true).joints
    positions = np.concatenate([joints.reshape(-1, 9), result.q_true[:, 2:]], axis=1)
    masses = np.append(np.full(9, physics.platform_mass / 3), physics.slider_mass)
    dt = 1.0 / result.rate_hz
    speed = (positions[motion + 1] - positions[motion - 1]) / (2 * dt)
    kinetic = 0.5 * np.sum(masses * speed ** 2, axis=1)
    height = joints[:, :, 2].mean(axis=1)
    potential = physics.gravity * (physics.platform_mass * height + physics.slider_mass
                                   * np.sin(NOMINAL.gamma[2]) * result.q_true[:, 2])
    potential -= potential[0]
    scale = np.max(np.abs(potential[motion]))
    assert np.allclose(result.potential_energy, potential, rtol=0.0, atol=1e-12 * scale)
    # A central difference errs by x3 dt^2 / 6, x3 the third derivative (bounded by the third
    # differences), so the kinetic energy by sum m |v| x3 dt^2 / 6; 1.5 covers the sampling
    # of that bound.
    third = np.max(np.abs(positions[motion + 2] - 3 * positions[motion + 1]
                          + 3 * positions[motion] - positions[motion - 1]), axis=0) / dt ** 3
    bound = 1.5 * np.sum(masses * np.abs(speed) * third, axis=1) * dt ** 2 / 6
    # The integrated speed and position agree to the integrator's rtol per step, and the
    # energy balance holds to it, accumulated over a few dozen steps.
    integration = 100 * INTEGRATION_RTOL
    assert np.all(np.abs(kinetic - result.kinetic_energy[motion])
                  <= bound + integration * kinetic + 1e-12 * scale)
    balance = kinetic + potential[motion] + result.dissipated_energy[motion]
    assert np.all(np.abs(balance) <= integration * scale + bound)
    # Dissipation never gives energy back (to the dense output's interpolation error).
    assert np.all(np.diff(result.dissipated_energy) >= -integration * scale)
    if options.get('damping') == 0.0 and not options.get('coulomb_friction'):
        assert np.max(result.dissipated_energy) <= 1e-12
    assert np.all(potential[motion] <= 0.0)


def test_damping_slows_the_release_without_moving_the_fold():
    fast = simulate_release(NOMINAL, 0, (0.25, 0.25), damping=0.0)
    slow = simulate_release(NOMINAL, 0, (0.25, 0.25), damping=200.0)
    assert slow.peak_time - slow.release_time > 3 * (fast.peak_time - fast.release_time)
    assert np.max(slow.velocity[:, 0]) < np.max(fast.velocity[:, 0])
    assert slow.true_peak == pytest.approx(fast.true_peak, abs=1e-12)


def test_static_friction_above_the_driving_force_stalls_at_once():
    free = simulate_release(NOMINAL, 0, (0.25, 0.27))
    assert free.driving_force > 0.0
    held = simulate_release(NOMINAL, 0, (0.25, 0.27), coulomb_friction=1.5 * free.driving_force)
    assert held.outcome is ReleaseOutcome.STALLED
    assert held.true_peak is None and held.peak_time is None
    assert 'static friction' in held.reason
    assert np.all(held.q_true == held.q_true[0])
    slipping = simulate_release(NOMINAL, 0, (0.25, 0.27),
                                coulomb_friction=0.5 * free.driving_force)
    assert slipping.outcome is ReleaseOutcome.PASSED_FOLD
    assert slipping.true_peak == pytest.approx(free.true_peak, abs=1e-12)
    assert slipping.peak_time > free.peak_time


def test_a_motion_too_slow_for_max_duration_is_stalled_before_the_fold():
    result = simulate_release(NOMINAL, 1, (0.24, 0.26), damping=3000.0, max_duration=0.3)
    assert result.outcome is ReleaseOutcome.STALLED
    assert result.true_peak is None
    rise = result.q_true[-1, 1] - result.start
    assert rise > 0.0
    assert result.q_true[-1, 1] < singular_reading(NOMINAL, 1, (0.24, 0.26)) - 1e-4
    assert result.end_time == pytest.approx(result.release_time + 0.3)


def test_a_motion_too_stiff_to_integrate_is_a_simulation_error_not_a_hang(monkeypatch):
    # Heavy damping makes the explicit integration's work grow without bound; a small budget
    # keeps this test quick, the error is the same at the real one.
    monkeypatch.setattr(simulator, 'MAX_INTEGRATION_EVALUATIONS', 2000)
    with pytest.raises(SimulationError, match=r'too stiff to integrate within 2000 '
                                              r'evaluations \(damping 30000 N s/m'):
        simulate_release(NOMINAL, 0, (0.25, 0.25), damping=3e4)
    # The default physics stays far inside the budget.
    assert simulate_release(NOMINAL, 0, (0.25, 0.25)).outcome is ReleaseOutcome.PASSED_FOLD


def test_a_joint_limit_before_the_fold_is_reported_as_such():
    start = 0.25
    upper = start + 0.02
    result = simulate_release(NOMINAL, 0, (0.25, 0.25), joint_limits=(0.1, upper))
    assert result.outcome is ReleaseOutcome.HIT_LIMIT
    assert result.true_peak is None
    assert result.q_true[:, 0].max() <= upper + 1e-12
    assert result.q_true[-1, 0] == pytest.approx(upper, abs=1e-12)


def test_encoder_model_noise_and_quantisation():
    base = simulate_release(NOMINAL, 2, (0.27, 0.24))
    noisy = base.with_encoder(encoder_noise_std=1e-6, seed=5)
    again = base.with_encoder(encoder_noise_std=1e-6, seed=5)
    assert np.array_equal(noisy.q, again.q)
    error = noisy.q - base.q_true
    # Sample standard deviation of n draws: relative standard error 1 / sqrt(2 n); allow 5.
    n = error.size
    assert abs(error.std() / 1e-6 - 1.0) <= 5 / math.sqrt(2 * n)
    assert abs(error.mean()) <= 5e-6 / math.sqrt(n)
    for joint in range(3):     # locked joints are noisy too
        assert np.std(error[:, joint]) > 0.5e-6
    quantised = base.with_encoder(encoder_resolution=1e-6)
    steps = quantised.q / 1e-6
    assert np.max(np.abs(steps - np.round(steps))) <= 1e-6
    assert np.max(np.abs(quantised.q - base.q_true)) <= 0.5e-6 + 1e-15
    direct = simulate_release(NOMINAL, 2, (0.27, 0.24), encoder_noise_std=1e-6,
                              encoder_resolution=1e-7, seed=9)
    assert np.array_equal(direct.q_true, base.q_true)
    assert np.max(np.abs(direct.q - direct.q_true)) < 1e-5
    with pytest.raises(ValueError, match='rng'):
        encoder_readings(base.q_true, noise_std=1e-6)


@pytest.mark.parametrize('call, field', [
    (lambda: simulate_release(NOMINAL, 3, (0.25, 0.25)), 'released'),
    (lambda: simulate_release(NOMINAL, 0, (0.25,)), 'q_locked'),
    (lambda: simulate_release(NOMINAL, 0, (0.25, 0.25), rate_hz=0.0), 'rate_hz'),
    (lambda: simulate_release(NOMINAL, 0, (0.25, 0.25), encoder_noise_std=-1.0),
     'encoder_noise_std'),
    (lambda: simulate_release(NOMINAL, 0, (0.25, 0.25), damping=-1.0), 'damping'),
    (lambda: simulate_release(NOMINAL, 0, (0.25, 0.25), platform_mass=0.0), 'platform_mass'),
    (lambda: simulate_release(NOMINAL, 0, (0.25, 0.25), viscosity=1.0), 'viscosity'),
    (lambda: simulate_release(NOMINAL, 0, (0.25, 0.25), joint_limits=(0.3, 0.2)),
     'joint_limits'),
    (lambda: simulate_release(NOMINAL, 0, (0.25, 0.25), joint_limits=(0.0, 0.24)),
     'q_locked'),
])
def test_bad_input_is_rejected_naming_the_field(call, field):
    with pytest.raises(ValueError, match=field):
        call()


def test_a_start_that_does_not_assemble_is_a_simulation_error():
    with pytest.raises(SimulationError, match='does not assemble'):
        simulate_release(NOMINAL, 0, (0.45, 0.45))


# Asymmetric robots of a few mm and degrees from nominal; the first is the one whose release
# (joint 0, locks 0.245 / 0.28 m) once crashed in the end-of-motion search.
SWEEP_ROBOTS = [
    KinematicParameters(np.radians(117), np.radians(238), 0.095, (0.29, 0.305, 0.31),
                        np.radians([32, 28, 31]), (0.095, 0.105, 0.1)),
    KinematicParameters(np.radians(123), np.radians(236), 0.105, (0.31, 0.295, 0.30),
                        np.radians([28, 32, 29]), (0.104, 0.097, 0.102)),
]
SWEEP_LEVELS = (0.21, 0.26, 0.31)


def test_the_end_of_motion_is_found_after_a_fold_the_trace_stepped_past():
    # The trace's last interval starts beyond the end-of-motion target: the crossing lies in
    # an earlier interval.
    result = simulate_release(SWEEP_ROBOTS[0], 0, (0.245, 0.28))
    assert result.outcome is ReleaseOutcome.PASSED_FOLD, result.reason
    assert abs(result.true_peak - singular_reading(SWEEP_ROBOTS[0], 0, (0.245, 0.28))) <= 1e-9
    assert result.q_true[-1, 0] == pytest.approx(result.true_peak - 1e-3, abs=1e-12)


@pytest.mark.parametrize('robot_index', range(len(SWEEP_ROBOTS)))
def test_a_grid_of_releases_gives_a_result_or_a_simulation_error(robot_index):
    robot = SWEEP_ROBOTS[robot_index]
    outcomes = []
    for released in range(3):
        for locked in itertools.product(SWEEP_LEVELS, repeat=2):
            try:
                result = simulate_release(robot, released, locked, rate_hz=200.0)
            except SimulationError as error:
                assert str(error), (released, locked)
                outcomes.append('error')
                continue
            outcomes.append(result.outcome.value)
            if result.outcome is ReleaseOutcome.PASSED_FOLD:
                try:
                    expected = singular_reading(robot, released, locked)
                except NoSingularityError:
                    # The physics passes a fold the model does not count as a singular
                    # reading: its branch leaves the working mode first.
                    outcomes[-1] = 'outside_working_mode'
                    continue
                assert abs(result.true_peak - expected) <= 1e-9, (released, locked)
                outcomes[-1] = 'compared'
    # Most of the band is a working release; the rest fails by name, never by a crash.
    assert outcomes.count('compared') >= len(outcomes) // 2, outcomes


def test_commanded_move_is_smooth_and_within_speed():
    move = commanded_move((0.25, 0.26, 0.27), (0.30, 0.24, 0.27), rate_hz=1000.0, speed=0.1)
    assert np.array_equal(move.q_true[0], [0.25, 0.26, 0.27])
    assert np.allclose(move.q_true[-1], [0.30, 0.24, 0.27], atol=1e-15)
    assert np.max(np.abs(move.velocity)) <= 0.1 + 1e-12
    assert np.max(np.abs(move.velocity[:, 0])) == pytest.approx(0.1, rel=1e-3)
    assert np.all(move.velocity[[0, -1]] == 0.0)
    assert np.allclose(np.diff(move.t), 1e-3)
    assert move.t[-1] == pytest.approx(1.875 * 0.05 / 0.1, abs=1e-3)


def test_plan_run_strings_moves_and_releases_into_one_stream():
    plan = Plan(np.array([0, 1, 0]), np.array([[0.25, 0.27], [0.23, 0.28], [0.45, 0.45]]))
    segments = list(simulate_plan(ASYMMETRIC, plan, seed=4))
    assert [(s.kind, s.index) for s in segments] == [
        ('release', 0), ('move', 1), ('release', 1), ('move', 2), ('release', 2)]
    assert segments[-1].error and segments[-1].q.shape == (0, 3)
    for previous, current in zip(segments[:-2], segments[1:-1]):
        # Noise-free: each segment starts where the one before ended.
        assert np.allclose(current.q[0], previous.q[-1], atol=1e-15)
    for segment in segments[:-1]:
        assert np.all(np.isfinite(segment.q)) and segment.q.shape == segment.velocity.shape
    assert segments[2].release.true_peak == pytest.approx(
        singular_reading(ASYMMETRIC, 1, (0.23, 0.28)), abs=1e-9)
    noisy = [s.q for s in simulate_plan(ASYMMETRIC, plan.take([0, 1]), seed=4,
                                        encoder_noise_std=1e-6)]
    again = [s.q for s in simulate_plan(ASYMMETRIC, plan.take([0, 1]), seed=4,
                                        encoder_noise_std=1e-6)]
    assert all(np.array_equal(a, b) for a, b in zip(noisy, again))


class SlowExecutor:
    """An executor whose futures report 'not done' to the first `polls` done() calls."""

    def __init__(self, polls):
        self.polls = polls

    def submit(self, function, *arguments, **keywords):
        from concurrent.futures import Future

        future = Future()
        future.set_result(function(*arguments, **keywords))
        remaining = [self.polls]

        def done():
            remaining[0] -= 1
            return remaining[0] < 0
        future.done = done
        return future


def test_plan_run_with_an_executor_matches_the_serial_run_and_holds_while_waiting():
    plan = Plan(np.array([0, 2]), np.array([[0.25, 0.27], [0.26, 0.24]]))
    options = {'encoder_noise_std': 1e-6, 'seed': 8}
    serial = list(simulate_plan(ASYMMETRIC, plan, **options))
    waiting = list(simulate_plan(ASYMMETRIC, plan, executor=SlowExecutor(3), wait_hold=0.01,
                                 **options))
    assert [s.kind for s in waiting] == ['hold'] * 3 + ['release', 'move'] + ['hold'] * 3 + [
        'release']
    for hold in (s for s in waiting if s.kind == 'hold'):
        assert hold.q.shape == (10, 3) and np.all(hold.velocity == 0.0)
    start = waiting[3].release.q_true[0]
    assert np.max(np.abs(waiting[0].q - start)) < 1e-5        # noise only, at the start pose
    quiet = list(simulate_plan(ASYMMETRIC, plan, executor=SlowExecutor(2), wait_hold=0.0,
                               **options))
    assert [(s.kind, len(s.q)) for s in quiet if s.kind == 'hold'] == [('hold', 0)] * 4
    releases = [(s.q, s.release.true_peak) for s in serial if s.kind == 'release']
    assert len(releases) == 2
    for (q, peak), other in zip(releases, [s for s in waiting if s.kind == 'release']):
        assert np.array_equal(q, other.q) and peak == other.release.true_peak
