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

"""Test the model a calibration request fits, ``auto``, and the calibrated YAML of either model."""

import math
from pathlib import Path

import numpy as np
from prs3_calibration.core.extended_model import ExtendedParameters, load_parameters
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.readings import Reading
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.service.calibrated import resume_from
from prs3_calibration.service.model_choice import request_model, solve_model, start_for
from prs3_calibration.service.solve import solve, solve_settings, write_calibrated_yaml
from prs3_calibration.simulation.as_built import as_built
import pytest

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = KinematicParameters.from_yaml(ROOT / 'config' / 'simulated_robot.yaml')
NOMINAL = KinematicParameters.nominal()
LEVELS = np.linspace(0.235, 0.295, 4)
PAIRS = np.array([(a, b) for a in LEVELS for b in LEVELS])
#: Every joint released at each pair of locked levels: identifies the extended model.
LATTICE = Plan(np.repeat(np.arange(3), len(PAIRS)), np.tile(PAIRS, (3, 1)))
#: The declared reading precision (m); the readings are exact, so a model that matches the
#: robot fits far inside it and one that does not leaves micrometre residuals.
PRECISION = 1e-7


def readings_of(robot, plan=LATTICE):
    folds = solve_folds(robot, plan.released, plan.q_locked)
    return [Reading(int(j), q) for j, q in zip(plan.released, folds.readings)]


def as_built_robot():
    return as_built(SIMULATED, np.random.default_rng(12), 3e-4, math.radians(0.2))


def test_request_model_defaults_to_the_node_and_refuses_unknown_names():
    assert request_model('', '12') == '12'
    assert request_model('', 'auto') == 'auto'
    assert request_model('extended', '12') == 'extended'
    with pytest.raises(ValueError, match="request model: unknown model '36'; accepted: '' "
                                         r"\(the node's model parameter\), '12', 'extended', "
                                         "'auto'"):
        request_model('36', '12')


def test_a_12_parameter_fit_starts_from_extended_parameters_at_their_nearest_12():
    extended = ExtendedParameters.from_12(SIMULATED)
    start = start_for('12', extended)
    assert isinstance(start, KinematicParameters)
    # The nearest 12-parameter robot (a start only, not the 12-parameter truth: its r_p is the
    # joints' mean radius about their centroid).
    assert np.array_equal(start.as_vector(), extended.approximate_12().as_vector())
    assert start_for('extended', SIMULATED) is SIMULATED


def test_auto_keeps_the_adequate_12_parameter_model():
    settings = solve_settings(noise_std=PRECISION)
    result, note = solve_model(solve, readings_of(SIMULATED), NOMINAL, settings, 'auto')
    assert result.success and result.adequate
    assert isinstance(result.parameters, KinematicParameters)
    assert 'the 12-parameter model is adequate' in note and 'not fitted' in note


def test_auto_chooses_the_extended_model_for_a_robot_as_built_and_it_reloads(tmp_path):
    settings = solve_settings(noise_std=PRECISION)
    readings = readings_of(as_built_robot())
    result, note = solve_model(solve, readings, NOMINAL, settings, 'auto')
    assert result.success and result.adequate, result.message
    assert isinstance(result.parameters, ExtendedParameters)
    assert 'chose the extended model' in note and 'chi2/dof 12-parameter' in note
    simple = solve(readings, NOMINAL, settings, model='12')
    assert simple.adequate is False
    assert f'12-parameter {simple.chi2_per_dof:.4g}' in note

    path = tmp_path / 'calibrated.yaml'
    write_calibrated_yaml(path, result, settings)
    assert load_parameters(path) == result.parameters
    kept = resume_from(path)
    assert kept.parameters == result.parameters
    assert np.array_equal(kept.std_dev, result.std_dev)
    assert kept.adequate is True and kept.chi2_per_dof == result.chi2_per_dof


def test_auto_without_a_plan_that_identifies_the_extended_model_keeps_12():
    # Two locked levels: 12 distinct configurations, each released twice, fewer than the 21
    # combinations the extended model needs; the 12-parameter fit cannot follow them.
    pairs = np.array([(a, b) for a in LEVELS[[0, -1]] for b in LEVELS[[0, -1]]])
    plan = Plan(np.tile(np.repeat(np.arange(3), len(pairs)), 2), np.tile(pairs, (6, 1)))
    readings = readings_of(as_built_robot(), plan)
    result, note = solve_model(solve, readings, NOMINAL, solve_settings(noise_std=PRECISION),
                               'auto')
    assert isinstance(result.parameters, KinematicParameters)
    assert result.adequate is False
    assert 'do not identify the extended model' in note
