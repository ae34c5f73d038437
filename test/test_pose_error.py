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
Test the two pose-error figures: commanded pose and prediction at the same readings.

Tolerances: a truth against itself and a rigid motion removed by the alignment leave rounding
of 0.3 m coordinates through Newton solves and an SVD (<= 1e-12 m and rad).
"""

import numpy as np
from prs3_calibration.core.gauge import move_base, move_platform, rotation_about
from prs3_calibration.core.kinematics import assemble, forward_kinematics
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.planning import LOCK_BAND
from prs3_calibration.core.pose_error import pose_error, rigid_alignment
from prs3_calibration.simulation.as_built import as_built
import pytest

NOMINAL = KinematicParameters.nominal()
COUNT = 60
#: An as-built robot: errors beyond the 12 parameters (0.1 mm, 0.05 deg).
AS_BUILT = as_built(NOMINAL, np.random.default_rng(3), 1e-4, np.radians(0.05))
FIGURES = ('rms_position', 'max_position', 'rms_orientation', 'max_orientation',
           'rms_position_aligned', 'rms_orientation_aligned', 'prediction_rms_position',
           'prediction_max_position', 'prediction_rms_orientation',
           'prediction_rms_position_aligned', 'prediction_rms_orientation_aligned')


@pytest.mark.parametrize('truth', [NOMINAL, AS_BUILT], ids=['12-parameter', 'extended'])
def test_truth_against_itself_has_no_error(truth):
    report = pose_error(truth, truth, count=COUNT)
    assert report.poses == report.prediction_poses == report.poses_aligned > COUNT // 2
    for name in FIGURES:
        assert getattr(report, name) <= 1e-12, name
    assert np.allclose(report.alignment_rotation, np.eye(3), rtol=0.0, atol=1e-12)


@pytest.mark.parametrize('platform_moved', [False, True], ids=['base', 'base and platform'])
def test_rigid_motion_of_the_model_frame_is_removed_by_the_aligned_figures(platform_moved):
    rotation = rotation_about([0.3, -0.2, 1.0], 2e-3)
    translation = np.array([1e-3, -2e-3, 5e-4])
    model = move_base(AS_BUILT, rotation, translation)   # the same robot, another base frame
    if platform_moved:       # and another platform frame: the extended model's full gauge
        model = move_platform(model, rotation_about([1.0, 0.5, 0.2], 3e-3), [2e-3, 0.0, -1e-3])
    report = pose_error(model, AS_BUILT, count=COUNT)
    for name in ('prediction_rms_position_aligned', 'prediction_max_position_aligned',
                 'prediction_rms_orientation_aligned', 'rms_position_aligned',
                 'max_position_aligned', 'rms_orientation_aligned'):
        assert getattr(report, name) <= 1e-12, name
    # The alignment is the inverse of the frame's motion; the absolute figures show it all.
    assert np.allclose(report.alignment_rotation, rotation.T, rtol=0.0, atol=1e-12)
    assert np.allclose(report.alignment_translation, -rotation.T @ translation, rtol=0.0,
                       atol=1e-12)
    assert report.prediction_rms_orientation == pytest.approx(2e-3, rel=1e-9)
    assert report.prediction_rms_position > np.linalg.norm(translation)
    assert report.rms_position > 4e-4 and report.rms_orientation > 1e-4


def test_a_wrong_xy_prediction_shows_in_the_prediction_error():
    wrong = NOMINAL.as_vector().copy()
    wrong[0] += 1e-3                                     # alpha, rad: rail 2's azimuth
    model = KinematicParameters.from_vector(wrong)
    report = pose_error(model, NOMINAL, count=COUNT, seed=4)
    # The same readings, FDS of each model: the centroids differ mostly in x and y.
    q = np.random.default_rng(4).uniform(*LOCK_BAND, size=(COUNT, 3))
    q = q[assemble(NOMINAL, q)[1]]
    difference = (forward_kinematics(model, q).joints.mean(axis=1)
                  - forward_kinematics(NOMINAL, q).joints.mean(axis=1))
    horizontal = np.sqrt(np.mean(np.sum(difference[:, :2] ** 2, axis=1)))
    vertical = np.sqrt(np.mean(difference[:, 2] ** 2))
    assert report.prediction_rms_position == pytest.approx(
        np.sqrt(np.mean(np.sum(difference ** 2, axis=1))), rel=1e-9)
    assert horizontal > 20 * vertical and horizontal > 2e-5
    # The commanded figure keeps z and the tilt by construction and hides most of it.
    assert report.rms_position < report.prediction_rms_position / 5


def test_rigid_alignment_recovers_a_known_motion_and_refuses_too_few_points():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(10, 3))
    rotation = rotation_about([1.0, 2.0, -0.5], 0.7)
    translation = np.array([0.1, -0.2, 0.3])
    found, shift = rigid_alignment(source, source @ rotation.T + translation)
    assert np.allclose(found, rotation, rtol=0.0, atol=1e-12)
    assert np.allclose(shift, translation, rtol=0.0, atol=1e-12)
    with pytest.raises(ValueError, match='at least 3 points'):
        rigid_alignment(source[:2], source[:2])
    with pytest.raises(ValueError, match=r'paired \(N, 3\) points'):
        rigid_alignment(source, source[:5])
