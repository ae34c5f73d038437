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

"""Tests of the streaming singular-reading detector on synthetic streams with exact peaks."""

import math

import numpy as np
from prs3_calibration.detection.detector import DetectedReading, fit_peak, SingularityDetector
import pytest

RATE_HZ = 1000.0
LOCKED_LEVELS = (0.25, 0.26, 0.27)


def cosine_pulse(rise, peak_time):
    """Return q(tau) - q0 rising from rest to ``rise`` at ``peak_time`` and back (metres)."""
    def shape(tau):
        x = np.clip(tau / peak_time, 0.0, 2.0)
        return 0.5 * rise * (1.0 - np.cos(np.pi * x))
    return shape


def skewed_pulse(rise, peak_time):
    """Return q(tau) - q0 = rise x^2 exp(2 (1 - x)), x = tau / peak_time: an asymmetric peak."""
    def shape(tau):
        x = np.clip(tau / peak_time, 0.0, None)
        return rise * x * x * np.exp(2.0 * (1.0 - x))
    return shape


class Stream:
    """
    Piecewise-defined joint trajectories sampled on a uniform clock.

    Each segment is a function of local time returning (n, 3) positions; the stream keeps the
    truth (peak value, time, locked readings) of every release it contains.
    """

    def __init__(self, start=LOCKED_LEVELS):
        self._segments = []
        self._duration = 0.0
        self._end = np.array(start, dtype=float)
        self.peaks = []

    def _add(self, duration, function, end):
        self._segments.append((self._duration, duration, function))
        self._duration += duration
        self._end = np.array(end, dtype=float)

    def hold(self, duration):
        """Keep every joint where it is (seconds)."""
        end = self._end.copy()
        self._add(duration, lambda tau: np.broadcast_to(end, (tau.size, 3)), end)
        return self

    def move(self, target, duration):
        """Move the joints to ``target`` (metres) along a smooth cosine blend."""
        start, target = self._end.copy(), np.array(target, dtype=float)

        def function(tau):
            blend = 0.5 * (1.0 - np.cos(np.pi * np.clip(tau / duration, 0.0, 1.0)))
            return start + blend[:, None] * (target - start)
        self._add(duration, function, target)
        return self

    def release(self, joint, shape, duration, peak=None):
        """
        Let ``joint`` follow ``shape`` (offset from its value) for ``duration`` seconds.

        ``peak`` is ``(time, rise)`` of the shape's maximum when it is a true singular reading
        that must be detected; None for aborted or ill-formed releases.
        """
        start = self._end.copy()
        column = np.zeros(3)
        column[joint] = 1.0

        def function(tau):
            return start + shape(tau)[:, None] * column
        if peak is not None:
            q = start.copy()
            q[joint] += peak[1]
            self.peaks.append((joint, self._duration + peak[0], q))
        self._add(duration, function, function(np.array([duration]))[0])
        return self

    def sample(self, noise=0.0, resolution=0.0, seed=0, phase=0.0, epoch=0.0):
        """Return stamps (seconds) and positions (N, 3) (metres) with noise and quantisation."""
        t = np.arange(phase / RATE_HZ, self._duration, 1.0 / RATE_HZ)
        q = np.empty((t.size, 3))
        starts = np.array([start for start, _, _ in self._segments])
        index = np.searchsorted(starts, t, side='right') - 1
        for k, (start, _, function) in enumerate(self._segments):
            mask = index == k
            if mask.any():
                q[mask] = function(t[mask] - start)
        rng = np.random.default_rng(seed)
        if noise:
            q = q + rng.normal(0.0, noise, q.shape)
        if resolution:
            q = np.round(q / resolution) * resolution
        return t + epoch, q


def run(detector, t, q):
    """Feed a whole stream to ``detector`` and return every reading."""
    readings = []
    for stamp, positions in zip(t.tolist(), q.tolist()):
        readings.extend(detector.update(stamp, positions))
    return readings


