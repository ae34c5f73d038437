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
Test point references: validation, YAML loading, exact gradients, and their use in calibrate().

Tolerances: the platform centre of a 12-parameter robot is its frame origin to rounding of
0.4 m coordinates (1e-14 m). The exact gradient against central differences of step h differs
by the truncation h^2 |c'''| / 6, so by ~100x less at h / 10: the test asserts that ratio,
which a wrong gradient (an O(1) difference) cannot show. Noise-free recoveries as in
test_calibration (<= 1e-10 on the parameters).
"""

import math

import numpy as np
from prs3_calibration.core.calibration import calibrate, CalibrationError
from prs3_calibration.core.extended_model import EXTENDED_MODEL, ExtendedParameters
from prs3_calibration.core.gauge import gauge_representative, move_base, rotation_about
from prs3_calibration.core.kinematics import forward_kinematics
from prs3_calibration.core.model import KinematicParameters, PARAMETER_NAMES
from prs3_calibration.core.planning import paper_plan, predict_accuracy, workspace
from prs3_calibration.core.references import absolute_reference, centre_and_gradient
from prs3_calibration.core.references import describe_references, gauge_held
from prs3_calibration.core.references import EXTERNAL_REGISTRATION_NOTE, HeightReference
from prs3_calibration.core.references import load_references, PointReference
from prs3_calibration.core.references import register_base_frame
from prs3_calibration.service.solve import solve_settings
from prs3_calibration.simulation.as_built import as_built
import pytest
from robots import perturbed, readings_of
from test_extended_calibration import PLAN, readings_of as extended_readings_of, SIMULATED

NOMINAL = KinematicParameters.nominal()
Q_REFERENCE = np.array([[0.25, 0.26, 0.27], [0.23, 0.29, 0.26], [0.28, 0.24, 0.25]])
AS_BUILT = as_built(NOMINAL, np.random.default_rng(1), 1e-4, math.radians(0.05))


def points_of(robot, q=Q_REFERENCE, axes='xyz', std=1e-6):
    """Return exact PointReferences of `robot`'s platform centre at readings q."""
    centre = centre_and_gradient(robot, q)[0]
    return [PointReference(t, **{a: c['xyz'.index(a)] for a in axes}, std=std)
            for t, c in zip(q, centre)]


def test_point_reference_keeps_the_measured_coordinates_with_their_std():
    point = PointReference([0.25, 0.26, 0.27], x=0.001, z=0.39, std={'x': 5e-6, 'z': 2e-6})
    assert point.components == ((0, 0.001, 5e-6), (2, 0.39, 2e-6))
    assert point.y is None
    same_std = PointReference([0.25, 0.26, 0.27], y=-0.002, std=1e-6)
    assert same_std.components == ((1, -0.002, 1e-6),)
    assert HeightReference([0.25, 0.26, 0.27], 0.39, 2e-6).components == ((2, 0.39, 2e-6),)


@pytest.mark.parametrize('kwargs, message', [
    ({'std': 1e-6}, 'at least one of x, y, z'),
    ({'x': 0.1}, 'std: missing'),
    ({'x': 0.1, 'std': 0.0}, r'std must be a finite number > 0 \(m\)'),
    ({'x': math.nan, 'std': 1e-6}, r'point reference x must be a finite number \(m\)'),
    ({'x': 'a', 'std': 1e-6}, 'point reference x must be a finite number'),
    ({'x': 0.1, 'z': 0.3, 'std': {'x': 1e-6}}, 'std.z: missing'),
    ({'x': 0.1, 'std': {'x': 1e-6, 'y': 1e-6}}, r'std.y: that coordinate is not measured'),
    ({'x': 0.1, 'std': {'w': 1e-6}}, "unknown axis 'w'; accepted: x, y, z"),
])
def test_point_reference_refuses_malformed_fields(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PointReference([0.25, 0.26, 0.27], **kwargs)
    with pytest.raises(ValueError, match=r'point reference q must be 3 finite encoder'):
        PointReference([0.25, 0.26], x=0.1, std=1e-6)


def test_load_references_reads_heights_and_points(tmp_path):
    path = tmp_path / 'references.yaml'
    path.write_text('priors:\n  d01: {value: 0.102, std: 1.0e-6}\n  tilt2: {value: 0, std: 1}\n'
                    'heights:\n  - {q: [0.25, 0.26, 0.27], z: 0.39, std: 2.0e-6}\n'
                    'points:\n  - {q: [0.25, 0.26, 0.27], x: 0.001, y: -0.002, z: 0.39, '
                    'std: 2.0e-6}\n'
                    '  - {q: [0.23, 0.29, 0.26], x: 0.004, std: {x: 5.0e-6}}\n')
    priors, references = load_references(path)
    assert priors == {'d01': (0.102, 1e-6), 'tilt2': (0.0, 1.0)}
    height, point, partial = references
    assert isinstance(height, HeightReference) and height.z == 0.39
    assert point.components == ((0, 0.001, 2e-6), (1, -0.002, 2e-6), (2, 0.39, 2e-6))
    assert partial.components == ((0, 0.004, 5e-6),)
    assert describe_references(references) == '1 height and 2 point references'
    assert describe_references(references[1:]) == '2 point references'
    assert describe_references(references[:1]) == '1 height reference'
    settings = solve_settings(reference_file=path)
    assert '1 height and 2 point references' in settings.describe()


@pytest.mark.parametrize('text, message', [
    ('points:\n  - {q: [0.25, 0.26, 0.27], x: 0.1, std: 1e-6}\n  - {x: 0.1, std: 1e-6}\n',
     r'points\[1\]: missing field q'),
    ('points:\n  - {q: [0.25, 0.26, 0.27], x: 0.1, w: 2, std: 1e-6}\n',
     r"points\[0\]: unknown field 'w'; accepted: q, x, y, z, std"),
    ('points:\n  - {q: [0.25, 0.26, 0.27], std: 1e-6}\n', r'points\[0\]: .*at least one'),
    ('points:\n  - {q: [0.25, 0.26, 0.27], z: 0.3, std: {z: -1}}\n',
     r'points\[0\]: point reference std.z must be a finite number > 0'),
    ('points:\n  - [0.25, 0.26, 0.27]\n', r'points\[0\]: expected a mapping'),
    ('points: {q: 1}\n', 'points: expected a list'),
    ('priors:\n  a9_x: {value: 0, std: 1}\n', 'priors.a9_x'),
])
def test_load_references_names_the_file_entry_and_field(tmp_path, text, message):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as raised:
        load_references(path)
    assert str(path) in str(raised.value)


def test_the_platform_centre_is_the_12_parameter_platform_origin():
    true = perturbed(NOMINAL)
    centre = centre_and_gradient(true, Q_REFERENCE)[0]
    position = forward_kinematics(true, Q_REFERENCE).position
    assert np.max(np.abs(centre - position)) <= 1e-14


@pytest.mark.parametrize('robot', [perturbed(NOMINAL), AS_BUILT], ids=['12', 'extended'])
def test_the_centre_gradient_is_exact(robot):
    k = robot.as_vector()
    gradient = centre_and_gradient(robot, Q_REFERENCE)[1]

    def central(step):
        out = np.empty_like(gradient)
        for i in range(k.size):
            dk = np.zeros(k.size)
            dk[i] = step
            plus = centre_and_gradient(robot.model.parameters(k + dk), Q_REFERENCE)[0]
            minus = centre_and_gradient(robot.model.parameters(k - dk), Q_REFERENCE)[0]
            out[:, :, i] = (plus - minus) / (2.0 * step)
        return np.max(np.abs(out - gradient))
    coarse, fine = central(1e-4), central(1e-5)
    assert fine <= 1e-6 * max(1.0, np.max(np.abs(gradient)))
    assert coarse / fine > 50.0      # O(h^2) truncation: the gradient itself is exact


def test_noise_free_point_references_keep_the_12_parameter_recovery_exact():
    true = perturbed(NOMINAL)
    readings = readings_of(true, paper_plan(NOMINAL))
    result = calibrate(readings, NOMINAL, references=points_of(true), noise_std=1e-6)
    assert result.success, result.message
    error = np.abs(result.parameters.as_vector() - true.as_vector())
    assert np.max(error) <= 1e-10, dict(zip(PARAMETER_NAMES, error))
    assert result.reference == 'measured points'
    assert 'z coordinate of 3 of 3 point references' in result.reference_note
    assert result.dof == len(readings) + 9 - 12


def test_points_without_z_do_not_fix_the_height_and_the_result_says_so():
    true = perturbed(NOMINAL)
    result = calibrate(readings_of(true, paper_plan(NOMINAL)), NOMINAL,
                       references=points_of(true, axes='xy'), noise_std=1e-6)
    assert result.reference == 'held'
    assert 'the 3 point references measure no z' in result.reference_note
    assert result.reference_note.endswith(EXTERNAL_REGISTRATION_NOTE)
    without = calibrate(readings_of(true, paper_plan(NOMINAL)), NOMINAL, noise_std=1e-6)
    assert without.reference_note.endswith(EXTERNAL_REGISTRATION_NOTE)
    with pytest.raises(CalibrationError, match=r'references\[0\]: expected a HeightReference'):
        calibrate(readings_of(true, paper_plan(NOMINAL)), NOMINAL, references=[(1, 2)])


def test_z_points_register_the_extended_models_common_height():
    truth = as_built(SIMULATED, np.random.default_rng(11), 1e-4, math.radians(0.05))
    # The truth in the convention's frame with d01 0.5 mm from the nominal start's.
    expected = gauge_representative(truth, reference=NOMINAL.replace(d01=NOMINAL.d0[0] + 5e-4))
    readings = extended_readings_of(truth, PLAN)
    held = calibrate(readings, NOMINAL, model='extended', noise_std=1e-6)
    assert held.reference == 'gauge convention' and 'd01' not in held.free
    assert abs(held.parameters.d0[0] - NOMINAL.d0[0]) == 0.0
    result = calibrate(readings, NOMINAL, model='extended', noise_std=1e-6,
                       references=points_of(expected, axes='z'))
    assert result.success, result.message
    assert 'd01' in result.free and result.reference == 'measured points'
    assert np.max(np.abs(result.parameters.as_vector() - expected.as_vector())) <= 1e-10
    assert EXTERNAL_REGISTRATION_NOTE in result.reference_note


def test_z_points_free_d01_in_the_extended_accuracy_prediction():
    robot = ExtendedParameters.nominal()
    space = workspace(robot, count=20)
    index = EXTENDED_MODEL.parameter_index('d01')
    held = predict_accuracy(PLAN, robot, 1e-6, space=space)
    registered = predict_accuracy(PLAN, robot, 1e-6, space=space,
                                  references=points_of(robot, axes='z'))
    assert held.std_dev[index] == 0.0
    # Free d01 adds the exact gauge direction of the common height; only the z points
    # determine it (without them the condition number is ~1e16).
    assert 0.0 < registered.std_dev[index] < math.inf
    assert registered.condition_number < 1e7


def test_a_fixed_d01_stays_held_and_the_note_says_the_points_do_not_set_the_height():
    points = points_of(AS_BUILT, axes='z')
    assert 'd01' not in gauge_held(EXTENDED_MODEL, (), points)
    assert 'd01' in gauge_held(EXTENDED_MODEL, ('d01',), points)
    kind, note, hold = absolute_reference(EXTENDED_MODEL, ('d01',), {}, points, 1e-3)
    assert kind == 'gauge convention' and not hold
    assert note.endswith('d01 is fixed, so the 3 point references do not set the common height')
    kind, note, _ = absolute_reference(EXTENDED_MODEL, (), {}, points_of(AS_BUILT, axes='xy'),
                                       1e-3)
    assert kind == 'gauge convention' and note.endswith('the 3 point references do not measure z')


def test_points_in_an_external_frame_register_the_base_frame_exactly():
    q = np.vstack([Q_REFERENCE, [[0.24, 0.24, 0.30]]])
    rotation = rotation_about([0.2, -1.0, 0.4], 0.3)
    translation = np.array([1.2, -0.4, 0.05])
    external = centre_and_gradient(AS_BUILT, q)[0] @ rotation.T + translation
    points = [PointReference(t, *c, std=s) for t, c, s in zip(q, external, (1e-6, 2e-6, 1e-6,
                                                                            5e-6))]
    registration = register_base_frame(AS_BUILT, points)
    assert np.allclose(registration.rotation, rotation, rtol=0.0, atol=1e-12)
    assert np.allclose(registration.translation, translation, rtol=0.0, atol=1e-12)
    assert registration.rms_residual <= 1e-12 and registration.points == 4
    # The robot in the external frame predicts the measured points.
    moved = move_base(AS_BUILT, registration.rotation, registration.translation)
    assert np.max(np.abs(centre_and_gradient(moved, q)[0] - external)) <= 1e-12


def test_registration_refuses_partial_too_few_or_collinear_points():
    full = points_of(AS_BUILT)
    with pytest.raises(ValueError, match=r'references\[1\] must be a PointReference with all'):
        register_base_frame(AS_BUILT, [full[0], points_of(AS_BUILT, axes='xy')[1], full[2]])
    with pytest.raises(ValueError, match='at least 3 measured points not on one line, got 2'):
        register_base_frame(AS_BUILT, full[:2])
    line = [PointReference(t, x=0.1 * n, y=0.2 * n, z=0.3, std=1e-6)
            for n, t in enumerate(Q_REFERENCE)]
    with pytest.raises(ValueError, match='the measured points lie on one line'):
        register_base_frame(AS_BUILT, line)
