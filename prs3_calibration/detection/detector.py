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
Streaming detection of singular readings in a stream of joint samples.

A release shows in the encoder stream as: all joints at rest; one joint (the released one)
extends while the others stay within a lock tolerance of their rest values; it reaches a
maximum (the singular configuration, where its velocity crosses zero from extending to
retracting) and retracts. :class:`SingularityDetector` follows that pattern one sample at a
time, with bounded memory, and estimates the maximum by a least-squares polynomial fit in time
over the samples around it (not by the largest sample, which errs by ``c dt^2 / 8``).

Fit (degree and window, from the maths): near the peak
``q(t) = q* - c/2 tau^2 + d tau^3 + e tau^4 + f tau^5 + g tau^6 + ...`` with ``tau = t - t*``.
A polynomial fitted by least squares over a window of half-width ``T`` reproduces the terms up
to its degree; the first even term above it biases the vertex value (degree 2 or 3: the quartic,
``-3/35 e T^4``; degree 4: the sextic, ``5/231 g T^6``). A parabola has a worse flaw: the cubic
term biases it at first order in the window's asymmetry ``delta`` (``-3/5 d T^2 delta``), and
discrete samples cannot centre a window on the true peak better than half a sample interval.
Degree 4 removes the cubic and quartic terms; the price is noise: the vertex value's standard
deviation is ``1.87 sigma / sqrt(N)`` over ``N`` uniform samples (``1.5 sigma / sqrt(N)`` for
degree 2 or 3), which the wider window that degree 4 allows more than repays.

The window is set by height, not by a fixed time: it spans the samples within ``fit_drop`` of
the peak (``T = sqrt(2 fit_drop / c)``, with ``c`` from a first parabola fit), widened to
``min_fit_samples`` but never beyond ``max_fit_drop`` below the peak nor ``fit_window``. For a
smooth release of rise ``h`` the coefficients scale as ``e ~ c^2 / h``, ``g ~ c^3 / h^2`` (up to
constants ~0.1), so the bias is ``~ 1e-3 fit_drop^3 / h^2`` whatever the curvature, while a
fixed time window serving curvatures from 0.1 to 10 m/s^2 would be 10x too wide at one end or
too short at the other. All samples have the same variance (noise plus quantisation
``res^2 / 12``), so unweighted least squares is the minimum-variance linear fit.