def one_release(joint, shape_factory, rise, peak_time, after=None):
    """Return a stream: rest, one release of ``joint`` past its peak, then rest."""
    after = 3.0 * peak_time if after is None else after
    return (Stream().hold(0.1)
            .release(joint, shape_factory(rise, peak_time), peak_time + after,
                     peak=(peak_time, rise))
            .hold(0.1))


# -- the fit ------------------------------------------------------------------------------------

@pytest.mark.parametrize('degree', [2, 3, 4])
def test_fit_peak_recovers_exact_parabola_vertex_at_any_epoch(degree):
    vertex_time, vertex_value, curvature = 1.7e9 + 0.0123, 0.2712345678, 2.5
    t = 1.7e9 + np.arange(0.0, 0.025, 1e-3)
    y = vertex_value - 0.5 * curvature * (t - vertex_time) ** 2
    fitted_time, fitted_value, fitted_curvature, rms, _ = fit_peak(t, y, degree)
    # Epoch 1.7e9 s leaves ~2.4e-7 s of stamp resolution: the vertex time is known to that.
    assert abs(fitted_time - vertex_time) < 1e-6
    assert abs(fitted_value - vertex_value) < 1e-12
    assert fitted_curvature == pytest.approx(curvature, rel=1e-3)
    assert rms < 1e-12


def test_fit_peak_refuses_a_minimum():
    t = np.linspace(-0.01, 0.01, 21)
    assert fit_peak(t, 0.25 + 3.0 * t * t, 2) is None


# -- accuracy on noise-free peaks ---------------------------------------------------------------

@pytest.mark.parametrize('shape_factory', [cosine_pulse, skewed_pulse])
@pytest.mark.parametrize('joint, rise, peak_time', [
    (0, 2e-3, 0.02),    # sharp: curvature 10-25 m/s^2
    (1, 2e-3, 0.05),
    (2, 5e-3, 0.1),
    (1, 2e-2, 0.1),
    (0, 5e-3, 0.5),     # slow: curvature 0.04-0.1 m/s^2
])
def test_noise_free_peak_within_0_05_um_at_any_sampling_phase(shape_factory, joint, rise,
                                                              peak_time):
    stream = one_release(joint, shape_factory, rise, peak_time)
    for phase in np.linspace(0.0, 1.0, 5, endpoint=False):
        t, q = stream.sample(phase=phase)
        detector = SingularityDetector()
        readings = run(detector, t, q)
        assert len(readings) == 1, detector.events
        (true_joint, true_time, true_q), = stream.peaks
        reading = readings[0]
        assert isinstance(reading, DetectedReading)
        assert reading.released == true_joint
        assert abs(reading.q[joint] - true_q[joint]) <= 0.05e-6
        locked = [j for j in range(3) if j != joint]
        # Noise-free locked joints: their window mean differs by rounding only.
        np.testing.assert_allclose(reading.q[locked], true_q[locked], rtol=0, atol=1e-13)
        assert abs(reading.stamp - true_time) < 0.05 / RATE_HZ
        assert reading.samples >= detector.min_fit_samples
        # Noise-free residuals are the misfit of the odd terms beyond degree 4 (they do not bias
        # the vertex); it must stay far below the RMS at which fits are rejected.
        assert reading.fit_rms < 0.1 * detector.max_fit_rms


def test_fit_beats_the_largest_sample_on_a_sharp_peak():
    # Curvature 25 m/s^2: the largest sample errs by up to c dt^2 / 8 = 3 um.
    stream = one_release(1, cosine_pulse, 2e-3, 0.02)
    largest_errors, fit_errors = [], []
    for phase in np.linspace(0.0, 1.0, 8, endpoint=False):
        t, q = stream.sample(phase=phase)
        reading, = run(SingularityDetector(), t, q)
        true_value = stream.peaks[0][2][1]
        largest_errors.append(abs(q[:, 1].max() - true_value))
        fit_errors.append(abs(reading.q[1] - true_value))
    curvature = 2e-3 * math.pi ** 2 / (2 * 0.02 ** 2)
    assert max(largest_errors) > 0.5 * curvature / RATE_HZ ** 2 / 8
    assert max(fit_errors) < max(largest_errors) / 50


