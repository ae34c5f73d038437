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
Absolute references of a calibration: measured platform points (docs/design.md 4.1 and 8).

Singular readings see the mechanism only up to what no encoder can measure: the common height
(a common d0 shift) of the 12-parameter model, the whole 6-dof base frame of the extended
model. A point reference is the platform centre's x, y and / or z (m), each with its std,
measured at given encoder readings q; a height reference is its z-only special case. The
platform centre is the centre of the circle through the three spherical-joint centres: the
platform frame's origin in the 12-parameter model, a point defined by the mechanism (not by
the platform frame's gauge) in the extended model.

Frame: the coordinates are in the robot's base frame as its model defines it from the
mechanism (12-parameter: rails through a common point at the origin, rail 1 at azimuth 0;
extended: the gauge convention of core.gauge, rail points at height 0, origin on rail 1).
In that frame a z coordinate registers what the readings leave open, the common height (the
d0 gauge, d01 in the extended model), and x, y add observations of the mechanism. Points
measured in an external frame (a laser tracker's) need the registration of that frame first
(:func:`register_base_frame`, from >= 3 such points after the calibration); without it,
absolute accuracy in an external frame is not established, and the result says so.

Residual rows go through the FDS of the model being fitted, with exact gradients: the implicit
function theorem on the closure at the assembled pose gives dlam/dk, then a complex step
through the model's analytic geometry map, the joint formula and the circle centre.
"""

from dataclasses import dataclass
import math

import numpy as np
from prs3_calibration.core.extended_model import EXTENDED_MODEL
from prs3_calibration.core.gauge import gauge_held_names
from prs3_calibration.core.kinematics import closure_parameter_jacobian, forward_kinematics
from prs3_calibration.core.kinematics import loop_terms
from prs3_calibration.core.model import TWELVE_PARAMETER_MODEL
from prs3_calibration.core.model_lookup import model_of_vector
from prs3_calibration.core.models import COMPLEX_STEP, cross
from prs3_calibration.core.yaml_files import read_yaml
from scipy.spatial.transform import Rotation

#: Coordinate names of a point reference, in axis order.
AXES = ('x', 'y', 'z')
#: Prior standard deviation (m) below which a prior on a d0 counts as a homing reference.
HOMING_PRIOR_STD = 1e-5
#: The sentence every result without a point reference that ties the frame carries.
EXTERNAL_REGISTRATION_NOTE = ('absolute accuracy in an external frame needs an external '
                              'registration (measured platform points)')
#: What fixes the frames of an extended-model calibration without a z point reference.
GAUGE_NOTE = ('extended model: the base and platform frames are those of the gauge convention '
              '(d01 held at its homing prior, else at its initial value); absolute accuracy '
              'in an external frame needs an external registration (measured platform '
              'points), which encoder-only readings cannot give')
D0_NAMES = ('d01', 'd02', 'd03')


def _coordinate(what, value):
    """Return a finite coordinate (m) or None; raise ValueError naming `what` and the range."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f'{what} must be a finite number (m), got {value!r}')
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{what} must be a finite number (m), got {value!r}') from None
    if not math.isfinite(number):
        raise ValueError(f'{what} must be a finite number (m), got {value!r}')
    return number


def _positive_std(what, value):
    number = _coordinate(what, value)
    if number is None or not number > 0.0:
        raise ValueError(f'{what} must be a finite number > 0 (m), got {value!r}')
    return number


def _readings(what, q):
    try:
        q = np.array(q, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{what} q must be 3 finite encoder readings (m), got {q!r}') from None
    if q.shape != (3,) or not np.all(np.isfinite(q)):
        raise ValueError(f'{what} q must be 3 finite encoder readings (m), got {q.tolist()!r}')
    q.setflags(write=False)
    return q


@dataclass(frozen=True)
class HeightReference:
    """
    An absolute observation: platform-centre height `z` (m) measured at readings `q` (m).

    `std` is the measurement's standard deviation (m), > 0. The z-only case of
    :class:`PointReference` (see the module for the point and the frame).
    """

    q: np.ndarray
    z: float
    std: float

    def __post_init__(self):
        object.__setattr__(self, 'q', _readings('height reference', self.q))
        object.__setattr__(self, 'z', _coordinate('height reference z', self.z))
        if self.z is None:
            raise ValueError('height reference z must be a finite number (m), got None')
        object.__setattr__(self, 'std', _positive_std('height reference std', self.std))

    @property
    def components(self):
        """Return ((axis index, value m, std m),): the measured coordinates."""
        return ((2, self.z, self.std),)


@dataclass(frozen=True)
class PointReference:
    """
    An absolute observation: platform-centre coordinates measured at encoder readings `q` (m).

    `x`, `y`, `z` (m) the measured coordinates, None where not measured (at least one given);
    `std` (m, > 0) one number for every measured coordinate, or a mapping {axis: std} with an
    entry for each measured axis and none for the others. See the module for the point and the
    frame the coordinates are in.
    """

    q: np.ndarray
    x: float = None
    y: float = None
    z: float = None
    std: object = None

    def __post_init__(self):
        object.__setattr__(self, 'q', _readings('point reference', self.q))
        values = {}
        for axis in AXES:
            value = _coordinate(f'point reference {axis}', getattr(self, axis))
            object.__setattr__(self, axis, value)
            if value is not None:
                values[axis] = value
        if not values:
            raise ValueError('point reference: give at least one of x, y, z (m)')
        std = self.std
        if isinstance(std, dict):
            unknown = sorted(set(map(str, std)) - set(AXES))
            if unknown:
                raise ValueError(f'point reference std: unknown axis {unknown[0]!r}; accepted: '
                                 'x, y, z')
            extra = sorted(set(std) - set(values))
            if extra:
                raise ValueError(f'point reference std.{extra[0]}: that coordinate is not '
                                 f'measured (measured: {", ".join(values)})')
            stds = {}
            for axis in values:
                if axis not in std:
                    raise ValueError(f'point reference std.{axis}: missing; give a std > 0 (m) '
                                     'for each measured coordinate')
                stds[axis] = _positive_std(f'point reference std.{axis}', std[axis])
        else:
            if std is None:
                raise ValueError('point reference std: missing; give a number > 0 (m) or '
                                 '{axis: std} for each measured coordinate')
            common = _positive_std('point reference std', std)
            stds = {axis: common for axis in values}
        object.__setattr__(self, 'std', stds)

    @property
    def components(self):
        """Return ((axis index, value m, std m), ...) of the measured coordinates."""
        return tuple((AXES.index(axis), self.__dict__[axis], std)
                     for axis, std in self.std.items())


def platform_centre(joints):
    """
    Return the centre (..., 3) m of the circle through three joint centres (..., 3, 3) rows.

    c + ((|a|^2 b - |b|^2 a) x (a x b)) / (2 |a x b|^2) with a, b the sides from the third
    joint c: dot and cross products only, so it is exact under a complex step.
    """
    c = joints[..., 2, :]
    a = joints[..., 0, :] - c
    b = joints[..., 1, :] - c
    normal = cross(a, b)
    aa = np.sum(a * a, axis=-1, keepdims=True)
    bb = np.sum(b * b, axis=-1, keepdims=True)
    nn = np.sum(normal * normal, axis=-1, keepdims=True)
    return c + cross(aa * b - bb * a, normal) / (2.0 * nn)


def centre_and_gradient(params, q):
    """
    Return the platform centre (n, 3) m at readings q (n, 3) m and its gradient (n, 3, P).

    The gradient is with respect to the model's parameter vector (m per m or rad), at fixed
    encoder readings, exact to rounding: dlam/dk = -(df/dlam)^-1 df/dk at the assembled pose
    (implicit function theorem), then one complex step per parameter through the geometry
    map, the joint formula and :func:`platform_centre`. Raises NoAssemblyError where the loop
    cannot close.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    assembly = forward_kinematics(params, q)
    terms = loop_terms(params, assembly.lam, q)
    leg_rate = -np.linalg.solve(terms.jac_lam, closure_parameter_jacobian(params, terms))
    model = params.model
    geometry = model.geometry_map(params.as_vector() + 1j * COMPLEX_STEP * np.eye(model.size))
    lam = assembly.lam[:, None, :] + 1j * COMPLEX_STEP * np.swapaxes(leg_rate, 1, 2)
    slide = q[:, None, :] + geometry['d0']                                 # (n, P, 3)
    circle = geometry['leg_length'][..., None] * (np.cos(lam)[..., None] * geometry['e1']
                                                  + np.sin(lam)[..., None] * geometry['e2'])
    joints = geometry['origin'] + slide[..., None] * geometry['rail'] + circle
    gradient = np.swapaxes(platform_centre(joints).imag / COMPLEX_STEP, 1, 2)
    return platform_centre(assembly.joints), gradient


def reference_rows(k, references):
    """
    Return the weighted residuals (m,) and Jacobian (m, P) of the references at k (P,).

    One row per measured coordinate: (predicted - measured) / std, predicted by the FDS of the
    model whose vectors have k's length.
    """
    k = np.asarray(k, dtype=float)
    references = list(references)
    if not references:
        return np.zeros(0), np.zeros((0, k.size))
    params = model_of_vector(k).parameters(k)
    centre, gradient = centre_and_gradient(params, np.array([r.q for r in references]))
    rows, jacs = [], []
    for n, reference in enumerate(references):
        for axis, value, std in reference.components:
            rows.append((centre[n, axis] - value) / std)
            jacs.append(gradient[n, axis] / std)
    return np.array(rows), np.array(jacs)


def reference_row_count(references):
    """Return the number of residual rows (measured coordinates) of `references`."""
    return sum(len(r.components) for r in references)


def describe_references(references):
    """Return e.g. '3 height and 2 point references' ('no references' for none)."""
    heights = sum(isinstance(r, HeightReference) for r in references)
    points = len(references) - heights
    parts = [f'{count} {kind}' for count, kind in ((heights, 'height'), (points, 'point'))
             if count]
    if not parts:
        return 'no references'
    return ' and '.join(parts) + (' reference' if len(references) == 1 else ' references')


def _measures_height(references):
    return [r for r in references if any(axis == 2 for axis, _, _ in r.components)]


def gauge_held(model, fixed, references):
    """
    Return the gauge parameters of `model` a calibration holds with these references.

    The extended model's gauge (core.gauge) is held, except d01 when a reference measures z
    (and d01 is not in `fixed`): that height registers the common height the convention would
    otherwise hold at its initial value.
    """
    held = gauge_held_names(model)
    if held and _measures_height(references) and 'd01' not in fixed:
        held = tuple(name for name in held if name != 'd01')
    return held


def absolute_reference(model, fixed, priors, references, height_prior_std):
    """
    Return (kind, note, hold the common height?) for calibrate()'s inputs.

    `kind` is 'measured points', 'prior', 'held', 'none' or 'gauge convention' (see
    CalibrationResult); `note` what that leaves uncertain, ending with
    EXTERNAL_REGISTRATION_NOTE whenever no point reference ties the frame to an external one.
    """
    heights = _measures_height(references)
    counted = describe_references(references)
    frame = ('x, y and orientation of the base frame are those the mechanism defines, as the '
             'points are expressed in it: ' + EXTERNAL_REGISTRATION_NOTE)
    if gauge_held_names(model):
        if heights and 'd01' in fixed:
            return 'gauge convention', (GAUGE_NOTE + f'; d01 is fixed, so the {counted} do not '
                                        'set the common height'), False
        if heights:
            return ('measured points', f'extended model: the common height (d01) set by the z '
                    f'coordinate of {len(heights)} of {counted}, to their stated std, in the '
                    f'base frame of the gauge convention; {frame}', False)
        extra = f'; the {counted} do not measure z' if references else ''
        return 'gauge convention', GAUGE_NOTE + extra, False
    if heights:
        return ('measured points', f'absolute height set by the z coordinate of '
                f'{len(heights)} of {counted}, to their stated std; {frame}', False)
    aside = (f' (the {counted} measure no z and do not fix the height)' if references
             else '')
    homing = [f'{name} ({std:.3g} m)' for name, (_, std) in priors.items()
              if name in D0_NAMES and std <= HOMING_PRIOR_STD]
    if homing:
        return ('prior', f'absolute height set by the homing prior on {", ".join(homing)}'
                f'{aside}; {EXTERNAL_REGISTRATION_NOTE}', False)
    held = [name for name in D0_NAMES if name in fixed]
    if held:
        return ('held', f'absolute height held by {", ".join(held)} fixed at the initial '
                'value, which no measurement established: it is known only as well as the '
                f'initial parameters are{aside}; {EXTERNAL_REGISTRATION_NOTE}', False)
    if height_prior_std is not None:
        return ('held', "absolute height known only to the initial parameters' tolerance "
                f'({height_prior_std * 1e3:.3g} mm): the common d0 is held at its initial '
                f'value and that tolerance is added to the covariance{aside}; '
                f'{EXTERNAL_REGISTRATION_NOTE}', True)
    return ('none', 'absolute height not fixed: the common d0 shift is only weakly determined '
            f'by the readings{aside}; {EXTERNAL_REGISTRATION_NOTE}', False)


def _known_parameter(name):
    """Raise ValueError unless `name` is a parameter of the 12-parameter or extended model."""
    for model in (TWELVE_PARAMETER_MODEL, EXTENDED_MODEL):
        if name in model.parameter_names:
            return
    raise ValueError(f'unknown parameter {name!r}; accepted: the names of the 12-parameter '
                     f'model ({", ".join(TWELVE_PARAMETER_MODEL.parameter_names)}) or of the '
                     'extended model (e.g. a1_x, theta2, tilt3, p1_y)')


def _point_entry(entry):
    """Return the PointReference of one `points:` entry; raise ValueError naming the field."""
    if not isinstance(entry, dict):
        raise ValueError('expected a mapping {q, x, y, z, std} (any of x, y, z)')
    unknown = sorted(set(map(str, entry)) - {'q', 'x', 'y', 'z', 'std'})
    if unknown:
        raise ValueError(f'unknown field {unknown[0]!r}; accepted: q, x, y, z, std')
    if 'q' not in entry:
        raise ValueError('missing field q (3 encoder readings, m)')
    return PointReference(entry['q'], entry.get('x'), entry.get('y'), entry.get('z'),
                          entry.get('std'))


def load_references(path):
    """
    Load absolute references from YAML; return (priors dict, list of references).

    Layout (m, rad)::

        priors:                      # e.g. a homing reference for d01
          d01: {value: 0.102, std: 1.0e-6}
        heights:                     # platform-centre heights measured at encoder triples
          - {q: [0.25, 0.26, 0.27], z: 0.392, std: 2.0e-6}
        points:                      # platform-centre coordinates, any of x, y, z
          - {q: [0.25, 0.26, 0.27], x: 0.001, y: -0.002, z: 0.392, std: 2.0e-6}
          - {q: [0.23, 0.29, 0.26], x: 0.004, z: 0.385, std: {x: 5.0e-6, z: 2.0e-6}}

    The list holds a :class:`HeightReference` per `heights` entry, then a
    :class:`PointReference` per `points` entry. Raises ValueError naming the file, the entry
    index and the field.
    """
    data = read_yaml(path, 'reference')
    data = {} if data is None else data
    if not isinstance(data, dict) or set(data) - {'priors', 'heights', 'points'}:
        raise ValueError(f'{path}: expected a mapping with keys "priors", "heights" and / or '
                         '"points"')
    priors = {}
    for name, entry in (data.get('priors') or {}).items():
        try:
            _known_parameter(name)
            priors[name] = (float(entry['value']), float(entry['std']))
        except (TypeError, KeyError, ValueError) as error:
            raise ValueError(f'{path}: priors.{name}: expected {{value, std}} for a known '
                             f'parameter ({error})') from None
        if not priors[name][1] > 0.0:
            raise ValueError(f'{path}: priors.{name}.std must be > 0')
    references = []
    for key, build in (('heights', lambda e: HeightReference(e['q'], e['z'], e['std'])),
                       ('points', _point_entry)):
        entries = data.get(key) or []
        if not isinstance(entries, list):
            raise ValueError(f'{path}: {key}: expected a list of entries')
        for n, entry in enumerate(entries):
            try:
                references.append(build(entry))
            except (TypeError, KeyError, ValueError) as error:
                expected = ' expected {q, z, std}' if key == 'heights' else ''
                raise ValueError(f'{path}: {key}[{n}]:{expected} ({error})' if expected
                                 else f'{path}: {key}[{n}]: {error}') from None
    return priors, references


@dataclass(frozen=True)
class BaseRegistration:
    """
    The rigid motion from the robot's base frame to an external frame, fitted to points.

    x_external = `rotation` (3, 3) x_base + `translation` (3,) m; `rms_residual` (m) the RMS
    distance between the registered platform centres and the measured points; `points` how
    many points were used.
    """

    rotation: np.ndarray
    translation: np.ndarray
    rms_residual: float
    points: int


def register_base_frame(params, references, collinear_tolerance=1e-6):
    """
    Return the :class:`BaseRegistration` of `params` onto points measured in an external frame.

    `references`: PointReferences with all of x, y, z (m) in the external frame (a tracker's),
    at least 3 of them not collinear. The model's platform centres at the references' readings
    are fitted onto them by the rigid motion minimising the weighted squared distances
    (weights 1 / mean of the point's three variances; Kabsch, scipy's align_vectors). With the
    extended model, `core.gauge.move_base(params, rotation, translation)` is then the robot in
    the external frame. Raises ValueError naming the entry that lacks a coordinate, or when the
    points are too few or collinear (spread across their line below `collinear_tolerance` m).
    """
    references = list(references)
    for n, reference in enumerate(references):
        axes = [axis for axis, _, _ in getattr(reference, 'components', ())]
        if not isinstance(reference, PointReference) or sorted(axes) != [0, 1, 2]:
            raise ValueError(f'registration: references[{n}] must be a PointReference with all '
                             'of x, y, z (m) measured in the external frame')
    if len(references) < 3:
        raise ValueError(f'registration: needs at least 3 measured points not on one line, got '
                         f'{len(references)}')
    measured = np.array([[reference.x, reference.y, reference.z] for reference in references])
    weights = np.array([1.0 / np.mean(np.square(list(r.std.values()))) for r in references])
    centre = centre_and_gradient(params, np.array([r.q for r in references]))[0]
    spread = np.linalg.svd(measured - measured.mean(axis=0), compute_uv=False)
    if spread[1] / math.sqrt(len(references)) < collinear_tolerance:
        raise ValueError('registration: the measured points lie on one line (spread across it '
                         f'{spread[1] / math.sqrt(len(references)):.3g} m < '
                         f'{collinear_tolerance:g} m); measure a point off that line')
    weight = weights / weights.sum()
    source_mean, target_mean = weight @ centre, weight @ measured
    rotation = Rotation.align_vectors(measured - target_mean, centre - source_mean,
                                      weights=weights)[0].as_matrix()
    translation = target_mean - rotation @ source_mean
    residual = np.linalg.norm(centre @ rotation.T + translation - measured, axis=1)
    return BaseRegistration(rotation, translation, float(np.sqrt(np.mean(residual ** 2))),
                            len(references))
