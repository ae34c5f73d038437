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

"""The 12 kinematic parameters of a 3-PRS robot: vector order, validation and YAML I/O."""

import math

import numpy as np
from prs3_calibration.core.models import EZ, KinematicModel, leg_angle_upper_bound
from prs3_calibration.core.yaml_files import read_yaml, write_yaml

#: Parameter names in the order used everywhere (vectors, YAML, messages).
PARAMETER_NAMES = (
    'alpha', 'beta', 'r_p',
    'l1', 'l2', 'l3',
    'gamma1', 'gamma2', 'gamma3',
    'd01', 'd02', 'd03',
)
#: Which parameters are angles (radians); the others are lengths (metres).
ANGLE_PARAMETERS = frozenset({'alpha', 'beta', 'gamma1', 'gamma2', 'gamma3'})
#: Keys a parameter YAML file may hold besides the parameters (written by the calibrator).
YAML_METADATA_KEYS = frozenset({'std_dev', 'calibration', 'description'})
_YAML_PARAMETER_KEYS = ('alpha', 'beta', 'r_p', 'l', 'gamma', 'd0')


def with_metadata(data, extra):
    """Return parameter YAML `data` with the metadata `extra` added, or raise naming a bad key."""
    for key, value in (extra or {}).items():
        if key not in YAML_METADATA_KEYS:
            raise ValueError(f'unknown metadata key {key!r}; accepted: '
                             f'{", ".join(sorted(YAML_METADATA_KEYS))}')
        data[key] = value
    return data


def parameter_index(name):
    """Return the vector index of parameter `name` (one of PARAMETER_NAMES)."""
    try:
        return PARAMETER_NAMES.index(name)
    except ValueError:
        raise ValueError(
            f'unknown parameter {name!r}; accepted: {", ".join(PARAMETER_NAMES)}') from None


def _checked_finite(name, value):
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return value


def _checked_triple(name, values):
    try:
        items = list(values)
    except TypeError:
        raise ValueError(f'{name} must be a list of 3 numbers, got {values!r}') from None
    if len(items) != 3:
        raise ValueError(f'{name} must have exactly 3 entries, got {len(items)}')
    return tuple(_checked_finite(f'{name}[{i}]', v) for i, v in enumerate(items))