def test_large_epoch_stamps_give_the_same_reading():
    stream = one_release(2, skewed_pulse, 5e-3, 0.1)
    t, q = stream.sample(phase=0.3)
    near, = run(SingularityDetector(), t, q)
    far, = run(SingularityDetector(), t + 1.7e9, q)
    # Stamps near 1.7e9 s carry ~2.4e-7 s of resolution; the value moves by < v dt ~ 1e-9 m.
    assert abs(near.q[2] - far.q[2]) < 1e-9
    assert abs(near.stamp + 1.7e9 - far.stamp) < 1e-6


# -- accuracy under noise -----------------------------------------------------------------------

@pytest.mark.parametrize('shape_factory', [cosine_pulse, skewed_pulse])
def test_noisy_peaks_bias_and_rms(shape_factory):
    """Noise 0.1 um, resolution 0.1 um, 60 seeded releases: |bias| <= 0.1 um, RMS <= 0.3 um."""
    errors, locked_errors = [], []
    configurations = [(0, 2e-3, 0.05), (1, 5e-3, 0.1), (2, 1e-2, 0.2)]
    for seed in range(60):
        joint, rise, peak_time = configurations[seed % 3]
        stream = one_release(joint, shape_factory, rise, peak_time)
        t, q = stream.sample(noise=1e-7, resolution=1e-7, seed=seed, phase=seed / 60)
        readings = run(SingularityDetector(), t, q)
        assert len(readings) == 1
        (_, _, true_q), = stream.peaks
        errors.append(readings[0].q[joint] - true_q[joint])
        locked = [j for j in range(3) if j != joint]
        locked_errors.extend(readings[0].q[locked] - true_q[locked])
        # Residuals are noise plus quantisation: sqrt(0.1^2 + 0.1^2 / 12) = 0.104 um.
        assert 0.05e-6 < readings[0].fit_rms < 0.2e-6
    errors = np.array(errors)
    assert abs(errors.mean()) <= 0.1e-6
    assert np.sqrt(np.mean(errors ** 2)) <= 0.3e-6
    # Locked readings are window means: their error is ~0.1 um / sqrt(N) with N >= 9.
    assert np.sqrt(np.mean(np.square(locked_errors))) < 0.1e-6


# -- false detections ---------------------------------------------------------------------------

def long_mixed_stream():
    """Return a > 10 min stream of locked joints, commanded moves, aborted and true releases."""
    stream = Stream()
    rng = np.random.default_rng(7)
    levels = np.array(LOCKED_LEVELS)
    minute = 0
    while stream._duration < 610.0:
        minute += 1
        stream.hold(50.0)                                   # locked, noise only
        levels = levels + rng.uniform(-0.01, 0.01, 3)
        stream.move(levels, 0.4).hold(0.2)                  # all three joints moving
        two = levels.copy()
        two[minute % 3] += 0.004
        two[(minute + 1) % 3] -= 0.003
        stream.move(two, 0.3).hold(0.2)                     # two joints moving
        one_down = two.copy()
        one_down[minute % 3] -= 0.005
        stream.move(one_down, 0.3).hold(0.2)                # one joint moving down
        one_up = one_down.copy()
        one_up[(minute + 2) % 3] += 0.004
        stream.move(one_up, 0.3).hold(1.0)                  # one joint up, then still: stall
        joint = minute % 3
        # A release that stalls: rises smoothly and stays.
        stream.release(joint, lambda tau: 3e-3 * (1.0 - np.exp(-tau / 0.03)) ** 2, 1.0)
        stream.hold(0.5)
        # A release that hits a limit at 2 mm and stays there.
        stream.release(joint, lambda tau: np.minimum(2e-3, 0.5 * 5.0 * tau ** 2), 0.8)
        stream.hold(0.5)
        # A release that hits a limit and bounces back (velocity reversal, no smooth peak).
        stream.release(joint, lambda tau: np.where(
            tau < 0.04, 0.5 * 5.0 * tau ** 2, 4e-3 - 0.1 * (tau - 0.04)), 0.06)
        stream.hold(0.5)
        # A release during which a locked joint moves by 0.1 mm.
        other = (joint + 1) % 3
        stream.release(joint, lambda tau: cosine_pulse(5e-3, 0.1)(tau), 0.09)
        start = stream._end.copy()
        stream.move(start + np.eye(3)[other] * 1e-4 + np.eye(3)[joint] * 1e-4, 0.05)
        stream.hold(0.5)
        # A bump too small to be a release (rise 0.5 mm < min_rise), and a locked-joint jerk.
        stream.release(joint, cosine_pulse(5e-4, 0.05), 0.2).hold(0.3)
        stream.release(other, cosine_pulse(3e-5, 0.002), 0.01).hold(0.3)
        # A completed release, which must be found.
        stream.release(joint, skewed_pulse(4e-3, 0.08), 0.4, peak=(0.08, 4e-3)).hold(0.5)
    return stream


