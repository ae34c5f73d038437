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
The extended 36-parameter model of a robot as built (docs/design.md section 8).

Per branch i (SI units): the rail line through a_i (3) with azimuth theta_i and inclination
gamma_i, h_i = (cos theta_i, sin theta_i, 0), t_i = (-sin theta_i, cos theta_i, 0),
r_i = cos gamma_i h_i + sin gamma_i z; the slider at b_i = a_i + (d0_i + q_i) r_i; the revolute
axis w_i = cos tilt_i (cos yaw_i t_i + sin yaw_i h_i) + sin tilt_i z; e1_i = unit(-h_i minus
its component along w_i), e2_i = w_i x e1_i; the spherical joint
S_i = b_i + l_i (cos lam_i e1_i + sin lam_i e2_i); the platform joint p_i (3, platform frame).
With a = 0, tilt = yaw = 0, theta = (0, alpha, beta) and p_i = r_p h_i it is the 12-parameter
model.
"""

import math

import numpy as np
from prs3_calibration.core.model import KinematicParameters, with_metadata, YAML_METADATA_KEYS
from prs3_calibration.core.models import cross, EZ, KinematicModel, leg_angle_upper_bound
from prs3_calibration.core.models import unit
from prs3_calibration.core.yaml_files import read_yaml, write_yaml

#: Per-branch fields in vector order, with their sizes.
BRANCH_FIELDS = (('a', 3), ('theta', 1), ('gamma', 1), ('tilt', 1), ('yaw', 1), ('l', 1),
                 ('d0', 1), ('p', 3))
_BRANCH_SIZE = 12
_AXES = ('x', 'y', 'z')
_BRANCH_ANGLES = ('theta', 'gamma', 'tilt', 'yaw')


def _branch_names(i):
    names = []
    for field, size in BRANCH_FIELDS:
        if size == 3:
            names += [f'{field}{i}_{axis}' for axis in _AXES]
        else:
            names.append(f'{field}{i}')
    return names


#: The 36 parameter names in vector order, grouped by branch (1, 2, 3).
EXTENDED_PARAMETER_NAMES = tuple(n for i in (1, 2, 3) for n in _branch_names(i))
#: The extended model's angles (rad); the other parameters are lengths (m).
EXTENDED_ANGLE_PARAMETERS = frozenset(f'{f}{i}' for i in (1, 2, 3) for f in _BRANCH_ANGLES)


def _split(vector):
    """Return per-branch views {field: (..., 3) or (..., 3, 3)} of vectors (..., 36)."""
    branches = vector.reshape(vector.shape[:-1] + (3, _BRANCH_SIZE))
    out, column = {}, 0
    for field, size in BRANCH_FIELDS:
        out[field] = (branches[..., column:column + 3] if size == 3
                      else branches[..., column])
        column += size
    return out


class ExtendedModel(KinematicModel):
    """The 36-parameter model: rails, revolute axes and platform joints as built."""

    name = 'extended'
    parameter_names = EXTENDED_PARAMETER_NAMES
    angle_names = EXTENDED_ANGLE_PARAMETERS

    def geometry_map(self, vector):
        """Return the per-branch geometry (see GEOMETRY_FIELDS) of vectors (..., 36)."""
        k = _split(np.asarray(vector))
        ct, st = np.cos(k['theta']), np.sin(k['theta'])
        zero = np.zeros_like(ct)
        h = np.stack([ct, st, zero], axis=-1)
        t = np.stack([-st, ct, zero], axis=-1)
        cg, sg = np.cos(k['gamma']), np.sin(k['gamma'])
        rail = cg[..., None] * h + sg[..., None] * EZ
        c_tilt, s_tilt = np.cos(k['tilt']), np.sin(k['tilt'])
        c_yaw, s_yaw = np.cos(k['yaw']), np.sin(k['yaw'])
        axis = (c_tilt[..., None] * (c_yaw[..., None] * t + s_yaw[..., None] * h)
                + s_tilt[..., None] * EZ)
        # -h minus its component along the axis: the leg's zero direction on the joint circle.
        e1 = unit(-h + np.sum(h * axis, axis=-1, keepdims=True) * axis)
        e2 = cross(axis, e1)
        return {'origin': k['a'], 'rail': rail, 'e1': e1, 'e2': e2, 'leg_length': k['l'],
                'd0': k['d0'], 'platform': k['p'],
                'lam_upper': leg_angle_upper_bound(rail, e1, e2)}

    def describe(self, vector):
        """Return azimuth (3,), radial (3, 3), gamma (3,) and the level-start radius (3,)."""
        k = _split(np.asarray(vector, dtype=float))
        th = k['theta']
        radial = np.stack([np.cos(th), np.sin(th), np.zeros(3)], axis=1)
        p = k['p']
        start_radius = np.linalg.norm((p - p.mean(axis=0))[:, :2], axis=1)
        return {'azimuth': th.copy(), 'radial': radial, 'gamma': k['gamma'].copy(),
                'start_radius': start_radius}

    def parameters(self, vector):
        """Return ExtendedParameters for a vector (36,)."""
        return ExtendedParameters.from_vector(vector)

    def embed(self, params):
        """Return `params` as ExtendedParameters (a 12-parameter set is the special case)."""
        if isinstance(params, ExtendedParameters):
            return params
        if isinstance(params, KinematicParameters):
            return ExtendedParameters.from_12(params)
        raise ValueError(f'cannot embed {type(params).__name__} in the extended model')


#: The extended model (docs/design.md section 8).
EXTENDED_MODEL = ExtendedModel()


def _number(where, value):
    if isinstance(value, bool):
        raise ValueError(f'{where} must be a number, got {value!r}')
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{where} must be a number, got {value!r}') from None
    if not math.isfinite(value):
        raise ValueError(f'{where} must be finite, got {value!r}')
    return value


def _point(where, value):
    try:
        items = list(value)
    except TypeError:
        raise ValueError(f'{where} must be a list of 3 numbers (m), got {value!r}') from None
    if len(items) != 3:
        raise ValueError(f'{where} must have exactly 3 entries (x, y, z), got {len(items)}')
    return [_number(f'{where}[{n}]', v) for n, v in enumerate(items)]


class ExtendedParameters:
    """
    The 36 parameters of the extended model (radians, metres), immutable.

    Per branch i = 0, 1, 2 (named 1, 2, 3): `a` (3, 3) a point of each rail line, `theta`,
    `gamma` rail azimuth and inclination, `tilt`, `yaw` the revolute axis' deviations, `l` leg
    lengths (> 0), `d0` encoder offsets, `p` (3, 3) platform joints in the platform frame.
    Ranges: 0 <= gamma < pi/2, |tilt| < pi/2, |yaw| < pi/2, platform joints distinct.
    Equality holds within EQUALITY_TOLERANCE entry by entry (not up to gauge: see
    core.gauge for gauge-equivalent robots).
    """

    EQUALITY_TOLERANCE = 1e-12
    __slots__ = ('_vector',)
    __hash__ = None

    def __init__(self, a, theta, gamma, tilt, yaw, l, d0, p):  # noqa: E741 (leg length)
        fields = {'a': a, 'theta': theta, 'gamma': gamma, 'tilt': tilt, 'yaw': yaw, 'l': l,
                  'd0': d0, 'p': p}
        branches = [{} for _ in range(3)]
        for name, values in fields.items():
            try:
                items = list(values)
            except TypeError:
                raise ValueError(f'{name} must list 3 branches, got {values!r}') from None
            if len(items) != 3:
                raise ValueError(f'{name} must list 3 branches, got {len(items)}')
            for i, item in enumerate(items):
                branches[i][name] = item
        vector = np.concatenate([self._branch_vector(i, b) for i, b in enumerate(branches)])
        vector.setflags(write=False)
        object.__setattr__(self, '_vector', vector)
        p = self.p
        for i, j in ((0, 1), (1, 2), (2, 0)):
            if not np.linalg.norm(p[i] - p[j]) > 0.0:
                raise ValueError(f'platform joints p{i + 1} and p{j + 1} coincide')

    @staticmethod
    def _branch_vector(i, branch):
        where = f'branch {i + 1}'
        values = []
        for field, size in BRANCH_FIELDS:
            if field not in branch:
                raise ValueError(f'{where}: missing {field}')
            if size == 3:
                values += _point(f'{where}: {field}', branch[field])
            else:
                values.append(_number(f'{where}: {field}', branch[field]))
        k = dict(zip([f for f, _ in BRANCH_FIELDS], [None] * len(BRANCH_FIELDS)))
        k.update({'gamma': values[4], 'tilt': values[5], 'yaw': values[6], 'l': values[7]})
        if not k['l'] > 0.0:
            raise ValueError(f'{where}: l must be > 0 m, got {k["l"]!r}')
        if not 0.0 <= k['gamma'] < math.pi / 2:
            raise ValueError(f'{where}: gamma must be in [0, pi/2) rad, got {k["gamma"]!r}')
        for name in ('tilt', 'yaw'):
            if not abs(k[name]) < math.pi / 2:
                raise ValueError(f'{where}: {name} must be in (-pi/2, pi/2) rad, got '
                                 f'{k[name]!r}')
        return np.array(values)

    def __setattr__(self, name, value):
        raise AttributeError('ExtendedParameters is immutable')

    @property
    def model(self):
        """Return the extended model."""
        return EXTENDED_MODEL

    def _field(self, name):
        return _split(self._vector)[name].copy()

    a = property(lambda self: self._field('a'), doc='Rail points a_i (m), shape (3, 3).')
    theta = property(lambda self: self._field('theta'), doc='Rail azimuths (rad), (3,).')
    gamma = property(lambda self: self._field('gamma'), doc='Rail inclinations (rad), (3,).')
    tilt = property(lambda self: self._field('tilt'), doc='Revolute axis tilts (rad), (3,).')
    yaw = property(lambda self: self._field('yaw'), doc='Revolute axis yaws (rad), (3,).')
    l = property(lambda self: self._field('l'), doc='Leg lengths (m), (3,).')  # noqa: E741
    d0 = property(lambda self: self._field('d0'), doc='Encoder offsets (m), (3,).')
    p = property(lambda self: self._field('p'), doc='Platform joints (m), shape (3, 3).')

    # -- conversions ------------------------------------------------------------------------
    def as_vector(self):
        """Return the parameters as a new array (36,) in EXTENDED_PARAMETER_NAMES order."""
        return self._vector.copy()

    @classmethod
    def from_vector(cls, vector):
        """Build parameters from a length-36 sequence in EXTENDED_PARAMETER_NAMES order."""
        v = np.asarray(vector, dtype=float)
        if v.shape != (36,):
            raise ValueError(f'extended parameter vector must have shape (36,), got {v.shape}')
        k = _split(v)
        return cls(**k)

    @classmethod
    def from_12(cls, params):
        """Return the 12-parameter robot `params` as the special case of the extended model."""
        th = params.azimuths
        radial = np.stack([np.cos(th), np.sin(th), np.zeros(3)], axis=1)
        return cls(np.zeros((3, 3)), th, params.gamma, np.zeros(3), np.zeros(3), params.l,
                   params.d0, params.r_p * radial)

    @classmethod
    def nominal(cls):
        """Return the nominal robot (docs/design.md section 6) in the extended model."""
        return cls.from_12(KinematicParameters.nominal())

    def replace(self, **changes):
        """Return a copy with the named parameters (EXTENDED_PARAMETER_NAMES) changed."""
        v = self.as_vector()
        for name, value in changes.items():
            v[EXTENDED_MODEL.parameter_index(name)] = value
        return self.from_vector(v)

    def as_dict(self):
        """Return a plain dict in the YAML layout: model: extended, branches: [3 mappings]."""
        k = _split(self._vector)
        branches = []
        for i in range(3):
            branches.append({field: ([float(x) for x in k[field][i]] if size == 3
                                     else float(k[field][i])) for field, size in BRANCH_FIELDS})
        return {'model': 'extended', 'branches': branches}

    @classmethod
    def from_dict(cls, data, source='parameters'):
        """
        Build parameters from a mapping in the YAML layout; `source` names it in errors.

        A mapping without `model` (or with model '12') is a 12-parameter set and loads as the
        special case; any other model name is refused.
        """
        if not isinstance(data, dict):
            raise ValueError(
                f'{source}: expected a mapping of parameters, got {type(data).__name__}')
        model = str(data.get('model', '12'))
        if model == '12':
            rest = {k: v for k, v in data.items() if k != 'model'}
            return cls.from_12(KinematicParameters.from_dict(rest, source))
        if model != 'extended':
            raise ValueError(f"{source}: unknown model {model!r}; accepted: '12', 'extended'")
        unknown = sorted(set(data) - {'model', 'branches'} - YAML_METADATA_KEYS)
        if unknown:
            raise ValueError(f'{source}: unknown key(s) {", ".join(map(str, unknown))}; '
                             f'accepted: model, branches, '
                             f'{", ".join(sorted(YAML_METADATA_KEYS))}')
        branches = data.get('branches')
        if not isinstance(branches, list) or len(branches) != 3:
            raise ValueError(f'{source}: branches must be a list of 3 mappings, one per branch')
        fields = {field: [] for field, _ in BRANCH_FIELDS}
        for i, branch in enumerate(branches):
            if not isinstance(branch, dict):
                raise ValueError(f'{source}: branch {i + 1}: expected a mapping of '
                                 f'{", ".join(fields)}')
            extra = sorted(set(branch) - set(fields))
            if extra:
                raise ValueError(f'{source}: branch {i + 1}: unknown key(s) '
                                 f'{", ".join(map(str, extra))}; accepted: {", ".join(fields)}')
            missing = [f for f in fields if f not in branch]
            if missing:
                raise ValueError(f'{source}: branch {i + 1}: missing {", ".join(missing)}')
            for field in fields:
                fields[field].append(branch[field])
        try:
            return cls(**fields)
        except ValueError as error:
            raise ValueError(f'{source}: {error}') from None

    @classmethod
    def from_yaml(cls, path):
        """Load parameters from a YAML file (radians, metres); a 12-parameter file is accepted."""
        return cls.from_dict(read_yaml(path, 'parameter'), source=str(path))

    def to_yaml(self, path, extra=None):
        """Write the parameters (and optional metadata `extra`, see YAML_METADATA_KEYS)."""
        write_yaml(path, '# 3-PRS kinematic parameters, extended model (radians, metres)\n',
                   with_metadata(self.as_dict(), extra))

    def approximate_12(self):
        """
        Return the nearest 12-parameter robot, as a start for iterative solvers only.

        Azimuths relative to branch 1, the mean platform-joint radius about the joints'
        centroid, the rail offsets a_i . r_i folded into d0. Not a calibration result.
        """
        k = _split(self._vector)
        geometry = EXTENDED_MODEL.geometry_map(self._vector)
        along = np.sum(k['a'] * geometry['rail'], axis=-1)
        relative = np.mod(k['theta'] - k['theta'][0], 2.0 * math.pi)
        p = k['p']
        radius = float(np.mean(np.linalg.norm((p - p.mean(axis=0))[:, :2], axis=1)))
        return KinematicParameters(relative[1], relative[2], radius, k['l'], k['gamma'],
                                   k['d0'] + along)

    # -- comparison and display -------------------------------------------------------------
    def isclose(self, other, atol=EQUALITY_TOLERANCE):
        """Return True when every entry differs from `other`'s by at most `atol` (m, rad)."""
        return bool(np.all(np.abs(self._vector - other._vector) <= atol))

    def __eq__(self, other):
        if not isinstance(other, ExtendedParameters):
            return NotImplemented
        return self.isclose(other)

    def __repr__(self):
        deg = 180.0 / math.pi
        k = _split(self._vector)
        parts = []
        for i in range(3):
            parts.append(
                f'branch {i + 1}: a=({", ".join(f"{1e3 * v:.4f}" for v in k["a"][i])}) mm, '
                f'theta={deg * k["theta"][i]:.5f}, gamma={deg * k["gamma"][i]:.5f}, '
                f'tilt={deg * k["tilt"][i]:.5f}, yaw={deg * k["yaw"][i]:.5f} deg, '
                f'l={1e3 * k["l"][i]:.4f}, d0={1e3 * k["d0"][i]:.4f} mm, '
                f'p=({", ".join(f"{1e3 * v:.4f}" for v in k["p"][i])}) mm')
        return 'ExtendedParameters(' + '; '.join(parts) + ')'


def load_parameters(path):
    """
    Load a parameter YAML file of either model: KinematicParameters or ExtendedParameters.

    A file without a `model` key (or model: '12') is a 12-parameter file; model: extended an
    extended one; any other model name is refused naming the accepted ones.
    """
    data = read_yaml(path, 'parameter')
    if isinstance(data, dict) and str(data.get('model', '12')) != '12':
        return ExtendedParameters.from_dict(data, source=str(path))
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if k != 'model'}
    return KinematicParameters.from_dict(data, source=str(path))
