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

"""Tests of Plan: the releases of a calibration and their YAML form."""

import numpy as np
from prs3_calibration.core.plan import Plan
import pytest


def test_plan_yaml_round_trip_and_errors(tmp_path):
    plan = Plan(np.array([0, 2]), np.array([[0.25, 0.27], [0.23, 0.3]]))
    path = tmp_path / 'plan.yaml'
    plan.to_yaml(path)
    again = Plan.from_yaml(path)
    assert again.released.tolist() == [0, 2]
    assert np.array_equal(again.q_locked, plan.q_locked)
    for text, message in [('releases:\n  - {released: 3, locked: [0.2, 0.2]}\n', 'released'),
                          ('releases:\n  - {released: 0, locked: [0.2]}\n', 'locked'),
                          ('releases: 5\n', 'list under "releases"')]:
        path.write_text(text)
        with pytest.raises(ValueError, match=message):
            Plan.from_yaml(path)
