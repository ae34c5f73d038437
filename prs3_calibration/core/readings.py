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
The vocabulary of a release, shared by the solver, the simulator and the dataset.

Releasing joint i (0, 1, 2) with the two others locked gives three encoder readings: the
released joint's singular reading and the two locked readings (metres). This module names the
locked joints of each release, validates releases, assembles the three readings into encoder
triples and defines :class:`Reading`, one singular reading as the solver takes it. It depends on
numpy only, so that modules needing the vocabulary do not import the solver for a type.
"""

from dataclasses import dataclass
import math

import numpy as np

#: LOCKED_JOINTS[i]: the locked joints, in increasing order, when joint i is released.
LOCKED_JOINTS = ((1, 2), (0, 2), (0, 1))


def checked_release(released, q_locked):
    """Validate a batch of releases; return (released (N,) int, q_locked (N, 2) float)."""
    joints = np.asarray(released)
    if joints.ndim > 1:
        raise ValueError(f'released must be a joint index or a 1-D sequence of them, got shape '
                         f'{joints.shape}')
    joints = np.atleast_1d(joints)
    if joints.dtype.kind not in 'iu':   # bool, float and str are refused alike
        raise ValueError(f'released joint must be an integer 0, 1 or 2, got {released!r}')
    if np.any((joints < 0) | (joints > 2)):
        bad = joints[(joints < 0) | (joints > 2)][0]
        raise ValueError(f'released joint must be 0, 1 or 2, got {bad}')
    try:
        q_locked = np.asarray(q_locked, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'q_locked must be numbers (m), got {q_locked!r}') from None
    q_locked = q_locked.reshape(1, -1) if q_locked.ndim == 1 else q_locked
    if q_locked.shape != (joints.size, 2):
        raise ValueError(f'q_locked must hold 2 locked readings (m) per release, shape '
                         f'({joints.size}, 2), got {np.shape(q_locked)}')
    if not np.all(np.isfinite(q_locked)):
        raise ValueError('q_locked must be finite (m)')
    return joints.astype(int), q_locked


def full_readings(released, q_locked, q_released):
    """Return encoder triples (N, 3) from released indices, locked pairs and released values."""
    released = np.atleast_1d(released)
    q = np.empty((released.size, 3))
    rows = np.arange(released.size)
    locked = np.array(LOCKED_JOINTS)[released]
    q[rows, locked[:, 0]] = q_locked[:, 0]
    q[rows, locked[:, 1]] = q_locked[:, 1]
    q[rows, released] = q_released
    return q


@dataclass(frozen=True, eq=False)
class Reading:
    """
    One singular reading: `released` joint (0, 1, 2) and all three encoder readings `q` (m).

    `q[released]` is the singular reading; the two others are the locked readings. `std` (m,
    finite, > 0) is the reading's standard deviation when known (e.g. from the detector's fit),
    None when unknown; it is the same for all three encoders of the reading.
    """

    released: int
    q: np.ndarray
    std: float = None

    def __post_init__(self):
        released = self.released
        if isinstance(released, (bool, np.bool_)) or not isinstance(released, (int, np.integer)):
            raise ValueError(f'reading released joint must be an integer 0, 1 or 2, got '
                             f'{released!r}')
        if not 0 <= released <= 2:
            raise ValueError(f'reading released joint must be 0, 1 or 2, got {released}')
        try:
            q = np.array(self.q, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'reading q must be 3 numbers (m), got {self.q!r}') from None
        if q.shape != (3,):
            raise ValueError(f'reading q must have 3 entries (m), got shape {q.shape}')
        if not np.all(np.isfinite(q)):
            raise ValueError(f'reading q must be finite (m), got {q.tolist()}')
        q.setflags(write=False)
        object.__setattr__(self, 'released', int(released))
        object.__setattr__(self, 'q', q)
        object.__setattr__(self, 'std', _checked_std(self.std))

    def __eq__(self, other):
        if not isinstance(other, Reading):
            return NotImplemented
        return (self.released == other.released and bool(np.array_equal(self.q, other.q))
                and self.std == other.std)

    __hash__ = None

    @property
    def q_locked(self):
        """Return the two locked readings (m) in increasing joint order."""
        return self.q[list(LOCKED_JOINTS[self.released])]

    @property
    def value(self):
        """Return the singular reading (m)."""
        return float(self.q[self.released])

    def to_dict(self):
        """Return a JSON-ready dict {'released': int, 'q': [m, m, m], 'std': m (if known)}."""
        data = {'released': self.released, 'q': [float(v) for v in self.q]}
        if self.std is not None:
            data['std'] = self.std
        return data

    @classmethod
    def from_dict(cls, data):
        """Build a reading from {'released', 'q'[, 'std']} (other keys are metadata)."""
        if not isinstance(data, dict) or 'released' not in data or 'q' not in data:
            raise ValueError('reading must be a mapping with keys "released" and "q"')
        return cls(data['released'], data['q'], data.get('std'))


def _checked_std(std):
    """Return a reading std (m) as a float, or None; raise ValueError naming the range."""
    if std is None:
        return None
    if isinstance(std, (bool, np.bool_)):
        raise ValueError(f'reading std must be a number > 0 (m) or None, got {std!r}')
    try:
        value = float(std)
    except (TypeError, ValueError):
        raise ValueError(f'reading std must be a number > 0 (m) or None, got {std!r}') from None
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f'reading std must be finite and > 0 (m) or None, got {std!r}')
    return value
