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
The gauge of the extended model: 15 exact invariances of singular readings, and a convention.

Singular readings (and every encoder-only observation) are unchanged by 6 rigid motions of the
base frame, 6 of the platform frame (only the joint triangle's side lengths enter the closure)
and 3 slides of a rail point a_i along its rail compensated by d0_i (docs/design.md section 8).
The convention fixes them with frames defined by the mechanism, holding 15 parameters:

- base z axis normal to the revolute axes of branches 1 and 2 (tilt1 = tilt2 = 0), x axis in
  the vertical plane of rail 1 (theta1 = 0);
- each rail point a_i at height 0 (a1_z = a2_z = a3_z = 0), the origin on rail 1 (a1_x = a1_y
  = 0) at distance d01 below its encoder zero, d01 held at the reference's value (a homing
  value, or the initial guess of a calibration);
- platform frame in the joints' plane (p1_z = p2_z = p3_z = 0), joint 1 on its x axis
  (p1_y = 0) at the reference's p1_x, joint 2 at the reference's p2_y.

The 21 other parameters are identifiable from a rich plan. :func:`gauge_representative` maps
any extended robot to its gauge-equivalent robot that satisfies the convention.
"""

import math

import numpy as np
from prs3_calibration.core.extended_model import EXTENDED_MODEL, ExtendedParameters

#: The 15 parameters the convention holds, in the order of the list above.
GAUGE_HELD = ('tilt1', 'tilt2', 'theta1', 'a1_x', 'a1_y', 'a1_z', 'a2_z', 'a3_z', 'd01',
              'p1_x', 'p1_y', 'p1_z', 'p2_y', 'p2_z', 'p3_z')
#: Held parameters whose conventional value is 0 (the others come from a reference robot).
GAUGE_ZERO = ('tilt1', 'tilt2', 'theta1', 'a1_x', 'a1_y', 'a1_z', 'a2_z', 'a3_z', 'p1_y',
              'p1_z', 'p2_z', 'p3_z')
_EZ = np.array([0.0, 0.0, 1.0])


def _fields(params):
    """Return (rail (3, 3), axis w (3, 3), a (3, 3), d0 (3,), p (3, 3)) of `params`."""
    geometry = EXTENDED_MODEL.geometry_map(params.as_vector())
    th, tilt, yaw = params.theta, params.tilt, params.yaw
    h = np.stack([np.cos(th), np.sin(th), np.zeros(3)], axis=1)
    t = np.stack([-np.sin(th), np.cos(th), np.zeros(3)], axis=1)
    axis = (np.cos(tilt)[:, None] * (np.cos(yaw)[:, None] * t + np.sin(yaw)[:, None] * h)
            + np.sin(tilt)[:, None] * _EZ)
    return geometry['rail'], axis, params.a, params.d0, params.p


def _build(params, rail, axis, a, d0, p):
    """Return ExtendedParameters with the given rails, axes, rail points, offsets, joints."""
    theta = np.arctan2(rail[:, 1], rail[:, 0])
    gamma = np.arcsin(np.clip(rail[:, 2], -1.0, 1.0))
    h = np.stack([np.cos(theta), np.sin(theta), np.zeros(3)], axis=1)
    t = np.stack([-np.sin(theta), np.cos(theta), np.zeros(3)], axis=1)
    tilt = np.arcsin(np.clip(axis[:, 2], -1.0, 1.0))
    yaw = np.arctan2(np.sum(axis * h, axis=1), np.sum(axis * t, axis=1))
    # Keep azimuths continuous with the input (no jump of 2 pi for a small rotation).
    theta = params.theta + np.angle(np.exp(1j * (theta - params.theta)))
    return ExtendedParameters(a, theta, gamma, tilt, yaw, params.l, d0, p)


def move_base(params, rotation, translation):
    """Return the same robot described in a base frame moved by (rotation, translation)."""
    rail, axis, a, d0, p = _fields(params)
    rotation = np.asarray(rotation, dtype=float)
    return _build(params, rail @ rotation.T, axis @ rotation.T,
                  a @ rotation.T + np.asarray(translation, dtype=float), d0, p)


def move_platform(params, rotation, translation):
    """Return the same robot with its platform frame moved by (rotation, translation)."""
    rail, axis, a, d0, p = _fields(params)
    p = p @ np.asarray(rotation, dtype=float).T + np.asarray(translation, dtype=float)
    return _build(params, rail, axis, a, d0, p)


def slide_rail_point(params, branch, distance):
    """Return the same robot with a_branch moved `distance` (m) along its rail, d0 compensated."""
    rail, axis, a, d0, p = _fields(params)
    a, d0 = a.copy(), d0.copy()
    a[branch] += distance * rail[branch]
    d0[branch] -= distance
    return _build(params, rail, axis, a, d0, p)


def rotation_about(axis, angle):
    """Return the rotation matrix (3, 3) of `angle` (rad) about the unit vector `axis`."""
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def _rotation_onto(source, target):
    """Return the smallest rotation (3, 3) taking unit vector `source` onto `target`."""
    axis = np.cross(source, target)
    sine, cosine = np.linalg.norm(axis), float(source @ target)
    if sine < 1e-300:
        return np.eye(3)
    return rotation_about(axis, math.atan2(sine, cosine))


def _rails_to_height_zero(rail, a, d0, branches):
    """Slide each rail point a_i (i in branches) along its rail to height 0, d0 compensated."""
    a, d0 = a.copy(), d0.copy()
    for i in branches:
        distance = -a[i, 2] / rail[i, 2]
        a[i] += distance * rail[i]
        d0[i] -= distance
    return a, d0


def gauge_representative(params, reference=None):
    """
    Return the gauge-equivalent robot of `params` that satisfies the convention (see module).

    `params` a 12-parameter or extended robot; `reference` the robot whose d01, p1_x and p2_y
    the convention holds (default: the nominal robot). Gauge-equivalent inputs give the same
    result (to rounding); every singular reading and FDS joint triangle side is unchanged.
    Raises ValueError when a rail is horizontal (gamma = 0: no rail point at height 0) or the
    reference's p2_y cannot be met by the joint triangle.
    """
    params = EXTENDED_MODEL.embed(params)
    reference = ExtendedParameters.nominal() if reference is None else EXTENDED_MODEL.embed(
        reference)
    rail, axis, a, d0, p = _fields(params)
    if np.any(np.abs(rail[:, 2]) < 1e-9):
        raise ValueError('gauge: a rail is horizontal (gamma = 0), its point at height 0 is '
                         'undefined')
    # Base rotation: z normal to axes 1 and 2 (pointing up), then rail 1 at azimuth 0.
    normal = np.cross(axis[0], axis[1])
    normal = normal / np.linalg.norm(normal) * (1.0 if normal[2] > 0.0 else -1.0)
    tilt = _rotation_onto(normal, _EZ)
    rail1 = tilt @ rail[0]
    rotation = rotation_about(_EZ, -math.atan2(rail1[1], rail1[0])) @ tilt
    rail, axis, a = rail @ rotation.T, axis @ rotation.T, a @ rotation.T
    # Rail points at height 0; origin on rail 1; d01 at the reference's value.
    a, d0 = _rails_to_height_zero(rail, a, d0, range(3))
    a = a - a[0]
    shift = float(reference.d0[0] - d0[0])
    a = a + shift * rail[0]
    a[0], d0[0] = 0.0, reference.d0[0]
    a, d0 = _rails_to_height_zero(rail, a, d0, (1, 2))
    return _build(params, rail, axis, a, d0, _platform_representative(p, reference.p))


def _platform_representative(p, reference_p):
    """Return the joint triangle with sides of `p` placed by the convention (see module)."""
    side01 = np.linalg.norm(p[1] - p[0])
    side12 = np.linalg.norm(p[2] - p[1])
    side20 = np.linalg.norm(p[0] - p[2])
    p1_x, p2_y = reference_p[0, 0], reference_p[1, 1]
    if abs(p2_y) > side01:
        raise ValueError(f'gauge: the reference p2_y = {p2_y!r} m exceeds the joint triangle '
                         f'side |p2 - p1| = {side01!r} m')
    sign_x = 1.0 if reference_p[1, 0] >= reference_p[0, 0] else -1.0
    first = np.array([p1_x, 0.0, 0.0])
    second = np.array([p1_x + sign_x * math.sqrt(side01 ** 2 - p2_y ** 2), p2_y, 0.0])
    # Third joint: on the side of edge 1-2 that keeps the triangle's turning sense about the
    # platform z axis (a rigid motion, not a mirror image, of the input's platform frame).
    edge = (second - first) / side01
    along = (side20 ** 2 - side12 ** 2 + side01 ** 2) / (2.0 * side01)
    across = math.sqrt(max(side20 ** 2 - along ** 2, 0.0))
    turning = np.cross(p[1] - p[0], p[2] - p[0]) @ _EZ
    normal_in_plane = np.cross(_EZ, edge) * (1.0 if turning >= 0.0 else -1.0)
    return np.stack([first, second, first + along * edge + across * normal_in_plane])


def gauge_directions(params, step=1e-6):
    """
    Return the 15 gauge directions (15, 36) at `params` (unit-free tangents, not normalised).

    Rows: base rotations about x, y, z, base translations x, y, z, platform rotations, platform
    translations, then the three rail slides; central differences of the exact invariances
    (each an explicit map of the parameters, no solve), accurate to ~step^2.
    """
    params = EXTENDED_MODEL.embed(params)
    moves = []
    for axis in np.eye(3):
        moves.append(lambda s, axis=axis: move_base(params, rotation_about(axis, s), np.zeros(3)))
    for axis in np.eye(3):
        moves.append(lambda s, axis=axis: move_base(params, np.eye(3), s * axis))
    for axis in np.eye(3):
        moves.append(lambda s, axis=axis: move_platform(params, rotation_about(axis, s),
                                                        np.zeros(3)))
    for axis in np.eye(3):
        moves.append(lambda s, axis=axis: move_platform(params, np.eye(3), s * axis))
    for branch in range(3):
        moves.append(lambda s, branch=branch: slide_rail_point(params, branch, s))
    return np.array([(move(step).as_vector() - move(-step).as_vector()) / (2.0 * step)
                     for move in moves])


def held_indices(model=EXTENDED_MODEL):
    """Return the vector indices of the gauge-held parameters of `model` (none for '12')."""
    if model is not EXTENDED_MODEL:
        return np.zeros(0, dtype=int)
    return np.array([EXTENDED_MODEL.parameter_index(n) for n in GAUGE_HELD])


def gauge_held_names(model):
    """Return the names of the gauge-held parameters of `model` (empty for '12')."""
    return GAUGE_HELD if model is EXTENDED_MODEL else ()
