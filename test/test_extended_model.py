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
Test the extended 36-parameter model: the 12-parameter special case, exact derivatives, FK/IDS.

Tolerances come from rounding: the special case and round trips agree to a few ulp of the
0.3 m lengths (<= 1e-14 m, <= 1e-12 m through iterative solves); central differences of the
closure (no nested solve) with step h are exact to O(h^2 f''') ~ 1e-10 relative.
"""

import math
from pathlib import Path

import numpy as np
from prs3_calibration.core.extended_model import EXTENDED_MODEL, EXTENDED_PARAMETER_NAMES
from prs3_calibration.core.extended_model import ExtendedParameters, load_parameters
from prs3_calibration.core.kinematics import closure_parameter_jacobian, forward_kinematics
from prs3_calibration.core.kinematics import inverse_kinematics, loop_terms
from prs3_calibration.core.model import KinematicParameters, PARAMETER_NAMES
from prs3_calibration.core.model_lookup import model_named
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.simulation.as_built import as_built
import pytest

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = KinematicParameters.from_yaml(ROOT / 'config' / 'simulated_robot.yaml')
DEG = math.pi / 180.0


def releases(count_per_joint=5, seed=1):
    """Return (released, q_locked) of releases at random unequal locked levels (m)."""
    rng = np.random.default_rng(seed)
    released = np.repeat(np.arange(3), count_per_joint)
    return released, rng.uniform(0.23, 0.30, size=(released.size, 2))


def built(seed=3, length=3e-4, angle=0.2 * DEG):
    """Return the simulated robot with errors beyond the 12 parameters."""
    return as_built(SIMULATED, np.random.default_rng(seed), length, angle)


def test_names_units_and_order():
    assert len(EXTENDED_PARAMETER_NAMES) == 36 == EXTENDED_MODEL.size
    assert EXTENDED_PARAMETER_NAMES[:12] == (
        'a1_x', 'a1_y', 'a1_z', 'theta1', 'gamma1', 'tilt1', 'yaw1', 'l1', 'd01',
        'p1_x', 'p1_y', 'p1_z')
    assert EXTENDED_MODEL.unit_of('tilt2') == 'rad' and EXTENDED_MODEL.unit_of('p3_z') == 'm'
    assert model_named('extended') is EXTENDED_MODEL
    assert model_named('12').parameter_names == PARAMETER_NAMES
    with pytest.raises(ValueError, match="'12', 'extended'"):
        model_named('36')


def test_special_case_reproduces_the_12_parameter_folds_and_fk():
    special = ExtendedParameters.from_12(SIMULATED)
    released, q_locked = releases()
    twelve = solve_folds(SIMULATED, released, q_locked)
    extended = solve_folds(special, released, q_locked)
    assert np.max(np.abs(extended.q_star - twelve.q_star)) <= 1e-14
    q = np.random.default_rng(0).uniform(0.22, 0.31, size=(40, 3))
    a, b = forward_kinematics(SIMULATED, q), forward_kinematics(special, q)
    assert np.max(np.abs(a.joints - b.joints)) <= 1e-14
    assert np.max(np.abs(a.position - b.position)) <= 1e-14
    assert np.max(np.abs(a.rotation - b.rotation)) <= 1e-14


def test_errors_beyond_the_model_move_the_folds():
    released, q_locked = releases()
    moved = solve_folds(built(), released, q_locked).q_star
    assert np.max(np.abs(moved - solve_folds(SIMULATED, released, q_locked).q_star)) > 1e-5


def test_closure_parameter_jacobian_matches_central_differences():
    robot = built()
    q = np.random.default_rng(2).uniform(0.23, 0.30, size=(6, 3))
    lam = forward_kinematics(robot, q).lam
    exact = closure_parameter_jacobian(robot, loop_terms(robot, lam, q))
    k, h = robot.as_vector(), 1e-6
    for p in range(36):
        step = np.zeros(36)
        step[p] = h
        plus = loop_terms(ExtendedParameters.from_vector(k + step), lam, q).f
        minus = loop_terms(ExtendedParameters.from_vector(k - step), lam, q).f
        assert np.max(np.abs((plus - minus) / (2 * h) - exact[..., p])) <= 1e-9, (
            EXTENDED_PARAMETER_NAMES[p])


def test_envelope_derivative_matches_differences_of_the_fold():
    # The fold is solved to ~1e-16 m, so differences of step 1e-6 are good to ~1e-9.
    robot = built()
    released, q_locked = releases(2)
    folds = solve_folds(robot, released, q_locked)
    k, h = robot.as_vector(), 1e-6
    for p in range(0, 36, 5):
        step = np.zeros(36)
        step[p] = h
        plus = solve_folds(ExtendedParameters.from_vector(k + step), released, q_locked,
                           warm=folds).q_star
        minus = solve_folds(ExtendedParameters.from_vector(k - step), released, q_locked,
                            warm=folds).q_star
        assert np.max(np.abs((plus - minus) / (2 * h) - folds.dq_dk[:, p])) <= 1e-7


def test_fk_ids_round_trip_on_a_robot_as_built():
    robot = built()
    q = np.random.default_rng(4).uniform(0.22, 0.31, size=(30, 3))
    pose = forward_kinematics(robot, q)
    psi, theta = pose.tilt
    assert np.max(np.abs(inverse_kinematics(robot, pose.position[:, 2], psi, theta) - q)) <= 1e-12
    # The joints lie on their leg circles: |S_i - b_i| = l_i, normal to the revolute axis.
    again = forward_kinematics(robot, inverse_kinematics(robot, pose.position[:, 2], psi, theta))
    assert np.max(np.abs(again.position - pose.position)) <= 1e-12


def test_yaml_round_trip(tmp_path):
    robot = built()
    path = tmp_path / 'robot.yaml'
    robot.to_yaml(path, extra={'description': 'as built'})
    loaded = ExtendedParameters.from_yaml(path)
    assert np.array_equal(loaded.as_vector(), robot.as_vector())
    assert isinstance(load_parameters(path), ExtendedParameters)


def test_a_12_parameter_file_loads_as_the_special_case():
    path = ROOT / 'config' / 'simulated_robot.yaml'
    loaded = ExtendedParameters.from_yaml(path)
    assert loaded == ExtendedParameters.from_12(SIMULATED)
    assert isinstance(load_parameters(path), KinematicParameters)


@pytest.mark.parametrize('edit, named', [
    (lambda d: d['branches'][1].pop('tilt'), 'branch 2: missing tilt'),
    (lambda d: d.update(model='fancy'), "unknown model 'fancy'"),
    (lambda d: d['branches'].pop(), 'branches must be a list of 3'),
    (lambda d: d['branches'][0].update(l=-0.3), 'branch 1: l must be > 0'),
    (lambda d: d['branches'][2].update(p=[0.1, 0.0]), 'branch 3: p must have exactly 3'),
    (lambda d: d['branches'][0].update(wobble=1.0), 'branch 1: unknown key'),
    (lambda d: d['branches'][1].update(yaw='x'), 'branch 2: yaw must be a number'),
])
def test_yaml_errors_name_the_field(tmp_path, edit, named):
    data = built().as_dict()
    edit(data)
    path = tmp_path / 'bad.yaml'
    import yaml
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=named):
        ExtendedParameters.from_yaml(path)
    with pytest.raises(ValueError, match=named):
        load_parameters(path)


def test_the_12_parameter_model_refuses_an_extended_robot():
    with pytest.raises(ValueError, match='nothing is downgraded'):
        model_named('12').embed(built())