def test_ten_minutes_of_mixed_stream_finds_exactly_the_true_releases():
    stream = long_mixed_stream()
    t, q = stream.sample(noise=1e-6, resolution=1e-7, seed=3)
    assert t[-1] - t[0] >= 600.0
    detector = SingularityDetector()
    readings = run(detector, t, q)
    assert len(readings) == len(stream.peaks), detector.events
    for reading, (joint, peak_time, true_q) in zip(readings, stream.peaks):
        assert reading.released == joint
        assert abs(reading.stamp - peak_time) < 2e-3
        # 1 um noise over >= 9 samples: the vertex is good to ~0.6 um (5 sigma bound here).
        assert abs(reading.q[joint] - true_q[joint]) < 3e-6
    events = detector.events
    # Per loop: three commanded moves (all, two, one joint down), which show either as such
    # or, when one joint leads, as a release aborted by the next; and one locked-joint move.
    assert events['commanded_move'] + events['aborted_locked_joint_moved'] >= 4 * len(stream.peaks)
    assert events['aborted_stalled'] + events['aborted_timeout'] >= 2 * len(stream.peaks)
    assert events['aborted_locked_joint_moved'] >= len(stream.peaks)
    assert events['aborted_rise_too_small'] >= len(stream.peaks)
    rejected = sum(count for kind, count in events.items() if kind.startswith('rejected_'))
    assert rejected >= len(stream.peaks)                             # the bounces at a limit
    assert sum(detector.diagnostics.values()) == 0


def test_locked_joint_jitter_within_tolerance_is_ignored():
    stream = Stream().hold(5.0)
    t, q = stream.sample(noise=1e-6, resolution=1e-7, seed=11)
    rng = np.random.default_rng(12)
    q = q + rng.uniform(-1e-5, 1e-5, q.shape) * (rng.random(q.shape) < 0.01)
    detector = SingularityDetector()
    assert run(detector, t, q) == []
    assert detector.events['release_started'] == 0
    assert detector.state == 'rest'


# -- stream gaps and truncated streams ----------------------------------------------------------

def test_stream_that_stops_mid_release_then_resumes_elsewhere():
    stream = Stream().hold(0.1).release(1, cosine_pulse(5e-3, 0.1), 0.05)
    t, q = stream.sample(noise=1e-7, seed=1)
    detector = SingularityDetector()
    assert run(detector, t, q) == []
    # The stream resumes 2 s later with a complete release: the gap resets, the release counts.
    later = one_release(0, skewed_pulse, 3e-3, 0.06)
    t2, q2 = later.sample(noise=1e-7, seed=2)
    readings = run(detector, t2 + t[-1] + 2.0, q2)
    assert detector.events['stream_gap'] == 1
    assert len(readings) == 1
    assert readings[0].released == 0


def test_gap_across_the_peak_gives_no_reading():
    stream = one_release(2, cosine_pulse, 5e-3, 0.1)
    t, q = stream.sample(noise=1e-7, seed=4)
    keep = np.abs(t - stream.peaks[0][1]) > 0.04
    detector = SingularityDetector()
    assert run(detector, t[keep], q[keep]) == []
    assert detector.events['stream_gap'] == 1


