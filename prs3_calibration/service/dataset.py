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
The calibrator's dataset of singular readings: a JSON Lines file, one reading per line.

Each line is a JSON object (metres, seconds)::

    {"released": 0, "q": [0.31, 0.25, 0.26], "stamp": {"sec": 12, "nanosec": 5000},
     "fit_rms": 1.2e-08, "samples_used": 41}

``released`` and ``q`` are those of :class:`prs3_calibration.core.calibration.Reading`; the other
keys describe where the reading came from. Every accepted reading is appended and fsync'd
before it counts, so a crash loses nothing that was acknowledged; a line cut short by a crash
(no final newline) is dropped and reported on the next load. A reading identical to one
already stored (same stamp, released joint and readings: a re-delivered message) is not stored
twice. JSON keeps every float exactly (shortest repr round trip), so a dataset solved offline
gives bit-identical results.
"""

from dataclasses import dataclass
import datetime
import json
import math
import os
from pathlib import Path

from prs3_calibration.core.calibration import Reading

#: Default accepted range of every encoder reading (m): a generous sanity bound, not a limit.
DEFAULT_POSITION_LIMITS = (-1.0, 1.0)


class DatasetError(ValueError):
    """A dataset file cannot be read or holds a malformed line; the message says where."""


@dataclass(frozen=True)
class StoredReading:
    """
    One singular reading with its provenance.

    `released` (0-2) and `q` (3 encoder readings, m) as in Reading; `stamp` (sec, nanosec) of
    the peak; `fit_rms` (m) and `samples_used` of the detector's peak fit.
    """

    released: int
    q: tuple
    stamp: tuple = (0, 0)
    fit_rms: float = 0.0
    samples_used: int = 0

    @property
    def key(self):
        """Return what identifies a re-delivered copy: stamp, released joint and readings."""
        return (self.stamp, self.released, self.q)

    def reading(self):
        """Return the :class:`Reading` the calibration uses."""
        return Reading(self.released, self.q)

    def to_dict(self):
        """Return the JSON layout of one dataset line."""
        return {'released': self.released, 'q': list(self.q),
                'stamp': {'sec': self.stamp[0], 'nanosec': self.stamp[1]},
                'fit_rms': self.fit_rms, 'samples_used': self.samples_used}


def _integer(name, value, low, high=None):
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f'{name} must be an integer, got {value!r}')
    if value < low or (high is not None and value > high):
        accepted = f'{low} to {high}' if high is not None else f'>= {low}'
        raise ValueError(f'{name} must be {accepted}, got {value}')
    return int(value)


def checked_reading(released, q, stamp=(0, 0), fit_rms=0.0, samples_used=0,
                    position_limits=DEFAULT_POSITION_LIMITS):
    """
    Return a validated :class:`StoredReading`, or raise ValueError naming the bad field.

    `released` 0, 1 or 2; `q` three finite readings within `position_limits` (m); `stamp`
    (sec >= 0, 0 <= nanosec < 1e9); `fit_rms` finite >= 0 (m); `samples_used` >= 0.
    """
    released = _integer('released_joint', released, 0, 2)
    try:
        values = tuple(float(v) for v in q)
    except (TypeError, ValueError):
        raise ValueError(f'position must be 3 numbers (m), got {q!r}') from None
    if len(values) != 3:
        raise ValueError(f'position must have 3 entries (m), got {len(values)}')
    low, high = position_limits
    for joint, value in enumerate(values):
        if not math.isfinite(value):
            raise ValueError(f'position[{joint}] must be finite (m), got {value!r}')
        if not low <= value <= high:
            raise ValueError(f'position[{joint}] = {value!r} m is outside the plausible range '
                             f'[{low}, {high}] m (parameter position_limits)')
    try:
        sec, nanosec = stamp
    except (TypeError, ValueError):
        raise ValueError(f'stamp must be (sec, nanosec), got {stamp!r}') from None
    stamp = (_integer('stamp.sec', sec, 0), _integer('stamp.nanosec', nanosec, 0, 999_999_999))
    try:
        fit_rms = float(fit_rms)
    except (TypeError, ValueError):
        raise ValueError(f'fit_rms must be a number (m), got {fit_rms!r}') from None
    if not (math.isfinite(fit_rms) and fit_rms >= 0.0):
        raise ValueError(f'fit_rms must be finite and >= 0 m, got {fit_rms!r}')
    samples_used = _integer('samples_used', samples_used, 0)
    return StoredReading(released, values, stamp, fit_rms, samples_used)


def reading_from_dict(data, position_limits=DEFAULT_POSITION_LIMITS):
    """Return the StoredReading of one dataset line's JSON object, or raise ValueError."""
    if not isinstance(data, dict) or 'released' not in data or 'q' not in data:
        raise ValueError('expected an object with keys "released" and "q"')
    stamp = data.get('stamp', {'sec': 0, 'nanosec': 0})
    if not isinstance(stamp, dict):
        raise ValueError(f'stamp must be an object {{sec, nanosec}}, got {stamp!r}')
    return checked_reading(data['released'], data['q'],
                           (stamp.get('sec'), stamp.get('nanosec')),
                           data.get('fit_rms', 0.0), data.get('samples_used', 0),
                           position_limits)


