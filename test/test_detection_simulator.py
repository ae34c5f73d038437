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
Test the detector on releases from the simulator, against the simulator's true peak.

Each configuration is simulated once; noisy versions reuse its noiseless trajectory with fresh
encoder noise (``ReleaseResult.with_encoder``), which keeps these tests to a few seconds.
"""

import functools

import numpy as np
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.detection.detector import SingularityDetector
from prs3_calibration.simulation.plan_run import simulate_plan
from prs3_calibration.simulation.simulator import ReleaseOutcome, simulate_release
import pytest

RATE_HZ = 1000.0
# (released joint, locked readings (m), physics overrides): fold curvatures ~5-20 m/s^2.
CONFIGURATIONS = [
    (0, (0.25, 0.25), {}),
    (1, (0.22, 0.30), {'damping': 30.0}),
    (2, (0.30, 0.27), {'damping': 100.0}),
    (0, (0.28, 0.24), {'damping': 0.0}),
    (1, (0.26, 0.29), {'damping': 3.0, 'platform_mass': 8.0}),
    (2, (0.23, 0.26), {'damping': 300.0, 'slider_mass': 0.2}),
]


@functools.lru_cache(maxsize=None)
def simulated(index):
    """Return the noiseless simulated release of CONFIGURATIONS[index] (cached)."""
    released, locked, physics = CONFIGURATIONS[index]
    result = simulate_release(KinematicParameters.nominal(), released, locked, rate_hz=RATE_HZ,
                              **physics)
    assert result.outcome == ReleaseOutcome.PASSED_FOLD, result.reason
    return result


def detect(t, q):
    """Run a fresh detector over a stream and return its readings and the detector."""
    detector = SingularityDetector()
    readings = []
    for stamp, positions in zip(t.tolist(), q.tolist()):
        readings.extend(detector.update(stamp, positions))
    return readings, detector


def test_noise_free_error_within_0_05_um_and_far_below_the_largest_sample():
    fit_errors, largest_errors = [], []
    for index in range(len(CONFIGURATIONS)):
        result = simulated(index)
        readings, detector = detect(result.t, result.q)
        assert len(readings) == 1, (CONFIGURATIONS[index], detector.events)
        reading = readings[0]
        released = result.released
        assert reading.released == released
        fit_errors.append(abs(reading.q[released] - result.true_peak))
        largest_errors.append(abs(result.q[:, released].max() - result.true_peak))
        # The locked joints do not move: their window means are their readings.
        locked = [j for j in range(3) if j != released]
        np.testing.assert_allclose(reading.q[locked], result.q[0, locked], rtol=0, atol=1e-13)
        assert abs(reading.stamp - result.peak_time) < 0.1 / RATE_HZ
    assert max(fit_errors) <= 0.05e-6, fit_errors
    assert max(fit_errors) < max(largest_errors) / 20, (fit_errors, largest_errors)


def test_bias_and_rms_at_0_1_um_noise_and_resolution_over_54_releases():
    errors = []
    for index in range(len(CONFIGURATIONS)):
        result = simulated(index)
        for seed in range(9):
            noisy = result.with_encoder(encoder_resolution=1e-7, encoder_noise_std=1e-7,
                                        seed=1000 * index + seed)
            readings, detector = detect(noisy.t, noisy.q)
            assert len(readings) == 1, (CONFIGURATIONS[index], seed, detector.events)
            errors.append(readings[0].q[result.released] - result.true_peak)
    errors = np.array(errors)
    assert errors.size >= 50
    assert abs(errors.mean()) <= 0.1e-6, errors.mean()
    assert np.sqrt(np.mean(errors ** 2)) <= 0.3e-6, np.sqrt(np.mean(errors ** 2))


PLAN = [(0, (0.25, 0.27)), (1, (0.23, 0.28)), (2, (0.27, 0.24)), (0, (0.29, 0.29)),
        (1, (0.26, 0.22)), (2, (0.30, 0.31)), (2, (0.30, 0.31))]


def test_plan_stream_with_commanded_moves_gives_one_reading_per_release():
    """A plan run as one stream: commanded moves (all joints) between releases."""
    segments = list(simulate_plan(KinematicParameters.nominal(), PLAN, rate_hz=RATE_HZ,
                                  encoder_resolution=1e-7, encoder_noise_std=1e-6, seed=5,
                                  damping=30.0))
    q = np.concatenate([segment.q for segment in segments])
    t = np.arange(len(q)) / RATE_HZ
    releases = [segment.release for segment in segments if segment.kind == 'release']
    assert all(release.outcome == ReleaseOutcome.PASSED_FOLD for release in releases)
    readings, detector = detect(t, q)
    assert len(readings) == len(PLAN), detector.events
    for reading, release in zip(readings, releases):
        assert reading.released == release.released
        # 1 um noise over >= 9 samples: the vertex is good to ~0.6 um (5 sigma bound here).
        assert abs(reading.q[release.released] - release.true_peak) < 3e-6
        locked = [j for j in range(3) if j != release.released]
        np.testing.assert_allclose(reading.q[locked], release.q_locked, rtol=0, atol=1e-6)


def concatenated(results):
    """Return one stream (stamps, positions) of ``results`` back to back, 1 ms apart."""
    stamps, positions, offset = [], [], 0.0
    for result in results:
        stamps.append(result.t + offset)
        positions.append(result.q)
        offset = stamps[-1][-1] + 1.0 / RATE_HZ
    return np.concatenate(stamps), np.concatenate(positions)


def test_stalled_and_limited_releases_give_nothing_completed_ones_one_reading_each():
    robot = KinematicParameters.nominal()
    stalled = simulate_release(robot, 0, (0.25, 0.25), damping=3000.0, max_duration=3.0)
    assert stalled.outcome == ReleaseOutcome.STALLED
    limited = simulate_release(robot, 1, (0.25, 0.25), joint_limits=(0.0, 0.27))
    assert limited.outcome == ReleaseOutcome.HIT_LIMIT
    completed = [simulated(0), simulated(2), simulated(4)]
    sequence = [stalled, completed[0], limited, completed[1], limited, completed[2], stalled]
    noisy = [result.with_encoder(1e-7, 1e-6, seed=k) for k, result in enumerate(sequence)]
    t, q = concatenated(noisy)
    readings, detector = detect(t, q)
    assert len(readings) == len(completed), detector.events
    for reading, result in zip(readings, completed):
        assert reading.released == result.released
        # 1 um noise: the vertex of a fit over >= 9 samples is good to ~0.6 um (5 sigma here).
        assert abs(reading.q[result.released] - result.true_peak) < 3e-6
    assert sum(detector.diagnostics.values()) == 0


@pytest.mark.parametrize('index', range(len(CONFIGURATIONS)))
def test_low_rate_with_a_window_allowed_by_the_driver_retraction(index):
    # 250 Hz, fold curvature 5-20 m/s^2: 7 samples span +-12 ms, 1.4 mm below the peak. The
    # driver retracts 5 mm, so the detector may fit down to 2 mm.
    released, locked, physics = CONFIGURATIONS[index]
    result = simulate_release(KinematicParameters.nominal(), released, locked, rate_hz=250.0,
                              retract_margin=5e-3, **physics)
    detector = SingularityDetector(max_fit_drop=2e-3, min_fit_samples=7)
    readings = []
    for stamp, positions in zip(result.t.tolist(), result.q.tolist()):
        readings.extend(detector.update(stamp, positions))
    assert len(readings) == 1, detector.events
    assert abs(readings[0].q[released] - result.true_peak) <= 0.05e-6
    # The largest sample errs by up to c dt^2 / 8 = 10-40 um here.
    assert abs(result.q[:, released].max() - result.true_peak) > 1e-6


@pytest.mark.parametrize('index', range(len(CONFIGURATIONS)))
def test_default_detector_rejects_rather_than_errs_when_the_retraction_is_too_short(index):
    # 250 Hz with the default 1 mm retract margin: at sharp folds fewer than min_fit_samples
    # lie within max_fit_drop; such releases must be rejected, never reported wrong.
    released, locked, physics = CONFIGURATIONS[index]
    result = simulate_release(KinematicParameters.nominal(), released, locked, rate_hz=250.0,
                              **physics)
    readings, detector = detect(result.t, result.q)
    assert len(readings) <= 1
    for reading in readings:
        assert abs(reading.q[released] - result.true_peak) <= 0.05e-6
    if not readings:
        assert detector.events['rejected_too_few_samples'] == 1, detector.events


@pytest.mark.parametrize('noise_std', [1e-7, 1e-6])
def test_reported_peak_std_matches_the_monte_carlo_spread(noise_std):
    # 100 encoder draws over each of two configurations' noiseless motions (fits of 12-14
    # samples): the ratio of the RMS reported standard error to the actual spread of the peak
    # is known to ~8 % (the spread's 1/sqrt(2 N), and the residual variance's few degrees of
    # freedom), so [0.7, 1.4] is a > 3.5 sigma band around the expected 1.
    for index in (0, 2):
        result = simulated(index)
        errors, reported = [], []
        for seed in range(100):
            noisy = result.with_encoder(encoder_resolution=1e-7, encoder_noise_std=noise_std,
                                        seed=7000 + seed)
            readings, detector = detect(noisy.t, noisy.q)
            assert len(readings) == 1, detector.events
            errors.append(readings[0].q[result.released] - result.true_peak)
            reported.append(readings[0].peak_std)
        reported = np.array(reported)
        assert np.all(np.isfinite(reported)) and np.all(reported > 0.0)
        ratio = np.sqrt(np.mean(reported ** 2)) / np.std(errors)
        assert 0.7 <= ratio <= 1.4, (index, noise_std, ratio)
