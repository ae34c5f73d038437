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
Pose error of a kinematic model against the robot it describes (docs/design.md sections 4, 8).

Two figures over one working-space set (random encoder readings at which the true robot
assembles), for parameters of either model on a truth of either model:

- commanded: the controller commands q = IDS(model, target) for the true robot's pose at the
  set's readings, the robot reaches FDS(truth, q); error of the platform frame's position and
  rotation (aligned: base and platform frames registered, see PoseError);
- prediction: the model's FDS against the truth's at the same encoder readings; the platform
  centre is the centroid of the three spherical-joint centres (x, y and z) and the orientation
  that of the joint triangle, both independent of how a model places its platform frame.

Each is given absolute (in the base frame the parameters state) and gauge-aligned, with the
model's base frame first moved by a best-fitting rigid motion (Kabsch). Encoder-only readings
cannot see that 6-dof motion (the extended model's gauge); the aligned figures remove exactly
it, the absolute ones show it. The aligned position of the prediction uses the rigid motion
that best fits the predicted centroids onto the truth's (the figure planning.predict_accuracy
predicts as `position_rms_aligned`); the aligned orientations and the aligned commanded pose use
the rigid motion that best fits all predicted joint centres onto the truth's (the
registration): the centroids move mostly vertically over the working space and leave the
rotation about the vertical weakly determined, the joint triangles do not.
"""

from dataclasses import dataclass

import numpy as np
from prs3_calibration.core.kinematics import assemble, euler_tilt, forward_kinematics
from prs3_calibration.core.kinematics import inverse_kinematics_masked, platform_pose
from prs3_calibration.core.planning import LOCK_BAND
from prs3_calibration.core.threads import one_blas_thread
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class PoseError:
    """
    Pose errors of a model against the true robot over a working-space set (m, rad).

    Commanded pose (IDS of the model, FDS of the truth), platform-frame position and rotation:
    `rms_position`, `max_position` (m), `rms_orientation`, `max_orientation` (rad, norm of the
    rotation vector); `*_relative` with the common vertical offset `vertical_offset` (m, mean z
    error) removed; `poses` the poses compared. `*_aligned` (`rms_position_aligned`,
    `max_position_aligned`, `rms_orientation_aligned`, `max_orientation_aligned`,
    `poses_aligned`): the same with the frames registered, each target's joints expressed in
    the model's base frame through the registration below and the model's platform frame
    placed on them.

    Prediction at the same encoder readings, FDS(model, q) against FDS(truth, q), of the
    spherical joints' centroid (full x, y, z) and the joint triangle's orientation:
    `prediction_rms_position`, `prediction_max_position` (m), `prediction_rms_orientation`,
    `prediction_max_orientation` (rad); `prediction_*_aligned` after the alignment (see the
    module: centroids for the position, joint centres for the orientation);
    `prediction_poses` the readings both models assemble at.

    `alignment_rotation` (3, 3) and `alignment_translation` (3,) m: the registration, the rigid
    motion x_truth = R x_model + t that best fits the model's predicted joint centres onto the
    truth's.
    """

    rms_position: float
    max_position: float
    rms_orientation: float
    max_orientation: float
    rms_position_relative: float
    max_position_relative: float
    vertical_offset: float
    poses: int
    rms_position_aligned: float
    max_position_aligned: float
    rms_orientation_aligned: float
    max_orientation_aligned: float
    poses_aligned: int
    prediction_rms_position: float
    prediction_max_position: float
    prediction_rms_orientation: float
    prediction_max_orientation: float
    prediction_rms_position_aligned: float
    prediction_max_position_aligned: float
    prediction_rms_orientation_aligned: float
    prediction_max_orientation_aligned: float
    prediction_poses: int
    alignment_rotation: np.ndarray
    alignment_translation: np.ndarray


def rigid_alignment(source, target):
    """
    Return (R (3, 3), t (3,) m), the rigid motion minimising sum |target - (R source + t)|^2.

    `source`, `target` (N, 3) m, paired rows, N >= 3 not collinear (Kabsch, scipy's
    Rotation.align_vectors on the centred points). Raises ValueError for fewer than 3 points.
    """
    source, target = np.asarray(source, dtype=float), np.asarray(target, dtype=float)
    if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3:
        raise ValueError(f'rigid alignment needs paired (N, 3) points, got {source.shape} and '
                         f'{target.shape}')
    if len(source) < 3:
        raise ValueError(f'rigid alignment needs at least 3 points, got {len(source)}')
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    rotation = Rotation.align_vectors(target - target_mean, source - source_mean)[0].as_matrix()
    return rotation, target_mean - rotation @ source_mean


def joint_triangle_frame(joints):
    """Return the frame (..., 3, 3) (columns x, y, z) of joint triangles (..., 3, 3) (rows)."""
    x = joints[..., 1, :] - joints[..., 0, :]
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.cross(x, joints[..., 2, :] - joints[..., 0, :])
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def rotation_angle(rotation):
    """Return the rotation angles (...,) rad (rotation-vector norms) of matrices (..., 3, 3)."""
    rotation = np.asarray(rotation, dtype=float)
    flat = Rotation.from_matrix(rotation.reshape(-1, 3, 3)).as_rotvec()
    return np.linalg.norm(flat, axis=-1).reshape(rotation.shape[:-2])


def _rms_max(values):
    return float(np.sqrt(np.mean(values ** 2))), float(values.max())


def _commanded(model, truth, target, registration=None):
    """
    Return (position errors (n, 3) m, rotation angles (n,) rad) of commanded poses.

    The model's IDS gives the command for each target pose, the truth's FDS the pose reached;
    poses either side cannot serve are left out. Without `registration` the target is the
    truth's platform-frame pose as it stands. With `registration` (R, t) the target joints are
    expressed in the model's base frame, x_model = R^T (x_truth - t), and the target is the
    model's own platform frame placed on them: both frames registered, so a model that differs
    from the truth only by its (unobservable) base and platform frames commands exactly.
    """
    if registration is None:
        position, orientation = target.position, target.rotation
    else:
        rotation, translation = registration
        position, orientation = platform_pose(model, (target.joints - translation) @ rotation)
    psi, theta = euler_tilt(orientation)
    command, _, reason = inverse_kinematics_masked(model, position[:, 2], psi, theta)
    reached = reason == ''
    lam, moved = assemble(truth, command[reached])
    if not np.any(moved):
        return np.zeros((0, 3)), np.zeros(0)
    actual = forward_kinematics(truth, command[reached][moved], lam0=lam[moved])
    goal_position = target.position[reached][moved]
    goal_rotation = target.rotation[reached][moved]
    angles = rotation_angle(actual.rotation @ np.swapaxes(goal_rotation, -1, -2))
    return actual.position - goal_position, angles


def _centroid_error(predicted_joints, true_joints, rotation, translation):
    """Return the centroid errors (n,) m of predicted joints (n, 3, 3) moved by (R, t)."""
    moved = predicted_joints.mean(axis=1) @ rotation.T + translation
    return np.linalg.norm(moved - true_joints.mean(axis=1), axis=1)


def _triangle_angle(predicted_joints, true_joints, rotation):
    """Return the joint triangles' rotation angles (n,) rad after rotating the prediction."""
    moved = rotation @ joint_triangle_frame(predicted_joints)
    return rotation_angle(moved @ np.swapaxes(joint_triangle_frame(true_joints), -1, -2))