def _fsync_directory(path):
    """Make a file's creation or rename in `path`'s directory durable (POSIX)."""
    descriptor = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


class ReadingDataset:
    """
    The readings stored in one JSON Lines file, loaded on construction.

    `load_notes` lists what loading had to say (a dropped partial line), for the log. With
    `repair` (the node, which appends) a partial last line is also cut off the file; without
    it (offline reading) the file is left untouched.
    """

    def __init__(self, path, position_limits=DEFAULT_POSITION_LIMITS, repair=True):
        self.path = Path(path)
        self.position_limits = tuple(position_limits)
        self.readings = []
        self._keys = set()
        self.load_notes = []
        self._load(repair)

    def __len__(self):
        return len(self.readings)

    def _load(self, repair):
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return
        except OSError as error:
            raise DatasetError(f'cannot read dataset {self.path}: {error.strerror}') from None
        complete = data.rfind(b'\n') + 1
        if complete < len(data):
            # A line without its newline is a write a crash cut short: it was never
            # acknowledged, so drop it (and cut it off, so the next append starts cleanly).
            self.load_notes.append(
                f'dropped an incomplete last line ({len(data) - complete} bytes) of '
                f'{self.path}: a write interrupted by a crash')
            if repair:
                with open(self.path, 'r+b') as stream:
                    stream.truncate(complete)
                    os.fsync(stream.fileno())
        for number, line in enumerate(data[:complete].decode('utf-8', 'replace').splitlines(),
                                      start=1):
            if not line.strip():
                continue
            try:
                reading = reading_from_dict(json.loads(line), self.position_limits)
            except ValueError as error:   # json.JSONDecodeError is a ValueError
                raise DatasetError(f'{self.path}, line {number}: {error}') from None
            if reading.key in self._keys:
                self.load_notes.append(f'{self.path}, line {number}: duplicate reading ignored')
                continue
            self._keys.add(reading.key)
            self.readings.append(reading)

    def add(self, reading):
        """
        Append `reading` (a StoredReading) to the file, fsync'd; return False for a duplicate.

        When this returns True the reading is on disk.
        """
        if reading.key in self._keys:
            return False
        line = json.dumps(reading.to_dict(), separators=(',', ':')) + '\n'
        created = not self.path.exists()
        if created:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, 'a', encoding='utf-8') as stream:
            stream.write(line)
            stream.flush()
            os.fsync(stream.fileno())
        if created:
            _fsync_directory(self.path)
        self._keys.add(reading.key)
        self.readings.append(reading)
        return True

    def calibration_readings(self):
        """Return the stored readings as :class:`Reading` objects, in arrival order."""
        return [reading.reading() for reading in self.readings]

    def archive(self, now=None):
        """
        Move the file aside (``NAME.<UTC time>.jsonl``) and start empty; return the new path.

        Return None when there was no file to archive.
        """
        if not self.path.exists():
            self.readings, self._keys = [], set()
            return None
        now = now or datetime.datetime.now(datetime.timezone.utc)
        stem = f'{self.path.stem}.{now.strftime("%Y%m%dT%H%M%SZ")}'
        target = self.path.with_name(stem + self.path.suffix)
        counter = 1
        while target.exists():
            target = self.path.with_name(f'{stem}-{counter}{self.path.suffix}')
            counter += 1
        os.replace(self.path, target)
        _fsync_directory(self.path)
        self.readings, self._keys = [], set()
        return target


def load_readings(path, position_limits=DEFAULT_POSITION_LIMITS):
    """Return the :class:`Reading` list of a dataset file; raise DatasetError if unusable."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f'dataset {path} does not exist (expected a JSON Lines file)')
    return ReadingDataset(path, position_limits, repair=False).calibration_readings()
