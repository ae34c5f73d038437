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
Tests of the statistics of calibrate(): reading precision, model adequacy, gross errors.

Also what fixes the absolute height, the all-fixed refusal and the solver's messages.
"""

import math

import numpy as np
from prs3_calibration import (
    calibrate, CalibrationError, grid_plan, KinematicParameters,
    PARAMETER_NAMES, Plan, Reading)
from prs3_calibration.core.calibration import (
    ADEQUACY_SIGNIFICANCE, DEFAULT_HEIGHT_PRIOR_STD, RESIDUAL_CEILING, solver_message)
from prs3_calibration.core.planning import optimal_plan
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.service.solve import solve, solve_settings
import pytest
from robots import fine_candidates, perturbed, readings_of
from synthetic_readings import PLAN_FILE, true_robot

NOMINAL = KinematicParameters.nominal()
NOISE = 1e-6
D0 = [PARAMETER_NAMES.index(n) for n in ('d01', 'd02', 'd03')]


@pytest.fixture(scope='module')
def plan():
    """Return a 48-release grid plan with unequal locks over the nominal's feasible band."""
    return grid_plan(fine_candidates('nominal'), 48)


@pytest.fixture(scope='module')
def default_plan():
    """Return the package's default 48-release plan."""
    return Plan.from_yaml(PLAN_FILE)


@pytest.mark.parametrize('std, message', [
    (0.0, 'finite and > 0'), (-1e-6, 'finite and > 0'), (math.nan, 'finite and > 0'),
    (math.inf, 'finite and > 0'), ('abc', 'a number > 0'), (True, 'a number > 0')])
def test_reading_std_is_validated(std, message):
    with pytest.raises(ValueError, match=f'reading std must be {message}'):
        Reading(0, [0.25, 0.26, 0.27], std)


def test_reading_std_round_trip():
    known = Reading(1, [0.25, 0.31, 0.27], 2e-7)
    assert known.to_dict() == {'released': 1, 'q': [0.25, 0.31, 0.27], 'std': 2e-7}
    assert Reading.from_dict(known.to_dict()) == known
    unknown = Reading(1, [0.25, 0.31, 0.27])
    assert 'std' not in unknown.to_dict() and unknown.std is None
    assert Reading.from_dict(unknown.to_dict()) == unknown != known


def _with_std(readings, stds):
    return [Reading(r.released, r.q, s) for r, s in zip(readings, stds)]


def test_per_reading_std_are_the_weights(plan):
    true = perturbed(NOMINAL)
    readings = readings_of(true, plan, NOISE, np.random.default_rng(4))
    given = calibrate(readings, true, noise_std=NOISE)
    stated = calibrate(_with_std(readings, [NOISE] * len(readings)), true)
    assert given.adequate is not None and stated.adequate is not None
    assert np.allclose(stated.parameters.as_vector(), given.parameters.as_vector(),
                       rtol=0, atol=1e-12)
    assert np.allclose(stated.covariance, given.covariance, rtol=1e-9, atol=0)
    assert stated.chi2 == pytest.approx(given.chi2, rel=1e-9)
    # Unequal precision: a 3 um change of a reading stated 100x less precise moves the fit
    # 1e4x less (its weight squared) than the same change of a precise one.
    q = readings[5].q.copy()
    q[readings[5].released] += 3 * NOISE
    shifted = readings[:5] + [Reading(readings[5].released, q)] + readings[6:]
    stds = [NOISE] * len(readings)
    stds[5] = 100 * NOISE

    def moved(stds):
        before = calibrate(_with_std(readings, stds), true).parameters.as_vector()
        after = calibrate(_with_std(shifted, stds), true).parameters.as_vector()
        return np.abs(after - before)
    move_loose, move_tight = moved(stds), moved([NOISE] * len(readings))
    assert np.all(move_loose < move_tight / 1000), move_loose / move_tight
    # A std on only some readings leaves the precision unknown: no adequacy verdict.
    partial = calibrate(_with_std(readings, [NOISE] + [None] * (len(readings) - 1)), true)
    assert partial.adequate is None and math.isnan(partial.adequacy_p_value)
    assert not any(r.std is None for r in _with_std(readings, stds))