@one_blas_thread
def pose_error(model, truth, count=300, band=LOCK_BAND, seed=0):
    """
    Return the :class:`PoseError` of the parameters `model` on the robot `truth`.

    Either may be 12-parameter or extended parameters. The working-space set: `count` random
    encoder triples (m) uniform in `band`, seeded by `seed`, kept where the truth assembles in
    the working mode. Raises ValueError when no pose of the set is served by both.
    """
    rng = np.random.default_rng(seed)
    triples = rng.uniform(band[0], band[1], size=(count, 3))
    lam, ok = assemble(truth, triples)
    if not np.any(ok):
        raise ValueError('the true robot assembles at no reading of the working-space set')
    q = triples[ok]
    target = forward_kinematics(truth, q, lam0=lam[ok])
    model_lam, both = assemble(model, q)
    if np.count_nonzero(both) < 3:
        raise ValueError(f'the model assembles at {np.count_nonzero(both)} readings of the '
                         'working-space set; at least 3 are needed')
    predicted = forward_kinematics(model, q[both], lam0=model_lam[both])
    true_joints = target.joints[both]
    centroid_fit = rigid_alignment(predicted.joints.mean(axis=1), true_joints.mean(axis=1))
    rotation, translation = rigid_alignment(predicted.joints.reshape(-1, 3),
                                            true_joints.reshape(-1, 3))
    predicted_position = _centroid_error(predicted.joints, true_joints, np.eye(3), np.zeros(3))
    aligned_position = _centroid_error(predicted.joints, true_joints, *centroid_fit)
    predicted_angle = _triangle_angle(predicted.joints, true_joints, np.eye(3))
    aligned_angle = _triangle_angle(predicted.joints, true_joints, rotation)
    error, angle = _commanded(model, truth, target)
    if not len(error):
        raise ValueError('no pose of the working-space set is reachable by both models')
    error_aligned, angle_aligned = _commanded(model, truth, target, (rotation, translation))
    offset = float(error[:, 2].mean())
    relative = error - [0.0, 0.0, offset]
    norm = np.linalg.norm(error, axis=1)
    norm_relative = np.linalg.norm(relative, axis=1)
    norm_aligned = np.linalg.norm(error_aligned, axis=1)
    nan = (float('nan'), float('nan'))
    aligned = (_rms_max(norm_aligned) + _rms_max(angle_aligned) if len(norm_aligned)
               else nan + nan)
    return PoseError(
        *_rms_max(norm), *_rms_max(angle), *_rms_max(norm_relative), offset, len(norm),
        *aligned, len(norm_aligned),
        *_rms_max(predicted_position), *_rms_max(predicted_angle),
        *_rms_max(aligned_position), *_rms_max(aligned_angle), int(np.count_nonzero(both)),
        rotation, translation)