class KinematicParameters:
    """
    Kinematic parameters of a 3-PRS robot (radians, metres).

    alpha, beta: azimuths of branches 1 and 2 (branch 0 is at azimuth 0), 0 < alpha < beta <
    2 pi. A branch is one P-R-S chain; its leg is the link of length l from the revolute to the
    spherical joint.
    r_p: platform radius (> 0). l: leg lengths (> 0). gamma: rail inclinations from the
    horizontal, 0 <= gamma < pi / 2. d0: encoder offsets, so the revolute joint of branch i sits at
    distance d_i = q_i + d0_i along its rail. Instances are immutable. Equality (``==``) holds
    when every entry agrees within EQUALITY_TOLERANCE; use :meth:`isclose` to choose another.
    """

    EQUALITY_TOLERANCE = 1e-12
    __slots__ = ('_vector',)
    __hash__ = None  # equality with a tolerance cannot be hashed consistently

    def __init__(self, alpha, beta, r_p, l, gamma, d0):  # noqa: E741 (the paper's symbol)
        alpha = _checked_finite('alpha', alpha)
        beta = _checked_finite('beta', beta)
        r_p = _checked_finite('r_p', r_p)
        l, gamma = _checked_triple('l', l), _checked_triple('gamma', gamma)
        d0 = _checked_triple('d0', d0)
        if not 0.0 < alpha < beta < 2.0 * math.pi:
            raise ValueError(
                f'need 0 < alpha < beta < 2 pi rad, got alpha={alpha!r}, beta={beta!r}')
        if r_p <= 0.0:
            raise ValueError(f'r_p must be > 0 m, got {r_p!r}')
        for i in range(3):
            if l[i] <= 0.0:
                raise ValueError(f'l{i + 1} must be > 0 m, got {l[i]!r}')
            if not 0.0 <= gamma[i] < math.pi / 2:
                raise ValueError(f'gamma{i + 1} must be in [0, pi/2) rad, got {gamma[i]!r}')
        vector = np.array((alpha, beta, r_p) + l + gamma + d0, dtype=float)
        vector.setflags(write=False)
        object.__setattr__(self, '_vector', vector)

    def __setattr__(self, name, value):
        raise AttributeError('KinematicParameters is immutable')

    @property
    def model(self):
        """Return the kinematic model these parameters belong to (the 12-parameter model)."""
        return TWELVE_PARAMETER_MODEL

    def approximate_12(self):
        """Return these parameters (the nearest 12-parameter robot of a 12-parameter robot)."""
        return self

    # -- views ------------------------------------------------------------------------------
    @property
    def alpha(self):
        """Azimuth of branch 1 (rad)."""
        return float(self._vector[0])

    @property
    def beta(self):
        """Azimuth of branch 2 (rad)."""
        return float(self._vector[1])

    @property
    def r_p(self):
        """Platform radius (m)."""
        return float(self._vector[2])

    @property
    def l(self):  # noqa: E743 (the paper's symbol)
        """Leg lengths (m), shape (3,)."""
        return self._vector[3:6]

    @property
    def gamma(self):
        """Rail inclinations from the horizontal (rad), shape (3,)."""
        return self._vector[6:9]

    @property
    def d0(self):
        """Return the encoder offsets along the rails (m), shape (3,)."""
        return self._vector[9:12]

    @property
    def azimuths(self):
        """Return the branch azimuths [0, alpha, beta] (rad), shape (3,)."""
        return np.array((0.0, self._vector[0], self._vector[1]))

    # -- conversions ------------------------------------------------------------------------
    def as_vector(self):
        """Return the parameters as a new array of shape (12,) in PARAMETER_NAMES order."""
        return self._vector.copy()

    @classmethod
    def from_vector(cls, vector):
        """Build parameters from a length-12 sequence in PARAMETER_NAMES order."""
        v = np.asarray(vector, dtype=float)
        if v.shape != (12,):
            raise ValueError(f'parameter vector must have shape (12,), got {v.shape}')
        return cls(v[0], v[1], v[2], v[3:6], v[6:9], v[9:12])

    def replace(self, **changes):
        """Return a copy with the named parameters (PARAMETER_NAMES) changed."""
        v = self.as_vector()
        for name, value in changes.items():
            v[parameter_index(name)] = value
        return self.from_vector(v)

    def as_dict(self):
        """Return a plain dict in the YAML layout (alpha, beta, r_p, l, gamma, d0)."""
        return {
            'alpha': self.alpha, 'beta': self.beta, 'r_p': self.r_p,
            'l': [float(x) for x in self.l], 'gamma': [float(x) for x in self.gamma],
            'd0': [float(x) for x in self.d0],
        }

    @classmethod
    def from_dict(cls, data, source='parameters'):
        """Build parameters from a mapping in the YAML layout; `source` names it in errors."""
        if not isinstance(data, dict):
            raise ValueError(
                f'{source}: expected a mapping of parameters, got {type(data).__name__}')
        missing = [k for k in _YAML_PARAMETER_KEYS if k not in data]
        if missing:
            raise ValueError(f'{source}: missing parameter(s) {", ".join(missing)}')
        unknown = sorted(set(data) - set(_YAML_PARAMETER_KEYS) - YAML_METADATA_KEYS)
        if unknown:
            raise ValueError(
                f'{source}: unknown key(s) {", ".join(map(str, unknown))}; accepted: '
                f'{", ".join(_YAML_PARAMETER_KEYS + tuple(sorted(YAML_METADATA_KEYS)))}')
        try:
            return cls(**{k: data[k] for k in _YAML_PARAMETER_KEYS})
        except ValueError as error:
            raise ValueError(f'{source}: {error}') from None

    @classmethod
    def from_yaml(cls, path):
        """Load parameters from a YAML file (radians, metres)."""
        return cls.from_dict(read_yaml(path, 'parameter'), source=str(path))

    def to_yaml(self, path, extra=None):
        """Write the parameters (and optional metadata `extra`, see YAML_METADATA_KEYS) to YAML."""
        write_yaml(path, '# 3-PRS kinematic parameters (radians, metres)\n',
                   with_metadata(self.as_dict(), extra))

    @classmethod
    def nominal(cls):
        """Return the design-drawing robot of docs/design.md section 6."""
        deg = math.pi / 180.0
        return cls(120 * deg, 240 * deg, 0.10, (0.30,) * 3, (30 * deg,) * 3, (0.10,) * 3)

    # -- comparison and display -------------------------------------------------------------
    def isclose(self, other, atol=EQUALITY_TOLERANCE):
        """Return True when every entry differs from `other`'s by at most `atol` (m, rad)."""
        return bool(np.all(np.abs(self._vector - other._vector) <= atol))

    def __eq__(self, other):
        if not isinstance(other, KinematicParameters):
            return NotImplemented
        return self.isclose(other)

    def __repr__(self):
        deg = 180.0 / math.pi

        def mm(values):
            return '(' + ', '.join(f'{1e3 * v:.4f}' for v in values) + ')'

        def degrees(values):
            return '(' + ', '.join(f'{deg * v:.5f}' for v in values) + ')'
        return (f'KinematicParameters(alpha={deg * self.alpha:.5f} deg, '
                f'beta={deg * self.beta:.5f} deg, r_p={1e3 * self.r_p:.4f} mm, '
                f'l={mm(self.l)} mm, gamma={degrees(self.gamma)} deg, d0={mm(self.d0)} mm)')


