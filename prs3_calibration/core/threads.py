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
One BLAS thread for the core's work: its linear algebra is many small batched problems.

The folds, closures and fits solve thousands of 3x3 and 4x4 systems and factor matrices of at
most a few thousand by 36: a multi-threaded BLAS only adds thread hand-offs to them (measured
by bench.calibration_speed: a 48-reading calibration takes 1.7x the CPU time with OpenBLAS's
default two threads on two cores, a 1000-reading one 3x, for no wall-time gain). The public
entry points that do such work run under :func:`one_blas_thread`; the caller's setting is
restored when they return.

threadpoolctl is optional: results are the same without it, only slower where BLAS threads
compete (the bootstrap installs it; ROS has no rosdep key for it, so package.xml cannot
declare it: ``pip install threadpoolctl`` on a ROS install). :data:`LIMITS_THREADS` says
whether it is in use.
"""

from functools import lru_cache, wraps

try:
    from threadpoolctl import ThreadpoolController
except ImportError:         # optional: see the module docstring
    ThreadpoolController = None

#: Whether the core's entry points run with one BLAS thread (threadpoolctl is installed).
LIMITS_THREADS = ThreadpoolController is not None


@lru_cache(maxsize=1)
def _controller():
    # Made at the first call, after numpy and scipy have loaded their BLAS libraries.
    return ThreadpoolController()


def one_blas_thread(function):
    """Decorate `function` to run with one BLAS thread (threadpoolctl), restored after."""
    if not LIMITS_THREADS:
        return function

    @wraps(function)
    def limited(*args, **kwargs):
        with _controller().limit(limits=1, user_api='blas'):
            return function(*args, **kwargs)
    return limited
