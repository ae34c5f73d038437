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
Gaps in the numbered readings of each publisher stream (the detector numbers them from 1).

A stream is one publisher (its identity, e.g. the DDS publisher GID, as the caller gives it);
a number that falls back to 1 is a restarted detector, so a new stream. Within a stream every
number skipped is a reading lost on the way: counted and reported. Number 0 means unnumbered
and is never checked. The first number seen of a stream is where this calibrator started
listening: numbers before it are reported, not counted as missing (they were published before
this subscription existed, e.g. while the calibrator restarted).
"""

from dataclasses import dataclass


@dataclass
class Observation:
    """What one numbered reading says: readings `missing` since the last one, and a note."""

    missing: int = 0
    note: str = ''


class SequenceTracker:
    """Count missing reading numbers per publisher stream."""

    def __init__(self):
        self.missing = 0
        self.streams = 0
        self._last = {}

    def observe(self, stream, sequence):
        """Record reading number `sequence` (int >= 0) of `stream`; return an Observation."""
        sequence = int(sequence)
        if sequence == 0:
            return Observation()
        last = self._last.get(stream)
        self._last[stream] = sequence
        if last is None or sequence == 1 and last >= 1:
            self.streams += 1
            if last is not None:
                return Observation(note=f'reading numbers restarted at 1 after {last}: a new '
                                        'detector stream')
            if sequence > 1:
                return Observation(note=f'first reading heard from this detector is number '
                                        f'{sequence}: numbers 1-{sequence - 1} were published '
                                        'before this calibrator listened')
            return Observation()
        if sequence <= last:
            return Observation(note=f'reading number {sequence} after {last}: out of order or '
                                    're-delivered')
        gap = sequence - last - 1
        if not gap:
            return Observation()
        self.missing += gap
        first_missing, last_missing = last + 1, sequence - 1
        numbers = (str(first_missing) if gap == 1 else f'{first_missing}-{last_missing}')
        return Observation(gap, f'{gap} reading(s) missing (numbers {numbers}): lost between '
                                f'the detector and the calibrator; missing so far: '
                                f'{self.missing}')