class TwelveParameterModel(KinematicModel):
    """
    The 12-parameter model (docs/design.md section 2) as a per-branch geometry.

    Rails through the origin, a_i = 0; r_i = cos g_i h_i + sin g_i z; e1_i = -h_i, e2_i = z;
    platform joints p_i = r_p h_i, with h_i the horizontal unit vector at azimuth th_i.
    """

    name = '12'
    parameter_names = PARAMETER_NAMES
    angle_names = ANGLE_PARAMETERS

    @staticmethod
    def _radial(vector):
        zero = np.zeros_like(vector[..., 0])
        azimuth = np.stack([zero, vector[..., 0], vector[..., 1]], axis=-1)
        radial = np.stack([np.cos(azimuth), np.sin(azimuth), np.zeros_like(azimuth)], axis=-1)
        return azimuth, radial

    def geometry_map(self, vector):
        """Return the per-branch geometry (see GEOMETRY_FIELDS) of vectors (..., 12)."""
        vector = np.asarray(vector)
        _, radial = self._radial(vector)
        gamma = vector[..., 6:9]
        rail = np.cos(gamma)[..., None] * radial + np.sin(gamma)[..., None] * EZ
        e1 = -radial
        e2 = np.broadcast_to(EZ, radial.shape).astype(vector.dtype)
        return {
            'origin': np.zeros_like(radial), 'rail': rail, 'e1': e1, 'e2': e2,
            'leg_length': vector[..., 3:6], 'd0': vector[..., 9:12],
            'platform': vector[..., 2, None, None] * radial,
            'lam_upper': leg_angle_upper_bound(rail, e1, e2),
        }

    def describe(self, vector):
        """Return azimuth (3,), radial (3, 3), gamma (3,) and the level-start radius (3,)."""
        vector = np.asarray(vector, dtype=float)
        azimuth, radial = self._radial(vector)
        return {'azimuth': azimuth, 'radial': radial, 'gamma': vector[6:9].copy(),
                'start_radius': np.full(3, vector[2])}

    def parameters(self, vector):
        """Return KinematicParameters for a vector (12,)."""
        return KinematicParameters.from_vector(vector)

    def embed(self, params):
        """Return `params` unchanged (a 12-parameter set); refuse any other model."""
        if not isinstance(params, KinematicParameters):
            raise ValueError(f'the 12-parameter model cannot represent {type(params).__name__}; '
                             'nothing is downgraded silently')
        return params


#: The 12-parameter model (docs/design.md section 2).
TWELVE_PARAMETER_MODEL = TwelveParameterModel()
