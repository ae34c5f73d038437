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

"""Test optimal_plan's progress callback: monotonic, ends at its total, same plan."""

from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.planning import optimal_plan


def test_progress_counts_picks_and_exchange_slots_up_to_the_total():
    robot = KinematicParameters.nominal()
    calls = []
    plan = optimal_plan(robot, 6, 1e-6, max_exchange_passes=2,
                        progress=lambda done, total: calls.append((done, total)))
    assert {total for _, total in calls} == {6 * 3}
    done = [value for value, _ in calls]
    assert done == sorted(done) and done[0] == 1 and done[-1] == 18
    assert done[:6] == [1, 2, 3, 4, 5, 6]           # one call per greedy pick
    plain = optimal_plan(robot, 6, 1e-6, max_exchange_passes=2)
    assert plan.released.tolist() == plain.released.tolist()
    assert plan.q_locked.tolist() == plain.q_locked.tolist()
