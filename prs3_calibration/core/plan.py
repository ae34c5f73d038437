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
A measurement plan: the ordered releases (released joint, locked readings) to carry out.

YAML layout (metres)::

    releases:
      - {released: 0, locked: [0.25, 0.27]}
      - {released: 2, locked: [0.23, 0.30]}

`locked` holds the two locked encoder readings in increasing joint order.
"""

from dataclasses import dataclass
import math

import numpy as np
from prs3_calibration.core.yaml_files import read_yaml, write_yaml


@dataclass(frozen=True)
class Plan:
    """Ordered releases: `released` (N,) joint indices, `q_locked` (N, 2) readings (m)."""

    released: np.ndarray
    q_locked: np.ndarray

    def __post_init__(self):
        released = np.asarray(self.released)
        q_locked = np.asarray(self.q_locked, dtype=float).reshape(-1, 2) if np.size(
            self.q_locked) else np.zeros((0, 2))
        if released.ndim != 1 or released.size != q_locked.shape[0]:
            raise ValueError(f'plan: {released.size} released joints for '
                             f'{q_locked.shape[0]} locked pairs')
        if released.size and (not np.issubdtype(released.dtype, np.integer)
                              or np.any((released < 0) | (released > 2))):
            raise ValueError('plan: released joints must be 0, 1 or 2')
        if not np.all(np.isfinite(q_locked)):
            raise ValueError('plan: locked readings must be finite (m)')
        object.__setattr__(self, 'released', released.astype(int))
        object.__setattr__(self, 'q_locked', q_locked)

    def __len__(self):
        return int(self.released.size)

    def __iter__(self):
        """Yield (released joint, (2,) locked readings in m) pairs in order."""
        return iter(zip(self.released.tolist(), self.q_locked))

    def take(self, indices):
        """Return the sub-plan of the releases at `indices`, in that order."""
        indices = np.asarray(indices, dtype=int)
        return Plan(self.released[indices], self.q_locked[indices])

    def to_dict(self):
        """Return the plan in the YAML layout."""
        return {'releases': [{'released': int(r), 'locked': [float(v) for v in q]}
                             for r, q in self]}

    def to_yaml(self, path):
        """Write the plan to a YAML file."""
        write_yaml(path, '# 3-PRS measurement plan (metres)\n', self.to_dict(),
                   default_flow_style=None)

    @classmethod
    def from_dict(cls, data, source='plan'):
        """Build a plan from the YAML layout; errors name `source` and the entry."""
        if not isinstance(data, dict) or not isinstance(data.get('releases'), list):
            raise ValueError(f'{source}: expected a mapping with a list under "releases"')
        released, locked = [], []
        for n, entry in enumerate(data['releases']):
            where = f'{source}: releases[{n}]'
            if not isinstance(entry, dict) or set(entry) != {'released', 'locked'}:
                raise ValueError(f'{where}: expected exactly the keys "released" and "locked"')
            joint = entry['released']
            if isinstance(joint, bool) or not isinstance(joint, int) or not 0 <= joint <= 2:
                raise ValueError(f'{where}.released: must be 0, 1 or 2, got {joint!r}')
            pair = entry['locked']
            if (not isinstance(pair, list) or len(pair) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                               and math.isfinite(v) for v in pair)):
                raise ValueError(f'{where}.locked: must be 2 finite readings (m), got {pair!r}')
            released.append(joint)
            locked.append(pair)
        return cls(np.array(released, dtype=int), np.array(locked, dtype=float))

    @classmethod
    def from_yaml(cls, path):
        """Load a plan from a YAML file."""
        return cls.from_dict(read_yaml(path, 'plan'), source=str(path))
