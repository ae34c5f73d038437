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
Test calibration and planning with the extended model on robots as built.

Noise-free readings are exact to ~1e-16 m; the lattice plan's column-scaled condition number
is ~1e5, so the identifiable geometry is recovered to ~1e-16 x 1e5 x (parameter scale) and
the gauge-aligned prediction to ~1e-13 m; the tolerances below keep a factor 10-100 for LM's
stopping rule.
"""

import math
from pathlib import Path

import numpy as np
from prs3_calibration.core.calibration import calibrate, CalibrationError
from prs3_calibration.core.extended_model import EXTENDED_MODEL, ExtendedParameters
from prs3_calibration.core.gauge import GAUGE_HELD, gauge_representative
from prs3_calibration.core.identifiability import identifiability
from prs3_calibration.core.kinematics import forward_kinematics
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.planning import optimal_plan, predict_accuracy, workspace
from prs3_calibration.core.readings import Reading
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.simulation.as_built import as_built
import pytest

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = KinematicParameters.from_yaml(ROOT / 'config' / 'simulated_robot.yaml')
NOMINAL = KinematicParameters.nominal()


def lattice_plan(levels):
    """Return every joint released at each pair of `levels` (m): 3 len(levels)^2 releases."""
    pairs = np.array([(a, b) for a in levels for b in levels])
    return Plan(np.repeat(np.arange(3), len(pairs)), np.tile(pairs, (3, 1)))


PLAN = lattice_plan(np.linspace(0.235, 0.295, 4))


def readings_of(robot, plan):
    folds = solve_folds(robot, plan.released, plan.q_locked)
    return [Reading(int(j), q) for j, q in zip(plan.released, folds.readings)]


@pytest.mark.parametrize('seed, length, angle', [(11, 1e-4, 0.05), (12, 3e-4, 0.2)])
def test_noise_free_extended_calibration_recovers_the_identifiable_geometry(seed, length, angle):
    truth = as_built(SIMULATED, np.random.default_rng(seed), length, math.radians(angle))
    result = calibrate(readings_of(truth, PLAN), NOMINAL, model='extended', noise_std=1e-6)
    assert result.success, result.message
    assert isinstance(result.parameters, ExtendedParameters)
    assert result.rms_residual <= 1e-13
    # The nominal start fixes the convention's held values, so the answer is the truth's
    # gauge representative with the nominal as reference.
    expected = gauge_representative(truth, reference=NOMINAL)
    assert np.max(np.abs(result.parameters.as_vector() - expected.as_vector())) <= 1e-10
    q = np.random.default_rng(1).uniform(0.23, 0.30, size=(50, 3))
    fitted, actual = forward_kinematics(result.parameters, q), forward_kinematics(expected, q)
    assert np.max(np.abs(fitted.joints - actual.joints)) <= 1e-12
    assert len(result.free) == 21 and not set(result.free) & set(GAUGE_HELD)
    assert result.reference == 'gauge convention'
    assert any('external registration' in w for w in result.warnings)


def test_the_12_parameter_fit_of_a_robot_as_built_leaves_a_misfit():
    truth = as_built(SIMULATED, np.random.default_rng(12), 3e-4, math.radians(0.2))
    result = calibrate(readings_of(truth, PLAN), NOMINAL, noise_std=1e-6)
    assert result.rms_residual > 1e-6        # far above the 1e-16 m of exact readings


def test_unknown_model_is_refused_listing_the_accepted():
    with pytest.raises(CalibrationError, match="'12', 'extended'"):
        calibrate(readings_of(SIMULATED, PLAN), NOMINAL, model='36')


def test_an_extended_initial_is_not_downgraded():
    with pytest.raises(CalibrationError, match='nothing is downgraded'):
        calibrate(readings_of(SIMULATED, PLAN), ExtendedParameters.nominal())


def test_unknown_fixed_name_names_the_extended_parameters():
    with pytest.raises((CalibrationError, ValueError), match='tilt1'):
        calibrate(readings_of(SIMULATED, PLAN), NOMINAL, model='extended', fixed=('alpha',))


def test_extended_prediction_and_plan():
    extended = ExtendedParameters.nominal()
    space = workspace(extended, count=60)
    prediction = predict_accuracy(PLAN, NOMINAL, 1e-6, model='extended', space=space)
    assert prediction.std_dev.shape == (36,)
    held = [EXTENDED_MODEL.parameter_index(n) for n in GAUGE_HELD]
    assert np.all(prediction.std_dev[held] == 0.0)
    assert 0.0 < prediction.position_rms_aligned < prediction.position_rms
    plan = optimal_plan(NOMINAL, 40, model='extended', candidates=PLAN, space=space)
    assert len(plan.released) == 40
    assert identifiability(plan, extended).ok
    chosen = predict_accuracy(plan, extended, 1e-6, space=space).position_rms_aligned
    first = predict_accuracy(PLAN.take(np.arange(40) % len(PLAN.released)), extended, 1e-6,
                             space=space).position_rms_aligned
    assert chosen < first


def test_the_recommended_extended_plan_identifies_the_model():
    plan = Plan.from_yaml(ROOT / 'config' / 'extended_plan.yaml')
    assert len(plan.released) <= 150
    report = identifiability(plan, as_built(SIMULATED, np.random.default_rng(3), 1e-4,
                                            math.radians(0.05)))
    assert report.ok and report.identifiable == 21
