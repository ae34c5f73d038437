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
When the simulated driver publishes each sample, and what it announces in between.

The driver's stream is a queue of :class:`Block` s (samples with events pinned to sample
positions). :class:`SampleSchedule` numbers the samples over the node's life (sample ``n`` is
stamped ``epoch + n / rate_hz``, exactly, on the integer nanosecond clock), paces them at a
given number of samples per wall second, and hands out what is due in order: the events
announced before the sample they are pinned to, the samples in runs. No ROS here: the node
publishes what it is handed.
"""

import collections
import math

import numpy as np


class Block:
    """
    Samples queued for publishing, with events announced when the stream reaches them.

    `q` and `velocity` (N, 3), m and m/s; `events` a list of (sample position, event),
    each announced before the sample at that position is handed out (position N: after the
    last sample).
    """

    def __init__(self, q, velocity, events=()):
        self.q = q
        self.velocity = velocity
        self.events = list(events)
        self.offset = 0

    @classmethod
    def event_only(cls, event):
        """Return a block without samples that only announces `event`."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), [(0, event)])

    @property
    def remaining(self):
        """Return the number of samples not yet handed out."""
        return len(self.q) - self.offset


def samples_per_second(time_scale, rate_hz, max_rate):
    """
    Return the publishing rate (samples per wall second) for a time scale.

    `time_scale` simulated seconds per wall second (0: as fast as allowed); `rate_hz` the
    sample rate (Hz); `max_rate` the cap on messages per wall second.
    """
    return min(time_scale * rate_hz, max_rate) if time_scale > 0.0 else max_rate


class SampleSchedule:
    """
    The driver's sample clock, pacing and queue (see the module docstring).

    `rate_hz` the sample rate (Hz, > 0); `epoch_ns` the stamp of sample 0 (integer ns).
    """

    def __init__(self, rate_hz, epoch_ns):
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f'rate_hz must be a finite number > 0 (Hz), got {rate_hz!r}')
        self.period_ns = 1e9 / rate_hz
        self.epoch_ns = int(epoch_ns)
        self.sample_count = 0          # samples handed out so far
        self.pending = collections.deque()
        self.pacing = None             # (wall seconds, sample count, samples per wall second)
        self.starved = False           # the last take() ran out of queued blocks

    def stamp_ns(self, sample):
        """Return the stamp of sample number `sample`, integer nanoseconds."""
        return self.epoch_ns + round(sample * self.period_ns)

    def seconds(self, sample):
        """Return the stamp of sample number `sample`, seconds."""
        return self.stamp_ns(sample) * 1e-9

    def queued_end(self):
        """Return the number the next queued sample will get (after everything pending)."""
        return self.sample_count + sum(block.remaining for block in self.pending)

    def append(self, block):
        """Queue a block after the pending ones."""
        self.pending.append(block)

    def set_pacing(self, per_second, now):
        """Hand out `per_second` samples per wall second from wall time `now` (s) on."""
        if not (math.isfinite(per_second) and per_second > 0.0):
            raise ValueError(f'the pacing must be a finite number > 0 of samples per second, '
                             f'got {per_second!r}')
        self.pacing = (now, self.sample_count, per_second)

    def due(self, now):
        """Return (samples due at wall time `now`, wall seconds until the next one is due)."""
        wall0, count0, per_second = self.pacing
        ahead = (self.sample_count - count0) / per_second + wall0 - now
        if ahead > 0.0:
            return 0, ahead
        return max(1, int(-ahead * per_second)), 0.0

    def take(self, budget, refill):
        """
        Yield what is due for `budget` samples, in order.

        Items are ``('event', event)`` and ``('samples', q, velocity, first)`` (a run of
        samples, `first` the number of its first one; :attr:`sample_count` already counts
        them when the run is yielded). When the queue is empty, ``refill()`` is called to
        queue more; if it queues nothing, :attr:`starved` is set and the iteration ends.
        """
        self.starved = False
        while budget > 0:
            if not self.pending:
                refill()
                if not self.pending:
                    self.starved = True
                    return
                continue
            block = self.pending[0]
            while block.events and block.events[0][0] == block.offset:
                yield 'event', block.events.pop(0)[1]
            if block.offset == len(block.q) and not block.events:
                self.pending.popleft()
                continue
            stop = min(len(block.q), block.offset + budget,
                       block.events[0][0] if block.events else len(block.q))
            first = self.sample_count
            run = slice(block.offset, stop)
            block.offset = stop
            self.sample_count = first + (stop - run.start)
            budget -= stop - run.start
            yield 'samples', block.q[run], block.velocity[run], first

    def give_back(self, count):
        """
        Return the last `count` samples of the run just taken to the queue, to hand out again.

        Called instead of taking more (the iteration of :meth:`take` is abandoned): the run
        came from the first pending block, whose events after the run are still pending.
        """
        block = self.pending[0] if self.pending else None
        if count < 0 or block is None or count > block.offset:
            raise ValueError(f'cannot give back {count} samples: the last run came from a '
                             f'block with {0 if block is None else block.offset} handed out')
        block.offset -= count
        self.sample_count -= count
