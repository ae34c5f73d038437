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

"""The simulator on a robot as built: an extended-model truth, same physics, exact constraints."""

from pathlib import Path

import numpy as np
from prs3_calibration.core.extended_model import ExtendedParameters, load_parameters
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.singularity import singular_reading
from prs3_calibration.simulation.plan_run import _simulate_release_of_vector
from prs3_calibration.simulation.simulator import ReleaseOutcome, simulate_release
import pytest

CONFIG = Path(__file__).resolve().parents[1] / 'config'
SIMULATED = KinematicParameters.from_yaml(CONFIG / 'simulated_robot.yaml')
MANUFACTURED = load_parameters(CONFIG / 'manufactured_robot.yaml')
#: Releases over the locked band, every joint released, equal and unequal locks.
RELEASES = [(0, (0.24, 0.28)), (1, (0.27, 0.25)), (2, (0.26, 0.26)), (0, (0.29, 0.23))]
RATE_HZ = 4000.0


def test_the_manufactured_robot_is_beyond_the_12_parameters():
    assert isinstance(MANUFACTURED, ExtendedParameters)
    # Its machining errors are of the stated size: 0.1 mm, 0.05 deg, and not zero.
    as_designed = ExtendedParameters.from_12(SIMULATED)
    for name, bound in (('a', 1e-4), ('p', 1e-4), ('tilt', np.radians(0.05)),
                        ('yaw', np.radians(0.05))):
        error = np.abs(getattr(MANUFACTURED, name) - getattr(as_designed, name))
        assert 0.0 < error.max() <= bound, name


@pytest.mark.parametrize('released, locked', RELEASES)
def test_noise_free_peak_of_a_robot_as_built_is_its_singular_reading(released, locked):
    expected = singular_reading(MANUFACTURED, released, locked)
    result = simulate_release(MANUFACTURED, released, locked, rate_hz=RATE_HZ)
    assert result.outcome is ReleaseOutcome.PASSED_FOLD, result.reason
    assert abs(result.true_peak - expected) <= 1e-9
    sampled = result.q_true[:, released]
    assert sampled.max() <= expected + 1e-12
    # The machining errors move the peak: the 12-parameter robot's fold is elsewhere.
    assert abs(expected - singular_reading(SIMULATED, released, locked)) > 1e-7


def test_extended_robot_without_errors_moves_as_the_12_parameter_robot():
    released, locked = RELEASES[1]
    twelve = simulate_release(SIMULATED, released, locked, rate_hz=RATE_HZ)
    extended = simulate_release(ExtendedParameters.from_12(SIMULATED), released, locked,
                                rate_hz=RATE_HZ)
    assert twelve.t.shape == extended.t.shape
    assert np.max(np.abs(twelve.q_true - extended.q_true)) <= 1e-12
    assert abs(twelve.true_peak - extended.true_peak) <= 1e-12


def test_worker_processes_rebuild_the_extended_robot():
    released, locked = RELEASES[0]
    direct = simulate_release(MANUFACTURED, released, locked, rate_hz=1000.0)
    rebuilt = _simulate_release_of_vector('extended', MANUFACTURED.as_vector(), released,
                                          locked, rate_hz=1000.0)
    assert np.array_equal(direct.q_true, rebuilt.q_true)