Stamps are seconds (float) taken from the samples themselves (message stamps), never from
arrival time. Positions are metres, in the joint order fixed at construction.
"""

import collections
import dataclasses
import math
import typing

import numpy as np

# Kinds of rejected input, counted in SingularityDetector.diagnostics.
INPUT_REJECTION_KINDS = (
    'non_finite_stamp',
    'non_finite_position',
    'not_numeric',
    'wrong_length',
    'duplicate_stamp',
    'out_of_order_stamp',
)

# Outcomes of the detector's state machine, counted in SingularityDetector.events.
EVENT_KINDS = (
    'stream_gap',
    'stream_restart',
    'commanded_move',
    'release_started',
    'detected',
    'aborted_locked_joint_moved',
    'aborted_rise_too_small',
    'aborted_stalled',
    'aborted_timeout',
    'rejected_history_too_short',
    'rejected_too_few_samples',
    'rejected_no_smooth_retraction',
    'rejected_not_a_maximum',
    'rejected_vertex_outside_window',
    'rejected_fit_rms',
)

# Most re-centrings of the final fit window on the fitted vertex.
MAX_RECENTRING = 3
# Samples the first (locating) parabola fit aims for.
FIRST_FIT_SAMPLES = 5

# Why a release (one joint rising alone from rest) gave no reading, as a sentence.
ABANDON_REASONS = {
    'aborted_locked_joint_moved': 'a locked joint left its lock tolerance (a commanded move, '
                                  'or a spike on a locked joint)',
    'aborted_rise_too_small': 'the peak rose less than min_rise above rest',
    'aborted_stalled': 'no retraction within stall_time of the maximum (stall or limit)',
    'aborted_timeout': 'no peak within max_release_time',
    'rejected_history_too_short': 'the buffer no longer held the start of the fit window',
    'rejected_too_few_samples': 'fewer than min_fit_samples samples within max_fit_drop of '
                                'the peak',
    'rejected_no_smooth_retraction': 'the joint fell through max_fit_drop in one sample (a '
                                     'jump or a spike at the peak)',
    'rejected_not_a_maximum': 'the fitted polynomial has no maximum in the window',
    'rejected_vertex_outside_window': 'the fitted maximum lies outside the centred window',
    'rejected_fit_rms': 'the fit residual RMS exceeds max_fit_rms (a spike or a rough peak)',
    'stream_gap': 'a gap in the stream longer than max_gap',
    'stream_restart': 'the stream restarted (stamps jumped back by more than '
                      'restart_interval)',
}

_SETTLING = 'settling'
_REST = 'rest'
_RELEASING = 'releasing'
_CONFIRMING = 'confirming'


@dataclasses.dataclass(frozen=True, eq=False)
class DetectedReading:
    """
    One singular reading found in the stream.

    Attributes
    ----------
    released:
        Index of the released joint in the detector's joint order.
    q:
        Encoder readings at the peak, metres, shape (joint_count,): the released entry is the
        fitted peak value, the locked entries are the locked joints' readings averaged over
        the fit window.
    stamp:
        Time of the fitted peak, seconds, on the clock of the input stamps.
    fit_rms:
        RMS of the fit residuals of the released joint, metres.
    samples:
        Number of samples used in the final fit.
    peak_std:
        Standard error of the fitted peak value, metres (see :func:`fit_peak`).

    """

    released: int
    q: np.ndarray
    stamp: float
    fit_rms: float
    samples: int
    peak_std: float = math.nan


@dataclasses.dataclass(frozen=True)
class AbandonedRelease:
    """
    A release that gave no reading: which joint, why, and how far it had gone.

    ``reason`` is a key of :data:`ABANDON_REASONS`; ``stamp`` the sample that ended it
    (seconds); ``rise`` the released joint's largest rise above rest, metres; ``peak_passed``
    whether it had already retracted by ``fit_drop`` from a maximum (then it certainly was a
    release, not the start of a commanded move).
    """

    released: int
    reason: str
    stamp: float
    rise: float
    peak_passed: bool

    def describe(self):
        """Return a one-line account of the lost release."""
        return (f'release of joint {self.released} gave no reading at stamp {self.stamp:.6f} s '
                f'(rise {self.rise * 1e3:.3f} mm'
                + (', past its peak' if self.peak_passed else '')
                + f'): {ABANDON_REASONS[self.reason]}')


class PeakFit(typing.NamedTuple):
    """
    A polynomial fit's local maximum (:func:`fit_peak`).

    ``time`` (s) and ``value`` of the vertex, ``curvature`` ``-q''`` there (units of the
    values per second squared), ``rms`` of the residuals, and ``value_std``: the standard error
    of ``value`` (units of the values), NaN when the fit has no residual degree of freedom.
    """

    time: float
    value: float
    curvature: float
    rms: float
    value_std: float


def _checked_positive(name, value, unit):
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f'{name} must be a finite number > 0 {unit}, got {value!r}')
    return value


def _checked_int(name, value, low, high=None):
    if isinstance(value, bool) or int(value) != value:
        raise ValueError(f'{name} must be an integer, got {value!r}')
    value = int(value)
    if value < low or (high is not None and value > high):
        accepted = f'>= {low}' if high is None else f'in [{low}, {high}]'
        raise ValueError(f'{name} must be an integer {accepted}, got {value}')
    return value


def fit_peak(t, y, degree):
    """
    Fit a polynomial in time to one peak and return its local maximum.

    ``t`` (seconds) is centred and scaled to [-1, 1] before the least-squares fit, so the
    Vandermonde matrix stays well conditioned whatever the stamps' epoch.

    Returns a :class:`PeakFit` ``(time, value, curvature, rms, value_std)`` with curvature
    ``-q''`` at the vertex in units of ``y`` per second squared, or ``None`` when the fit has no
    local maximum inside the window (no real root of the derivative in [-1, 1] with negative
    second derivative).

    ``value_std`` is the standard error of the vertex value from the residuals: the value is
    ``p(x*)`` with ``p'(x*) = 0``, so to first order it moves with the coefficients only
    through ``v = (1, x*, x*^2, ...)`` and its variance is ``s^2 v^T (V^T V)^-1 v``, ``V`` the
    Vandermonde matrix and ``s^2 = RSS / (N - degree - 1)`` the residual variance.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    offset = float(y.max())
    y = y - offset
    centre = 0.5 * (t[0] + t[-1])
    half_width = 0.5 * (t[-1] - t[0])
    x = (t - centre) / half_width
    vandermonde = np.vander(x, degree + 1, increasing=True)
    coef, _, _, _ = np.linalg.lstsq(vandermonde, y, rcond=None)
    residual = y - vandermonde @ coef
    rms = float(np.sqrt(np.mean(residual * residual)))
    poly = np.polynomial.Polynomial(coef)
    first = poly.deriv(1)
    second = poly.deriv(2)
    candidates = []
    for root in first.roots():
        # Companion-matrix roots lose digits when the top coefficient is tiny: polish them.
        x = root.real
        for _ in range(4):
            slope = second(x)
            if slope == 0.0:
                break
            x -= first(x) / slope
        if abs(root.imag) < 1e-3 and -1.0 <= x <= 1.0 and second(x) < 0.0:
            candidates.append(x)
    if not candidates:
        return None
    vertex = min(candidates, key=abs)
    curvature = -float(second(vertex)) / half_width**2
    dof = len(y) - (degree + 1)
    if dof > 0:
        # |R^-T v|^2 = v^T (V^T V)^-1 v with V = QR: no normal matrix is formed.
        triangular = np.linalg.qr(vandermonde, mode='r')
        row = vertex ** np.arange(degree + 1)
        leverage = np.linalg.solve(triangular.T, row)
        residual_variance = float(residual @ residual) / dof
        value_std = math.sqrt(residual_variance * float(leverage @ leverage))
    else:
        value_std = math.nan
    return PeakFit(centre + vertex * half_width, offset + float(poly(vertex)), curvature, rms,
                   value_std)