def test_a_robot_that_matches_the_model_is_not_flagged(plan):
    """False alarms at the stated noise: at most 4 of 40 (5 %); the level is 0.1 %."""
    true = perturbed(NOMINAL)
    folds = solve_folds(true, plan.released, plan.q_locked)
    alarms, per_dof = 0, []
    for seed in range(40):
        rng = np.random.default_rng(1000 + seed)
        q = folds.readings + rng.normal(0.0, NOISE, folds.readings.shape)
        readings = [Reading(int(j), t) for j, t in zip(plan.released, q)]
        result = calibrate(readings, true, noise_std=NOISE)
        assert result.adequate is not None and result.dof == len(readings) - 11
        assert 0.0 <= result.adequacy_p_value <= 1.0
        alarms += not result.adequate
        assert result.adequate == (result.adequacy_p_value >= ADEQUACY_SIGNIFICANCE)
        assert result.success == result.adequate, result.message
        per_dof.append(result.chi2_per_dof)
    assert alarms <= 4, alarms
    # The weights are the readings' real precision: chi-square per dof averages 1.
    assert 0.85 < np.mean(per_dof) < 1.15, np.mean(per_dof)


def as_built_readings(robot, plan, amplitude, rng):
    """
    Return readings of a robot the 12-parameter model cannot represent, with 1 um noise.

    The singular readings carry a smooth systematic error of `amplitude` (m), a function of
    the locked levels with a 4 cm period, which no parameter change absorbs.
    """
    folds = solve_folds(robot, plan.released, plan.q_locked)
    a, b = plan.q_locked.T
    systematic = amplitude * np.sin(2 * np.pi * a / 0.04) * np.cos(2 * np.pi * b / 0.04 + 1.0)
    q = folds.readings.copy()
    q[np.arange(len(q)), plan.released] += systematic
    q += rng.normal(0.0, NOISE, q.shape)
    return [Reading(int(j), t) for j, t in zip(plan.released, q)]


def test_an_inadequate_model_is_flagged_and_not_blamed_on_readings(plan):
    true = perturbed(NOMINAL)
    for seed in range(5):
        readings = as_built_readings(true, plan, 30e-6, np.random.default_rng(seed))
        for result in (calibrate(readings, NOMINAL, noise_std=NOISE),
                       calibrate(_with_std(readings, [NOISE] * len(readings)), NOMINAL)):
            assert result.adequate is False and not result.success
            assert result.adequacy_p_value < ADEQUACY_SIGNIFICANCE
            ratio = math.sqrt(result.chi2_per_dof)
            assert ratio > 5
            assert f'RMS weighted residual {ratio:.3g}x' in result.message
            assert "model='extended'" in result.message
            assert 'remove' not in result.message and 're-measure' not in result.message
            assert result.excluded == [], result.excluded


def _mixed(truth, plan, bad_count, seed):
    """Return (good + bad readings, bad indices): bad ones of a robot ~5 mm different."""
    rng = np.random.default_rng(seed)
    good = readings_of(truth, plan, 5e-7, rng)
    other = perturbed(truth, 2.5)
    feasible = solve_folds(other, plan.released, plan.q_locked, allow_invalid=True).valid
    picks = rng.choice(np.flatnonzero(feasible), size=bad_count, replace=False)
    bad = readings_of(other, plan.take(picks), 5e-7, rng)
    readings = good + bad
    order = rng.permutation(len(readings))
    readings = [readings[i] for i in order]
    bad_index = sorted(int(np.flatnonzero(order == len(good) + n)[0]) for n in range(bad_count))
    return readings, bad_index, good


@pytest.mark.parametrize('bad_count, noise_std', [(6, None), (8, 5e-7), (12, None)])
def test_gross_errors_are_set_aside_by_name(default_plan, bad_count, noise_std):
    """
    48 good readings and up to 20 % of readings of another robot (~5 mm different).

    The robust fit must find exactly the other robot's readings, set them aside by name and
    reach the fit of the good readings alone; with the precision unknown (the default) and
    given.
    """
    truth = true_robot()
    readings, bad, good = _mixed(truth, default_plan, bad_count, seed=bad_count)
    result = calibrate(readings, NOMINAL, noise_std=noise_std)
    assert result.success, result.message
    assert [i for i, _ in result.excluded] == bad
    assert all(abs(r) > 1e-4 for _, r in result.excluded)
    assert f'readings {bad} set aside as gross errors' in result.message
    assert result.readings_used == len(good)
    clean = calibrate(good, NOMINAL, noise_std=noise_std)
    # Same kept readings, same minimum: equal to the LM's convergence (a fraction of the std).
    difference = np.abs(result.parameters.as_vector() - clean.parameters.as_vector())
    assert np.all(difference <= 1e-3 * clean.std_dev + 1e-12), difference / clean.std_dev
    assert result.rms_residual < 2e-6


