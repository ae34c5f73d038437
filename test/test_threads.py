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


"""The core's entry points run with one BLAS thread and restore the caller's setting."""

from prs3_calibration import calibrate, solve_folds
from prs3_calibration.core.planning import optimal_plan
from prs3_calibration.core.threads import LIMITS_THREADS, one_blas_thread
from prs3_calibration.simulation.simulator import simulate_release
import pytest
import scipy.linalg  # noqa: F401  (loads scipy's own BLAS, which must be limited too)

# The bootstrap installs threadpoolctl; a ROS install may not have it (it is optional).
threadpoolctl = pytest.importorskip(
    'threadpoolctl', reason='threadpoolctl is not installed (optional): BLAS threads NOT limited')
threadpool_info = threadpoolctl.threadpool_info


def blas_threads():
    """Return {library path: BLAS threads} of the BLAS libraries loaded in this process."""
    return {info['filepath']: info['num_threads'] for info in threadpool_info()
            if info['user_api'] == 'blas'}


def test_one_blas_thread_inside_and_the_callers_setting_after():
    assert LIMITS_THREADS       # the bootstrap installs threadpoolctl
    seen = []

    @one_blas_thread
    def probe():
        seen.append(blas_threads())

    before = blas_threads()
    probe()
    assert before and set(seen[0]) == set(before)
    assert all(threads == 1 for threads in seen[0].values()), seen[0]
    assert blas_threads() == before


def test_the_heavy_entry_points_are_limited():
    for function in (calibrate, solve_folds, optimal_plan, simulate_release):
        assert function.__wrapped__.__name__ == function.__name__
