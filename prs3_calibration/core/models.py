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
The kinematic-model interface shared by the 12-parameter and the extended model.

Both models give every branch i the same structure (docs/design.md sections 2 and 8): the
spherical joint sits at S_i = a_i + (d0_i + q_i) r_i + l_i (cos lam_i e1_i + sin lam_i e2_i)
and the closure is f_k = |S_i - S_j|^2 - |p_i - p_j|^2. A model maps its parameter vector k to
that per-branch geometry; the closure, its derivatives, the folds, FDS and IDS are written once
over the geometry. The geometry map is analytic and written so that it accepts complex input,
so its Jacobian is exact to rounding by complex-step differentiation.
"""

import numpy as np

#: Fields of the per-branch geometry a model's map returns, each with a leading batch shape.
#: origin, rail, e1, e2, platform (..., 3, 3) rows per branch; leg_length, d0, lam_upper (3,).
GEOMETRY_FIELDS = ('origin', 'rail', 'e1', 'e2', 'leg_length', 'd0', 'platform', 'lam_upper')
#: Complex-step size: the imaginary part carries the derivative, the real part is untouched.
COMPLEX_STEP = 1e-30
EZ = np.array([0.0, 0.0, 1.0])


def unit(vectors):
    """Return vectors (..., 3) scaled to unit length; complex-step safe (no abs)."""
    return vectors / np.sqrt(np.sum(vectors * vectors, axis=-1, keepdims=True))


def cross(a, b):
    """Return a x b over the last axis (complex-step safe)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def leg_angle_upper_bound(rail, e1, e2):
    """
    Return the working-mode bound on lam (rad), (..., 3): where the leg is normal to its rail.

    The leg direction cos lam e1 + sin lam e2 is normal to the rail r where
    tan lam = -(e1 . r) / (e2 . r); for the 12-parameter model this is 90 deg - gamma. Written
    with arctan (complex-step safe), valid while -e1 . r > 0 (the leg's zero direction points
    back along the rail, as in every working robot).
    """
    along_e1 = np.sum(e1 * rail, axis=-1)
    along_e2 = np.sum(e2 * rail, axis=-1)
    return np.pi / 2 - np.arctan(along_e2 / -along_e1)


class KinematicModel:
    """
    A kinematic model: parameter names and units, and the map k -> per-branch geometry.

    Subclasses set `name`, `parameter_names`, `angle_names` (radians; the others are metres)
    and implement `geometry_map`, `parameters` and `embed`.
    """

    name = ''
    parameter_names = ()
    angle_names = frozenset()

    @property
    def size(self):
        """Return the number of parameters."""
        return len(self.parameter_names)

    def parameter_index(self, name):
        """Return the vector index of parameter `name`; ValueError lists the accepted names."""
        try:
            return self.parameter_names.index(name)
        except ValueError:
            raise ValueError(f'unknown parameter {name!r} of the {self.name} model; accepted: '
                             f'{", ".join(self.parameter_names)}') from None

    def unit_of(self, name):
        """Return 'rad' or 'm' for parameter `name`."""
        return 'rad' if name in self.angle_names else 'm'

    def geometry_map(self, vector):
        """Return {field: array} (GEOMETRY_FIELDS) for parameter vectors (..., size)."""
        raise NotImplementedError

    def describe(self, vector):
        """Return the non-differentiated extras (azimuth, radial, gamma, start_radius)."""
        raise NotImplementedError

    def parameters(self, vector):
        """Return the parameter object of this model for a vector (validated)."""
        raise NotImplementedError

    def embed(self, params):
        """Return `params` (of this or a smaller model) as parameters of this model."""
        raise NotImplementedError

    def geometry_jacobian(self, vector):
        """
        Return {field: d field / dk} with a trailing axis of length `size`, exact to rounding.

        Complex-step differentiation of the analytic geometry map: one batched evaluation at
        k + i h e_p for every parameter p.
        """
        vector = np.asarray(vector, dtype=float)
        probes = vector + 1j * COMPLEX_STEP * np.eye(self.size)
        mapped = self.geometry_map(probes)
        return {name: np.moveaxis(value.imag / COMPLEX_STEP, 0, -1)
                for name, value in mapped.items()}

    def __repr__(self):
        return f'<{self.name} kinematic model, {self.size} parameters>'
