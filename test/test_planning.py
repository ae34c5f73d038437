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
Tests of measurement planning and of the honesty of the reported uncertainty.

The Monte Carlo study: 1 um encoder noise on every reading, the nominal robot
perturbed by a few mm / tenths of a degree, d01 known from homing, the optimal plan of 48.
"""

import math

import numpy as np
from prs3_calibration import (
    calibrate, candidate_configurations, grid_plan, HeightReference, KinematicParameters,
    optimal_plan, paper_plan, PARAMETER_NAMES, pose_error, predict_accuracy, solve_folds)
from prs3_calibration.core.model import ANGLE_PARAMETERS
from prs3_calibration.core.planning import VARIATION, workspace
import pytest
from robots import perturbed, readings_of

NOMINAL = KinematicParameters.nominal()
NOISE = 1e-6
RUNS = 30


@pytest.fixture(scope='module')
def study():
    """Plan on the nominal robot, then calibrate RUNS noisy data sets of the true robot."""
    true = perturbed(NOMINAL)
    candidates = candidate_configurations(NOMINAL)
    space = workspace(NOMINAL)
    plan = optimal_plan(NOMINAL, 48, noise_std=NOISE, fixed=('d01',), candidates=candidates,
                        space=space)
    prediction = predict_accuracy(plan, NOMINAL, NOISE, fixed=('d01',), space=space)
    initial = NOMINAL.replace(d01=true.d0[0])      # homing reference: d01 known
    rng = np.random.default_rng(2026)
    errors, std_devs, pose = [], [], []
    for _ in range(RUNS):
        result = calibrate(readings_of(true, plan, NOISE, rng), initial, fixed=('d01',),
                           noise_std=NOISE)
        assert result.success, result.message
        errors.append(result.parameters.as_vector() - true.as_vector())
        std_devs.append(result.std_dev)
        pose.append(pose_error(result.parameters, true).rms_position)
    return {'true': true, 'candidates': candidates, 'space': space, 'plan': plan,
            'prediction': prediction, 'errors': np.array(errors),
            'std_devs': np.array(std_devs), 'pose': np.array(pose)}


def test_reported_std_dev_matches_monte_carlo(study):
    free = [i for i, n in enumerate(PARAMETER_NAMES) if n != 'd01']
    empirical = np.sqrt(np.mean(study['errors'][:, free] ** 2, axis=0))
    reported = np.sqrt(np.mean(study['std_devs'][:, free] ** 2, axis=0))
    ratio = empirical / reported
    names = [PARAMETER_NAMES[i] for i in free]
    assert np.all((ratio >= 0.7) & (ratio <= 1.4)), dict(zip(names, np.round(ratio, 3)))


def test_monte_carlo_pose_error_matches_prediction_and_target(study):
    monte_carlo = float(np.sqrt(np.mean(study['pose'] ** 2)))
    predicted = study['prediction'].position_rms
    assert monte_carlo <= 1.4 * predicted, (monte_carlo, predicted)
    assert monte_carlo >= predicted / 1.4, (monte_carlo, predicted)
    assert monte_carlo <= 8e-6, monte_carlo       # target: N = 48, d01 known, 1 um noise


def test_optimal_plan_beats_grid_and_d_optimal(study):
    space, candidates = study['space'], study['candidates']
    optimal = study['prediction'].position_rms
    grid = predict_accuracy(grid_plan(candidates, 48), NOMINAL, NOISE, fixed=('d01',),
                            space=space).position_rms
    d_optimal = predict_accuracy(
        optimal_plan(NOMINAL, 48, NOISE, fixed=('d01',), candidates=candidates, space=space,
                     criterion='d-optimal'), NOMINAL, NOISE, fixed=('d01',),
        space=space).position_rms
    assert grid > 1.5 * optimal, (grid, optimal)
    assert d_optimal > optimal, (d_optimal, optimal)


def test_paper_plan_is_worse_than_not_calibrating(study):
    uncalibrated = pose_error(NOMINAL, study['true']).rms_position
    assert 1e-3 < uncalibrated < 6e-3       # "a few mm" of pose error before calibration
    paper = predict_accuracy(paper_plan(NOMINAL), NOMINAL, NOISE, space=study['space'])
    assert paper.position_rms > uncalibrated, (paper.position_rms, uncalibrated)
    assert paper.condition_number > 1e4


def test_candidates_stay_feasible_for_unseen_variations(study):
    candidates = study['candidates']
    assert len(candidates) > 100
    assert np.any(candidates.q_locked[:, 0] != candidates.q_locked[:, 1])
    rng = np.random.default_rng(99)
    scale = np.array([VARIATION[1] if n in ANGLE_PARAMETERS else VARIATION[0]
                      for n in PARAMETER_NAMES])
    nominal_folds = solve_folds(NOMINAL, candidates.released, candidates.q_locked)
    for _ in range(3):
        robot = KinematicParameters.from_vector(
            NOMINAL.as_vector() + rng.uniform(-1.0, 1.0, 12) * scale)
        # Warm solves that fail validation are traced from scratch, so this is a full check.
        folds = solve_folds(robot, candidates.released, candidates.q_locked,
                            warm=nominal_folds, allow_invalid=True)
        assert np.all(folds.valid)


def test_paper_plan_layout():
    plan = paper_plan(NOMINAL)
    assert len(plan) == 12
    assert sorted(np.bincount(plan.released).tolist()) == [4, 4, 4]
    assert np.all(plan.q_locked[:, 0] == plan.q_locked[:, 1])
    with pytest.raises(ValueError, match='not all feasible'):
        paper_plan(NOMINAL, band=(0.05, 0.6))


def test_pose_error_separates_the_vertical_offset(study):
    true = study['true']
    same = pose_error(true, true)
    assert same.rms_position <= 1e-12 and same.rms_orientation <= 1e-12
    # The weak direction without a reference (a common d0 shift with matching l, gamma, r_p)
    # lifts the platform almost uniformly (docs/design.md section 4): the relative error is small.
    result = calibrate(readings_of(true, study['plan']), NOMINAL, height_prior_std=None)
    weak = result.weak_direction / np.mean(result.weak_direction[9:])
    shifted = KinematicParameters.from_vector(true.as_vector() + 1e-4 * weak)
    report = pose_error(shifted, true)
    assert report.rms_position > 5e-5
    assert report.rms_position_relative < report.rms_position / 5
    assert math.isclose(abs(report.vertical_offset), report.rms_position, rel_tol=0.2)
    assert report.poses > 200


def test_plans_use_priors_and_height_references():
    candidates = candidate_configurations(NOMINAL, step=0.015)
    space = workspace(NOMINAL, count=100)
    reference = HeightReference([0.26, 0.26, 0.26], 0.39, 1e-6)
    unreferenced = optimal_plan(NOMINAL, 24, NOISE, fixed=(), candidates=candidates,
                                space=space)
    none = predict_accuracy(unreferenced, NOMINAL, NOISE, space=space).position_rms
    for extra in ({'priors': {'d01': (0.1, 1e-6)}}, {'references': [reference]}):
        plan = optimal_plan(NOMINAL, 24, NOISE, fixed=(), candidates=candidates, space=space,
                            **extra)
        with_reference = predict_accuracy(plan, NOMINAL, NOISE, space=space, **extra)
        assert len(plan) == 24
        assert with_reference.position_rms < none / 10, (extra, with_reference, none)