class SingularityDetector:
    """
    Find singular readings (released-joint maxima) in a stream of joint samples.

    Feed samples one at a time with :meth:`update`; it returns the readings completed by that
    sample (usually none, at most one). Memory is bounded by ``buffer_size`` samples.

    States: *settling* (waiting until every joint has stayed within ``lock_tolerance / 2`` of a
    reference for ``rest_time``), *rest*, *releasing* (exactly one joint left its rest value
    upwards, the others stay locked), *confirming* (the peak is passed, waiting for the samples
    after it that the fit window needs). Anything else (two or three joints moving, one joint
    moving down, a locked joint leaving its tolerance, no retraction, a gap in the stream)
    sends the detector back to settling without a reading.

    Parameters (metres, seconds)
    ----------
    joint_count:
        Number of joints in every sample (>= 2).
    lock_tolerance:
        Largest deviation of a joint from its rest value still counted as locked, metres.
        Must be well above the encoder noise (a few sigma at least).
    min_rise:
        Smallest rise of the released joint from its rest value to the peak, metres.
    fit_window:
        Largest full width of the fit window, seconds.
    fit_drop:
        Height below the peak that bounds the fit window, metres (see the module docstring).
    max_fit_drop:
        Height below the peak the fit window never extends beyond, even when widened to reach
        ``min_fit_samples``, metres (>= fit_drop). The stream must show the released joint
        retracting further than this (a driver's retract margin above it), so that samples
        taken after the driver stops the joint never enter the fit.
    fit_degree:
        Degree of the fitted polynomial (2 to 4).
    min_fit_samples:
        Fewest samples in the fit (>= fit_degree + 2); the window is widened to reach it
        (within ``max_fit_drop``). Low sample rates with sharp peaks may need fewer.
    max_fit_rms:
        Largest accepted RMS of the fit residuals, metres.
    rest_time:
        Time every joint must stay within ``lock_tolerance / 2`` of one value before a release
        counts, seconds; the rest values (references of the lock check and of the rise) are
        the mean over that still window, then over each following rest_time while at rest.
    stall_time:
        A release whose maximum is older than this without a retraction of ``fit_drop`` is
        abandoned (stalled, or stopped at a limit), seconds.
    max_release_time:
        Longest time from release start to the peak's confirmation, seconds.
    max_gap:
        Largest interval between consecutive samples; a longer gap abandons any release and
        restarts settling, seconds.
    buffer_size:
        Samples kept for the fit (ring buffer).
    restart_interval:
        A stamp earlier than the previous sample by more than this starts a new stream (a
        restarted driver): the detector resets and counts ``stream_restart``; a smaller step
        back is dropped as ``out_of_order_stamp``, seconds.

    Each release that gives no reading (an abort or a rejected fit, :data:`ABANDON_REASONS`)
    is counted in :attr:`events` and recorded in :attr:`abandoned` (the most recent ones)
    with :attr:`abandoned_count` counting them all.

    """

    def __init__(self, joint_count=3, lock_tolerance=2e-5, min_rise=1e-3, fit_window=0.2,
                 fit_drop=2e-4, max_fit_drop=5e-4, fit_degree=4, min_fit_samples=9,
                 max_fit_rms=5e-6, rest_time=0.02, stall_time=0.25, max_release_time=20.0,
                 max_gap=0.05, buffer_size=2048, restart_interval=1.0):
        self.joint_count = _checked_int('joint_count', joint_count, 2)
        self.lock_tolerance = _checked_positive('lock_tolerance', lock_tolerance, 'metres')
        self.min_rise = _checked_positive('min_rise', min_rise, 'metres')
        self.fit_window = _checked_positive('fit_window', fit_window, 'seconds')
        self.fit_drop = _checked_positive('fit_drop', fit_drop, 'metres')
        self.max_fit_drop = _checked_positive('max_fit_drop', max_fit_drop, 'metres')
        if self.max_fit_drop < self.fit_drop:
            raise ValueError(f'max_fit_drop ({self.max_fit_drop} m) must be >= fit_drop '
                             f'({self.fit_drop} m)')
        self.fit_degree = _checked_int('fit_degree', fit_degree, 2, 4)
        self.min_fit_samples = _checked_int('min_fit_samples', min_fit_samples,
                                            self.fit_degree + 2)
        self.max_fit_rms = _checked_positive('max_fit_rms', max_fit_rms, 'metres')
        self.rest_time = _checked_positive('rest_time', rest_time, 'seconds')
        self.stall_time = _checked_positive('stall_time', stall_time, 'seconds')
        self.max_release_time = _checked_positive('max_release_time', max_release_time,
                                                  'seconds')
        self.max_gap = _checked_positive('max_gap', max_gap, 'seconds')
        self.buffer_size = _checked_int('buffer_size', buffer_size, self.min_fit_samples)
        self.restart_interval = _checked_positive('restart_interval', restart_interval,
                                                  'seconds')
        if self.min_rise <= self.lock_tolerance:
            raise ValueError(f'min_rise ({self.min_rise} m) must exceed lock_tolerance '
                             f'({self.lock_tolerance} m)')
        self.diagnostics = dict.fromkeys(INPUT_REJECTION_KINDS, 0)
        self.events = dict.fromkeys(EVENT_KINDS, 0)
        self._buffer = collections.deque(maxlen=self.buffer_size)
        self.abandoned = collections.deque(maxlen=100)
        self.abandoned_count = 0
        self._last_stamp = None
        self._settle(None, None)

    @property
    def state(self):
        """Return the current state name ('settling', 'rest', 'releasing', 'confirming')."""
        return self._state

    def reset(self):
        """Forget the stream (buffer, last stamp, state); keep the counters."""
        self._buffer.clear()
        self._last_stamp = None
        self._settle(None, None)

    def update(self, stamp, positions):
        """
        Take one sample and return the readings it completes (a list, usually empty).

        ``stamp`` is seconds from the sample's own time stamp; ``positions`` is a sequence of
        ``joint_count`` readings in metres. Bad samples (non-finite, wrong length, stamp not
        after the previous accepted one) are dropped and counted in :attr:`diagnostics`.
        """
        try:
            stamp = float(stamp)
        except (TypeError, ValueError):
            self.diagnostics['not_numeric'] += 1
            return []
        if not math.isfinite(stamp):
            self.diagnostics['non_finite_stamp'] += 1
            return []
        try:
            q = positions.tolist() if isinstance(positions, np.ndarray) else list(positions)
        except TypeError:
            self.diagnostics['not_numeric'] += 1
            return []
        if len(q) != self.joint_count:
            self.diagnostics['wrong_length'] += 1
            return []
        try:
            if not all(math.isfinite(value) for value in q):
                self.diagnostics['non_finite_position'] += 1
                return []
        except TypeError:
            self.diagnostics['not_numeric'] += 1
            return []
        last = self._last_stamp
        if last is not None:
            if stamp == last:
                self.diagnostics['duplicate_stamp'] += 1
                return []
            if stamp < last - self.restart_interval:
                self._new_stream('stream_restart', stamp)
            elif stamp < last:
                self.diagnostics['out_of_order_stamp'] += 1
                return []
            elif stamp - last > self.max_gap:
                self._new_stream('stream_gap', stamp)
        self._last_stamp = stamp
        self._buffer.append((stamp, *q))
        state = self._state
        if state == _REST:
            self._on_rest(stamp, q)
        elif state == _SETTLING:
            self._on_settling(stamp, q)
        else:
            return self._on_release(stamp, q)
        return []

    # -- state machine ----------------------------------------------------------------------

    def _new_stream(self, event, stamp):
        """Forget the samples before a gap or a restart (a release in progress is lost)."""
        self.events[event] += 1
        self._record_abandoned(event, stamp)
        self._buffer.clear()
        self._settle(None, None)

    def _record_abandoned(self, event, stamp):
        released = self._released
        if released is None:
            return
        self.abandoned_count += 1
        self.abandoned.append(AbandonedRelease(
            released=released, reason=event, stamp=float(stamp),
            rise=float(self._peak_value - self._reference[released]),
            peak_passed=(self._state == _CONFIRMING or event.startswith('rejected_')
                         or event == 'aborted_rise_too_small')))

    def _settle(self, stamp, q):
        """Enter settling, with ``q`` (if given) the first sample of a still window."""
        self._state = _SETTLING
        self._released = None
        self._window_first = q
        self._window_start = stamp
        self._window_sum = None if q is None else list(q)
        self._window_count = 0 if q is None else 1

    def _on_settling(self, stamp, q):
        # A still window: every joint within lock_tolerance / 2 of the window's first sample
        # for rest_time. Half the tolerance so that the tail of a slowly ending move (whose
        # remaining travel could exceed the tolerance from an early reference) does not pass.
        first = self._window_first
        half = 0.5 * self.lock_tolerance
        if first is None or any(abs(a - b) > half for a, b in zip(q, first)):
            self._settle(stamp, q)
            return
        self._accumulate(q)
        if stamp - self._window_start >= self.rest_time:
            self._state = _REST
            self._window_sum = [0.0] * self.joint_count
            self._window_count = 0
            self._window_start = stamp

    def _accumulate(self, q):
        """Add a still sample to the rest reference (the mean of the still window)."""
        total = self._window_sum
        for j, value in enumerate(q):
            total[j] += value
        self._window_count += 1
        count = self._window_count
        self._reference = [value / count for value in total]

    def _on_rest(self, stamp, q):
        reference = self._reference
        tolerance = self.lock_tolerance
        moving = [j for j in range(self.joint_count) if abs(q[j] - reference[j]) > tolerance]
        if not moving:
            # Track the rest values by block means over rest_time: a joint may still creep
            # (the tail of a slow move) at a speed the still-window test lets pass.
            total = self._window_sum
            for j, value in enumerate(q):
                total[j] += value
            self._window_count += 1
            if stamp - self._window_start >= self.rest_time:
                count = self._window_count
                self._reference = [value / count for value in total]
                self._window_sum = [0.0] * self.joint_count
                self._window_count = 0
                self._window_start = stamp
            return
        if len(moving) == 1 and q[moving[0]] > reference[moving[0]]:
            released = moving[0]
            self.events['release_started'] += 1
            self._state = _RELEASING
            self._released = released
            self._release_start = stamp
            self._locked = [j for j in range(self.joint_count) if j != released]
            self._peak_value = q[released]
            self._peak_stamp = stamp
            return
        self.events['commanded_move'] += 1
        self._settle(stamp, q)

    def _abandon(self, event, stamp, q):
        self.events[event] += 1
        self._record_abandoned(event, stamp)
        self._settle(stamp, q)
        return []

    def _on_release(self, stamp, q):
        reference = self._reference
        tolerance = self.lock_tolerance
        for j in self._locked:
            if abs(q[j] - reference[j]) > tolerance:
                return self._abandon('aborted_locked_joint_moved', stamp, q)
        if stamp - self._release_start > self.max_release_time:
            return self._abandon('aborted_timeout', stamp, q)
        if self._state == _CONFIRMING:
            if stamp >= self._fit_centre + self._fit_half_width:
                return self._finish(stamp, q)
            return []
        value = q[self._released]
        if value > self._peak_value:
            self._peak_value = value
            self._peak_stamp = stamp
        if self._peak_value - value >= self.fit_drop:
            if self._peak_value - reference[self._released] < self.min_rise:
                return self._abandon('aborted_rise_too_small', stamp, q)
            return self._first_fit(stamp, q)
        if stamp - self._peak_stamp > self.stall_time:
            return self._abandon('aborted_stalled', stamp, q)
        return []

    # -- fitting ----------------------------------------------------------------------------

    def _samples(self):
        return np.array(self._buffer, dtype=float)

    def _first_fit(self, stamp, q):
        """Locate the peak roughly: a parabola through the samples nearest the largest one."""
        peak_value = self._peak_value
        if peak_value - q[self._released] > self.max_fit_drop:
            # The joint fell through the whole fit height in one sample: a jump, not a peak.
            return self._abandon('rejected_no_smooth_retraction', stamp, q)
        data = self._samples()
        t = data[:, 0]
        drop = peak_value - data[:, 1 + self._released]
        if t[0] > self._peak_stamp:
            return self._abandon('rejected_history_too_short', stamp, q)
        peak = int(np.searchsorted(t, self._peak_stamp))
        oldest = int(np.searchsorted(t, self._peak_stamp - 0.5 * self.fit_window))
        # The usable region: within max_fit_drop of the peak, contiguous, not older than
        # fit_window / 2; the core: within fit_drop. Every sample after the peak but the
        # current one is within fit_drop (the current one is the first below it).
        outside = np.nonzero(drop[:peak] > self.max_fit_drop)[0]
        region_first = max(outside[-1] + 1 if outside.size else 0, oldest)
        outside_core = np.nonzero(drop[region_first:peak] > self.fit_drop)[0]
        first = region_first + outside_core[-1] + 1 if outside_core.size else region_first
        last = len(t) - 1
        while last - first + 1 < FIRST_FIT_SAMPLES and first > region_first:
            first -= 1
        if last - first + 1 < 3:
            return self._abandon('rejected_too_few_samples', stamp, q)
        fit = fit_peak(t[first:last + 1], data[first:last + 1, 1 + self._released], 2)
        if fit is None:
            return self._abandon('rejected_not_a_maximum', stamp, q)
        vertex_time, curvature = fit.time, fit.curvature
        sample_interval = float(np.median(np.diff(t[first:last + 1])))
        half_width = max(math.sqrt(2.0 * self.fit_drop / curvature),
                         0.5 * self.min_fit_samples * sample_interval)
        half_width = min(half_width, 0.5 * self.fit_window,
                         math.sqrt(2.0 * self.max_fit_drop / curvature))
        self._fit_centre = vertex_time
        self._fit_half_width = half_width
        self._recentred = 0
        self._state = _CONFIRMING
        if stamp >= vertex_time + half_width:
            return self._finish(stamp, q)
        return []

    def _finish(self, stamp, q):
        """Fit the final window centred on the peak, validate, and emit the reading."""
        data = self._samples()
        t = data[:, 0]
        released = self._released
        centre = self._fit_centre
        half_width = self._fit_half_width
        while True:
            if t[0] > centre - half_width:
                return self._abandon('rejected_history_too_short', stamp, q)
            inside = np.abs(t - centre) <= half_width
            # Never fit below max_fit_drop (plus noise) from the peak: samples there may be
            # after the driver stopped the joint. Shrink the window to exclude them.
            too_low = inside & (data[:, 1 + released]
                                < self._peak_value - self.max_fit_drop - self.lock_tolerance)
            if too_low.any():
                inside &= np.abs(t - centre) < np.min(np.abs(t[too_low] - centre))
            count = int(np.count_nonzero(inside))
            if count < self.min_fit_samples:
                return self._abandon('rejected_too_few_samples', stamp, q)
            fit = fit_peak(t[inside], data[inside, 1 + released], self.fit_degree)
            if fit is None:
                return self._abandon('rejected_not_a_maximum', stamp, q)
            vertex_time, vertex_value, _, rms, value_std = fit
            # Re-centre on the vertex (a symmetric window is what makes the fit unbiased),
            # at most MAX_RECENTRING times; wait for samples when the new window needs them.
            if abs(vertex_time - centre) <= 0.05 * half_width:
                break
            if self._recentred >= MAX_RECENTRING:
                break
            self._recentred += 1
            centre = self._fit_centre = vertex_time
            if centre + half_width > stamp:
                return []
        if abs(vertex_time - centre) > 0.5 * half_width:
            return self._abandon('rejected_vertex_outside_window', stamp, q)
        if rms > self.max_fit_rms:
            return self._abandon('rejected_fit_rms', stamp, q)
        if vertex_value - self._reference[released] < self.min_rise:
            return self._abandon('aborted_rise_too_small', stamp, q)
        reading_q = data[inside, 1:].mean(axis=0)
        reading_q[released] = vertex_value
        reading = DetectedReading(released=released, q=reading_q, stamp=float(vertex_time),
                                  fit_rms=rms, samples=count, peak_std=value_std)
        self.events['detected'] += 1
        self._settle(stamp, q)
        return [reading]
