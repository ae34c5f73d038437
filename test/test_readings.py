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

"""Tests of the vocabulary of a release: Reading, the locked joints, encoder triples."""

import numpy as np
from prs3_calibration.core.readings import checked_release, full_readings, LOCKED_JOINTS
from prs3_calibration.core.readings import Reading
import pytest


@pytest.mark.parametrize('released, q, message', [
    (3, [0.2, 0.2, 0.2], 'must be 0, 1 or 2'),
    (True, [0.2, 0.2, 0.2], 'must be an integer'),
    (1.0, [0.2, 0.2, 0.2], 'must be an integer'),
    (0, [0.2, np.nan, 0.2], 'must be finite'),
    (0, [0.2, 0.2], 'must have 3 entries'),
    (0, 'abc', 'must be 3 numbers'),
])
def test_reading_validation(released, q, message):
    with pytest.raises(ValueError, match=message):
        Reading(released, q)


def test_reading_round_trip_and_views():
    reading = Reading(1, [0.25, 0.31, 0.27])
    assert reading.value == 0.31
    assert reading.q_locked.tolist() == [0.25, 0.27]
    assert Reading.from_dict(reading.to_dict()) == reading
    assert Reading(1, [0.25, 0.31, 0.2700001]) != reading


def test_full_readings_place_each_reading_on_its_joint():
    released = np.array([0, 1, 2])
    q_locked = np.array([[0.21, 0.22], [0.23, 0.24], [0.25, 0.26]])
    q = full_readings(released, q_locked, np.array([0.31, 0.32, 0.33]))
    assert q.tolist() == [[0.31, 0.21, 0.22], [0.23, 0.32, 0.24], [0.25, 0.26, 0.33]]
    for row, joint in zip(q, released):
        assert row[list(LOCKED_JOINTS[joint])].tolist() == q_locked[joint].tolist()
        assert Reading(int(joint), row).q_locked.tolist() == q_locked[joint].tolist()


@pytest.mark.parametrize('released, q_locked, message', [
    (3, [0.2, 0.2], 'must be 0, 1 or 2'),
    (0.0, [0.2, 0.2], 'must be an integer'),
    ([[0]], [0.2, 0.2], '1-D sequence'),
    (0, [0.2], r'shape \(1, 2\)'),
    (0, [0.2, np.inf], 'must be finite'),
    (0, ['a', 'b'], 'must be numbers'),
])
def test_checked_release_names_the_fault(released, q_locked, message):
    with pytest.raises(ValueError, match=message):
        checked_release(released, q_locked)


def test_checked_release_returns_a_batch():
    released, q_locked = checked_release([2, 0], [[0.2, 0.3], [0.25, 0.26]])
    assert released.tolist() == [2, 0] and q_locked.shape == (2, 2)