def test_short_dropouts_inside_the_fit_window_still_give_an_accurate_reading():
    stream = one_release(2, cosine_pulse, 5e-3, 0.1)
    t, q = stream.sample()
    keep = np.ones(t.size, dtype=bool)
    peak_index = int(np.argmin(np.abs(t - stream.peaks[0][1])))
    keep[peak_index - 3:peak_index + 2] = False          # 5 ms hole at the peak
    reading, = run(SingularityDetector(), t[keep], q[keep])
    assert abs(reading.q[2] - stream.peaks[0][2][2]) < 0.05e-6


# -- bad input ----------------------------------------------------------------------------------

def test_bad_samples_are_counted_and_do_not_disturb_detection():
    stream = one_release(0, skewed_pulse, 5e-3, 0.1)
    t, q = stream.sample(noise=1e-7, resolution=1e-7, seed=5)
    reference, = run(SingularityDetector(), t, q)
    detector = SingularityDetector()
    readings = []
    bad = {
        'non_finite_position': lambda k: (t[k] + 1e-4, [math.nan, q[k][1], q[k][2]]),
        'non_finite_stamp': lambda k: (math.inf, q[k]),
        'wrong_length': lambda k: (t[k] + 1e-4, q[k][:2]),
        'duplicate_stamp': lambda k: (t[k], q[k]),
        'out_of_order_stamp': lambda k: (t[k] - 0.5e-3, q[k]),
        'not_numeric': lambda k: (t[k] + 1e-4, ['a', 'b', 'c']),
    }
    kinds = sorted(bad)
    for k in range(t.size):
        readings.extend(detector.update(t[k], q[k]))
        if k % 7 == 0:
            kind = kinds[(k // 7) % len(kinds)]
            readings.extend(detector.update(*bad[kind](k)))
    counts = {kind: len(range(0, t.size, 7)[(kinds.index(kind))::len(kinds)]) for kind in kinds}
    # The inf-position variant counts as non-finite too.
    assert detector.diagnostics == counts
    assert len(readings) == 1
    assert readings[0].q[0] == reference.q[0]
    assert readings[0].stamp == reference.stamp


def test_infinite_position_and_none_are_rejected():
    detector = SingularityDetector()
    assert detector.update(0.0, [0.1, math.inf, 0.2]) == []
    assert detector.update(0.001, None) == []
    assert detector.update(None, [0.1, 0.2, 0.3]) == []
    assert detector.diagnostics['non_finite_position'] == 1
    assert detector.diagnostics['not_numeric'] == 2


# -- settings and memory ------------------------------------------------------------------------

@pytest.mark.parametrize('name, value', [
    ('lock_tolerance', 0.0), ('lock_tolerance', math.nan), ('min_rise', -1e-3),
    ('fit_window', math.inf), ('fit_drop', 0.0), ('max_fit_drop', 1e-4), ('fit_degree', 1),
    ('fit_degree', 5),
    ('fit_degree', 2.5), ('min_fit_samples', 4), ('max_fit_rms', 0.0), ('rest_time', -1.0),
    ('stall_time', 0.0), ('max_release_time', 0.0), ('max_gap', 0.0), ('buffer_size', 3),
    ('joint_count', 1),
])
def test_invalid_settings_are_refused_with_the_setting_named(name, value):
    with pytest.raises(ValueError, match=name):
        SingularityDetector(**{name: value})


def test_min_rise_must_exceed_lock_tolerance():
    with pytest.raises(ValueError, match='min_rise'):
        SingularityDetector(lock_tolerance=1e-3, min_rise=1e-3)


def test_memory_is_bounded_by_buffer_size():
    detector = SingularityDetector(buffer_size=500)
    t, q = Stream().hold(3.0).sample(noise=1e-6, seed=6)
    run(detector, t, q)
    assert len(detector._buffer) == 500


def test_reset_forgets_the_stream_but_keeps_counters():
    detector = SingularityDetector()
    detector.update(1.0, [0.1, 0.2, 0.3])
    detector.update(1.0, [0.1, 0.2, 0.3])
    detector.reset()
    assert detector.update(0.5, [0.1, 0.2, 0.3]) == []       # earlier stamp accepted after reset
    assert detector.diagnostics['duplicate_stamp'] == 1
    assert detector.diagnostics['out_of_order_stamp'] == 0


def test_fit_peak_standard_error_is_the_linear_propagation_of_the_residual_variance():
    # y = q* - c/2 t^2 + noise: for a quadratic fit the vertex value's variance is known in
    # closed form at the vertex x* = 0 of a symmetric window: s^2 (V^T V)^-1 [0, 0].
    rng = np.random.default_rng(3)
    t = np.linspace(-0.02, 0.02, 41)
    y = 0.25 - 0.5 * 4.0 * t ** 2 + rng.normal(0.0, 1e-6, t.size)
    fit = fit_peak(t, y, 2)
    x = (t - t.mean()) / 0.02
    vandermonde = np.vander(x, 3, increasing=True)
    coefficients = np.linalg.lstsq(vandermonde, y, rcond=None)[0]
    residual = y - vandermonde @ coefficients
    variance = residual @ residual / (t.size - 3)
    vertex = -coefficients[1] / (2.0 * coefficients[2])
    row = vertex ** np.arange(3)
    expected = math.sqrt(variance * row @ np.linalg.inv(vandermonde.T @ vandermonde) @ row)
    assert fit.value_std == pytest.approx(expected, rel=1e-9)
    # An exact fit (as many samples as coefficients) has no residual degree of freedom.
    exact = 0.25 - 0.5 * 4.0 * t ** 2
    assert math.isnan(fit_peak(t[18:21], exact[18:21], 2).value_std)


# -- restarts and lost releases -----------------------------------------------------------------

def test_a_restarted_stream_with_earlier_stamps_is_a_new_stream():
    # A driver restart: the new stream's stamps start 5 s before the old one's last stamp.
    stream = one_release(0, cosine_pulse, 5e-3, 0.1)
    t, q = stream.sample()
    detector = SingularityDetector()
    first = run(detector, t + 10.0, q)
    second = run(detector, t + 10.0 + t[-1] - 5.0, q)
    assert len(first) == len(second) == 1, detector.events
    assert second[0].q[0] == pytest.approx(first[0].q[0], abs=1e-12)
    assert detector.events['stream_restart'] == 1
    assert detector.diagnostics['out_of_order_stamp'] == 0
    # A step back shorter than restart_interval is still an out-of-order sample.
    assert detector.update(t[-1] + 10.0 + t[-1] - 5.0 - 0.5, q[-1]) == []
    assert detector.diagnostics['out_of_order_stamp'] == 1
    assert detector.events['stream_restart'] == 1


def test_restart_interval_is_validated():
    with pytest.raises(ValueError, match='restart_interval must be a finite number > 0'):
        SingularityDetector(restart_interval=0.0)


def test_a_spike_at_the_peak_is_a_lost_release_with_its_reason():
    stream = one_release(1, cosine_pulse, 5e-3, 0.1)
    t, q = stream.sample(noise=1e-7, seed=4)
    peak = int(np.argmax(q[:, 1]))
    q[peak, 1] += 5e-5
    detector = SingularityDetector()
    assert run(detector, t, q) == []
    assert detector.abandoned_count == 1
    lost, = detector.abandoned
    assert lost.released == 1 and lost.peak_passed
    assert lost.reason.startswith('rejected_')
    assert detector.events[lost.reason] == 1
    assert lost.rise == pytest.approx(5e-3 + 5e-5, abs=1e-6)
    assert 'release of joint 1 gave no reading' in lost.describe()


def test_a_spike_on_a_locked_joint_is_a_lost_release_with_its_reason():
    stream = one_release(2, cosine_pulse, 5e-3, 0.1)
    t, q = stream.sample()
    middle = int(np.searchsorted(t, 0.1 + 0.05))
    q[middle, 0] += 1e-4
    detector = SingularityDetector()
    assert run(detector, t, q) == []
    lost, = detector.abandoned
    assert lost.released == 2 and lost.reason == 'aborted_locked_joint_moved'
    assert 'locked joint' in lost.describe()