def test_readings_of_another_robot_beyond_the_set_aside_limit_fail(default_plan):
    """24 of 72 readings (a third) from another robot: more than may be set aside."""
    readings, _, _ = _mixed(true_robot(), default_plan, 24, seed=24)
    result = calibrate(readings, NOMINAL)
    assert not result.success and result.excluded == []
    assert f'exceeds {RESIDUAL_CEILING * 1e6:g} um' in result.message, result.message


def test_holding_eleven_parameters_at_nominal_is_not_a_success(default_plan):
    truth = true_robot()
    readings = readings_of(truth, default_plan, 5e-7, np.random.default_rng(0))
    fixed = [n for n in PARAMETER_NAMES if n != 'l1']
    result = calibrate(readings, NOMINAL, fixed=fixed)
    assert result.rms_residual > RESIDUAL_CEILING
    assert not result.success
    assert f'exceeds {RESIDUAL_CEILING * 1e6:g} um' in result.message
    assert 'free a held parameter' in result.message


def test_without_reference_the_common_height_stays_at_the_initial_value(default_plan):
    """The issue's case: default plan, 1 um noise, from nominal, no reference."""
    truth = true_robot()
    readings = readings_of(truth, default_plan, NOISE, np.random.default_rng(0))
    result = calibrate(readings, NOMINAL, noise_std=NOISE)
    assert result.success, result.message
    nominal_error = abs(np.mean(NOMINAL.d0) - np.mean(truth.d0))
    error = abs(np.mean(result.parameters.d0) - np.mean(truth.d0))
    assert error <= nominal_error + 1e-15
    assert result.reference == 'held'
    assert "initial parameters' tolerance (1 mm)" in result.reference_note
    assert any('no absolute reference' in w for w in result.warnings)
    # The reported uncertainty of the common height is the stated tolerance.
    mean = np.zeros(len(PARAMETER_NAMES))
    mean[D0] = 1.0 / 3.0
    assert math.sqrt(mean @ result.covariance @ mean) == pytest.approx(
        DEFAULT_HEIGHT_PRIOR_STD, rel=1e-9)
    free = calibrate(readings, NOMINAL, noise_std=NOISE, height_prior_std=None)
    assert free.reference == 'none'
    # Unheld, the readings move the common height further than nominal's error.
    assert abs(np.mean(free.parameters.d0) - np.mean(truth.d0)) > nominal_error
    with pytest.raises(CalibrationError, match='height_prior_std must be > 0 m'):
        calibrate(readings, NOMINAL, height_prior_std=0.0)


def test_all_parameters_fixed_is_a_clear_error(default_plan):
    readings = readings_of(NOMINAL, default_plan)
    message = f'all {len(PARAMETER_NAMES)} parameters are fixed'
    with pytest.raises(CalibrationError, match=message):
        calibrate(readings, NOMINAL, fixed=PARAMETER_NAMES)
    with pytest.raises(CalibrationError, match=message):
        solve(readings, NOMINAL, solve_settings(fixed=PARAMETER_NAMES))
    with pytest.raises(ValueError, match=message):
        optimal_plan(NOMINAL, 12, fixed=PARAMETER_NAMES)


def test_solver_statuses_are_said_in_the_package_words(plan):
    sentences = {status: solver_message(status, 100) for status in (-1, 0, 1, 2, 3, 4, 5)}
    assert len(set(sentences.values())) == 7
    for status, sentence in sentences.items():
        assert sentence.startswith('converged' if status > 0 else 'did not converge')
        for scipy_word in ('xtol', 'ftol', 'gtol', 'MINPACK', '`', 'termination'):
            assert scipy_word not in sentence
    assert '100 iterations' in sentences[0]
    assert 'parameter step' in sentences[3]
    assert 'Gauss-Newton step' in sentences[5]      # the fit's own convergence test
    result = calibrate(readings_of(perturbed(NOMINAL), plan), NOMINAL, noise_std=NOISE)
    assert result.message == solver_message(result.solver_status, 100)
    stopped = calibrate(readings_of(perturbed(NOMINAL), plan), NOMINAL, max_iterations=1)
    assert stopped.solver_status == 0 and not stopped.success
    assert stopped.message.startswith(solver_message(0, 1))
