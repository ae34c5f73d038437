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
Test KinematicParameters: vector order, validation, YAML round trip, equality and display.

The expected values are the specification (docs/design.md sections 2 and 6), never values the code
computes.
"""

import math
from pathlib import Path

import numpy as np
from prs3_calibration import KinematicParameters, PARAMETER_NAMES
import pytest

ROOT = Path(__file__).resolve().parents[1]
DEG = math.pi / 180.0
# A robot with every parameter different, so that a swapped field cannot go unnoticed.
ASYMMETRIC_VECTOR = np.array([
    118 * DEG, 241 * DEG, 0.101,
    0.298, 0.302, 0.300,
    29.5 * DEG, 30.5 * DEG, 30.2 * DEG,
    0.099, 0.101, 0.1,
])


def asymmetric():
    """Return the asymmetric test robot (radians, metres)."""
    v = ASYMMETRIC_VECTOR
    return KinematicParameters(v[0], v[1], v[2], v[3:6], v[6:9], v[9:12])


def test_vector_order_is_the_design_order():
    assert PARAMETER_NAMES == ('alpha', 'beta', 'r_p', 'l1', 'l2', 'l3', 'gamma1', 'gamma2',
                               'gamma3', 'd01', 'd02', 'd03')
    p = asymmetric()
    v = p.as_vector()
    assert v.shape == (12,)
    assert np.array_equal(v, ASYMMETRIC_VECTOR)
    assert (p.alpha, p.beta, p.r_p) == tuple(ASYMMETRIC_VECTOR[:3])
    assert np.array_equal(p.l, ASYMMETRIC_VECTOR[3:6])
    assert np.array_equal(p.gamma, ASYMMETRIC_VECTOR[6:9])
    assert np.array_equal(p.d0, ASYMMETRIC_VECTOR[9:12])
    assert np.array_equal(p.azimuths, [0.0, 118 * DEG, 241 * DEG])


def test_from_vector_inverts_as_vector_exactly():
    p = KinematicParameters.from_vector(ASYMMETRIC_VECTOR)
    assert np.array_equal(p.as_vector(), ASYMMETRIC_VECTOR)
    assert np.array_equal(KinematicParameters.from_vector(list(ASYMMETRIC_VECTOR)).as_vector(),
                          ASYMMETRIC_VECTOR)


@pytest.mark.parametrize('shape', [(11,), (13,), (3, 4), ()])
def test_from_vector_rejects_a_wrong_shape(shape):
    with pytest.raises(ValueError, match=r'shape \(12,\)'):
        KinematicParameters.from_vector(np.full(shape, 0.1))


def test_nominal_is_the_design_robot():
    p = KinematicParameters.nominal()
    expected = [120 * DEG, 240 * DEG, 0.10, 0.30, 0.30, 0.30, 30 * DEG, 30 * DEG, 30 * DEG,
                0.10, 0.10, 0.10]
    assert np.allclose(p.as_vector(), expected, rtol=0.0, atol=1e-15)


def test_the_nominal_config_file_is_the_nominal_robot():
    assert KinematicParameters.from_yaml(ROOT / 'config' / 'nominal_robot.yaml') == \
        KinematicParameters.nominal()


def test_views_are_read_only_and_as_vector_is_a_copy():
    p = asymmetric()
    v = p.as_vector()
    v[0] = 1.0
    assert p.alpha == ASYMMETRIC_VECTOR[0]
    for view in (p.l, p.gamma, p.d0):
        with pytest.raises(ValueError):
            view[0] = 1.0
    with pytest.raises(AttributeError):
        p.r_p = 0.2
    assert np.array_equal(p.as_vector(), ASYMMETRIC_VECTOR)


def test_replace_changes_only_the_named_parameters():
    p = asymmetric()
    q = p.replace(r_p=0.2, gamma2=0.6, d03=0.05)
    expected = ASYMMETRIC_VECTOR.copy()
    expected[[2, 7, 11]] = (0.2, 0.6, 0.05)
    assert np.array_equal(q.as_vector(), expected)
    assert np.array_equal(p.as_vector(), ASYMMETRIC_VECTOR)  # the original is untouched


def test_replace_rejects_unknown_names_and_invalid_values():
    with pytest.raises(ValueError, match='radius'):
        KinematicParameters.nominal().replace(radius=0.1)
    with pytest.raises(ValueError, match='l2'):
        KinematicParameters.nominal().replace(l2=-0.3)


# (field changed, bad value, text the message must contain)
INVALID = [
    ('alpha', math.nan, 'alpha'),
    ('alpha', math.inf, 'alpha'),
    ('alpha', 'wide', 'alpha'),
    ('alpha', 0.0, 'alpha'),
    ('alpha', 250 * DEG, 'alpha'),          # beyond beta
    ('beta', 2 * math.pi, 'beta'),
    ('beta', 100 * DEG, 'beta'),            # below alpha
    ('r_p', 0.0, 'r_p'),
    ('r_p', -0.1, 'r_p'),
    ('r_p', math.nan, 'r_p'),
    ('l', (0.3, 0.3), 'l'),
    ('l', (0.3, 0.3, 0.3, 0.3), 'l'),
    ('l', 0.3, 'l'),
    ('l', (0.3, -0.3, 0.3), 'l2'),
    ('l', (0.3, 0.3, 0.0), 'l3'),
    ('l', (math.nan, 0.3, 0.3), 'l[0]'),
    ('gamma', (30 * DEG, 30 * DEG, 90 * DEG), 'gamma3'),
    ('gamma', (-1 * DEG, 30 * DEG, 30 * DEG), 'gamma1'),
    ('gamma', (30 * DEG, 30 * DEG), 'gamma'),
    ('d0', (0.1, math.inf, 0.1), 'd0[1]'),
    ('d0', (0.1, 'x', 0.1), 'd0[1]'),
    ('d0', None, 'd0'),
]


@pytest.mark.parametrize('field, value, named', INVALID)
def test_construction_validates_and_names_the_field(field, value, named):
    fields = {'alpha': 120 * DEG, 'beta': 240 * DEG, 'r_p': 0.1, 'l': (0.3,) * 3,
              'gamma': (30 * DEG,) * 3, 'd0': (0.1,) * 3}
    fields[field] = value
    with pytest.raises(ValueError) as error:
        KinematicParameters(**fields)
    assert named in str(error.value)


def test_yaml_round_trip_is_exact(tmp_path):
    path = tmp_path / 'robot.yaml'
    p = asymmetric()
    p.to_yaml(path)
    back = KinematicParameters.from_yaml(path)
    assert np.array_equal(back.as_vector(), p.as_vector())


def test_yaml_metadata_is_written_and_ignored_on_reading(tmp_path):
    path = tmp_path / 'calibrated.yaml'
    p = asymmetric()
    p.to_yaml(path, extra={'std_dev': [1e-6] * 12, 'description': 'test robot'})
    assert 'test robot' in path.read_text()
    assert np.array_equal(KinematicParameters.from_yaml(path).as_vector(), p.as_vector())
    with pytest.raises(ValueError, match='colour'):
        p.to_yaml(tmp_path / 'other.yaml', extra={'colour': 'red'})


@pytest.mark.parametrize('text, named', [
    ('alpha: 2.0\nbeta: 4.0\nr_p: 0.1\nl: [0.3, 0.3, 0.3]\ngamma: [0.5, 0.5, 0.5]\n', 'd0'),
    ('alpha: 2.0\nbeta: 4.0\nr_p: 0.1\nl: [0.3, 0.3, 0.3]\ngamma: [0.5, 0.5, 0.5]\n'
     'd0: [0.1, 0.1, 0.1]\nradius: 3\n', 'radius'),
    ('alpha: 2.0\nbeta: 4.0\nr_p: -0.1\nl: [0.3, 0.3, 0.3]\ngamma: [0.5, 0.5, 0.5]\n'
     'd0: [0.1, 0.1, 0.1]\n', 'r_p'),
    ('alpha: 2.0\nbeta: 4.0\nr_p: 0.1\nl: [0.3, 0.3]\ngamma: [0.5, 0.5, 0.5]\n'
     'd0: [0.1, 0.1, 0.1]\n', 'l'),
    ('- 1\n- 2\n', 'mapping'),
    ('alpha: [unclosed\n', 'YAML'),
])
def test_from_yaml_rejects_bad_files_naming_the_problem(tmp_path, text, named):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ValueError) as error:
        KinematicParameters.from_yaml(path)
    assert named in str(error.value)
    assert str(path) in str(error.value)


def test_from_yaml_of_a_missing_file_raises_value_error(tmp_path):
    with pytest.raises(ValueError, match='cannot read'):
        KinematicParameters.from_yaml(tmp_path / 'absent.yaml')


def test_equality_has_a_tolerance_of_1e_12():
    p = asymmetric()
    tolerance = KinematicParameters.EQUALITY_TOLERANCE
    assert tolerance == 1e-12
    for index in range(12):
        inside, outside = ASYMMETRIC_VECTOR.copy(), ASYMMETRIC_VECTOR.copy()
        inside[index] += 0.5 * tolerance
        outside[index] += 2.0 * tolerance
        assert KinematicParameters.from_vector(inside) == p
        assert KinematicParameters.from_vector(outside) != p
    assert p != KinematicParameters.nominal()
    assert (p == 'robot') is False
    with pytest.raises(TypeError):
        hash(p)  # tolerance equality cannot be hashed consistently


def test_isclose_takes_an_absolute_tolerance():
    p = asymmetric()
    q = KinematicParameters.from_vector(ASYMMETRIC_VECTOR + 1e-6)
    assert q.isclose(p, atol=2e-6)
    assert not q.isclose(p, atol=5e-7)
    assert not q.isclose(p)  # default: EQUALITY_TOLERANCE


def test_repr_is_in_degrees_and_millimetres():
    text = repr(asymmetric())
    for expected in ('118.00000 deg', '241.00000 deg', '101.0000 mm', '298.0000', '302.0000',
                     '29.50000', '30.50000', '30.20000', '99.0000'):
        assert expected in text, (expected, text)
    assert text.startswith('KinematicParameters(')
