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
     "fit_rms": 1.2e-08, "samples_used": 41, "std": 3.1e-07}

``released`` and ``q`` are those of :class:`prs3_calibration.core.calibration.Reading`; the other
keys describe where the reading came from (``std``, the detector's standard error of the peak
value, is omitted when unknown). A reading's *number* is its 1-based position in the dataset as
loaded (arrival order): what the calibrator's log and messages show and what a calibration
request excludes by.

Appends are all-or-nothing: a batch of readings is written and fsync'd at once (group commit)
before any of it counts, and a failed write is rolled back to the last good line (the file is
truncated to its previous size). On load, a line cut short by a crash (no final newline) and a
damaged line anywhere (not JSON, or a field out of range) are *quarantined*: copied with their
line number and the reason to the side file ``NAME.quarantine`` next to the dataset, reported,
and (when the caller repairs, as the node does) removed from the dataset so the rest loads. A
reading identical to one already stored (same stamp, released joint and readings: a
re-delivered message) is not stored twice. JSON keeps every float exactly (shortest repr round
trip), so a dataset solved offline gives bit-identical results.
"""

from dataclasses import dataclass
import datetime
import json
import math
import os
from pathlib import Path

from prs3_calibration.core.readings import Reading

#: Default accepted range of every encoder reading (m): a generous sanity bound, not a limit.
DEFAULT_POSITION_LIMITS = (-1.0, 1.0)


class DatasetError(ValueError):
    """A dataset file cannot be read or holds a malformed line; the message says where."""


@dataclass(frozen=True)
class StoredReading:
    """
    One singular reading with its provenance.

    `released` (0-2) and `q` (3 encoder readings, m) as in Reading; `stamp` (sec, nanosec) of
    the peak; `fit_rms` (m) and `samples_used` of the detector's peak fit; `peak_std` (m) the
    standard error of the peak value, None when unknown.
    """

    released: int
    q: tuple
    stamp: tuple = (0, 0)
    fit_rms: float = 0.0
    samples_used: int = 0
    peak_std: float = None

    @property
    def key(self):
        """Return what identifies a re-delivered copy: stamp, released joint and readings."""
        return (self.stamp, self.released, self.q)

    def reading(self):
        """Return the :class:`Reading` the calibration uses, with its precision when known."""
        # 0 is what a detector that does not fill peak_std leaves: unknown, as None.
        return Reading(self.released, self.q, self.peak_std or None)

    def to_dict(self):
        """Return the JSON layout of one dataset line."""
        data = {'released': self.released, 'q': list(self.q),
                'stamp': {'sec': self.stamp[0], 'nanosec': self.stamp[1]},
                'fit_rms': self.fit_rms, 'samples_used': self.samples_used}
        if self.peak_std is not None:
            data['std'] = self.peak_std
        return data

    def line(self):
        """Return the dataset line of this reading (compact JSON and a newline), as bytes."""
        return (json.dumps(self.to_dict(), separators=(',', ':')) + '\n').encode('utf-8')


def _integer(name, value, low, high=None):
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f'{name} must be an integer, got {value!r}')
    if value < low or (high is not None and value > high):
        accepted = f'{low} to {high}' if high is not None else f'>= {low}'
        raise ValueError(f'{name} must be {accepted}, got {value}')
    return int(value)


def checked_peak_std(peak_std):
    """Return `peak_std` (m) as a float >= 0, or None for unknown (None or NaN); else raise."""
    if peak_std is None:
        return None
    try:
        value = float(peak_std)
    except (TypeError, ValueError):
        raise ValueError(f'peak_std must be a number (m), got {peak_std!r}') from None
    if math.isnan(value):
        return None
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f'peak_std must be finite and >= 0 m (NaN: unknown), got {value!r}')
    return value


def checked_reading(released, q, stamp=(0, 0), fit_rms=0.0, samples_used=0,
                    position_limits=DEFAULT_POSITION_LIMITS, peak_std=None):
    """
    Return a validated :class:`StoredReading`, or raise ValueError naming the bad field.

    `released` 0, 1 or 2; `q` three finite readings within `position_limits` (m); `stamp`
    (sec >= 0, 0 <= nanosec < 1e9); `fit_rms` finite >= 0 (m); `samples_used` >= 0;
    `peak_std` finite >= 0 (m), or None / NaN for unknown.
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
    return StoredReading(released, values, stamp, fit_rms, samples_used,
                         checked_peak_std(peak_std))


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
                           position_limits, data.get('std'))


def _fsync_directory(path):
    """Make a file's creation or rename in `path`'s directory durable (POSIX)."""
    descriptor = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def quarantine_path(path):
    """Return the side file that keeps the damaged lines of dataset `path` (NAME.quarantine)."""
    path = Path(path)
    return path.with_name(path.name + '.quarantine')


def _write_all(descriptor, data):
    """Write all of `data` to `descriptor` (os.write may write less than asked)."""
    view = memoryview(data)
    while view:
        view = view[os.write(descriptor, view):]


def _roll_back(descriptor, size):
    """Cut a failed append off: truncate to `size` bytes, the end of the last good line."""
    try:
        os.ftruncate(descriptor, size)
        os.fsync(descriptor)
    except OSError:   # nothing more can be done here; the next load quarantines the rest
        pass


class ReadingDataset:
    """
    The readings stored in one JSON Lines file, loaded on construction.

    `load_notes` lists what loading had to say (a quarantined or duplicate line), for the log;
    `quarantined` the (line number, reason) of each damaged line. With `repair` (the node,
    which appends) damaged lines are moved to :func:`quarantine_path` and the dataset is
    rewritten without them; without it (offline reading) the file is left untouched and a
    damaged line raises DatasetError.
    """

    def __init__(self, path, position_limits=DEFAULT_POSITION_LIMITS, repair=True):
        self.path = Path(path)
        self.position_limits = tuple(position_limits)
        self.readings = []
        self._keys = set()
        self.load_notes = []
        self.quarantined = []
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
        kept, damaged = [], []
        lines = data.splitlines(keepends=True)
        for number, raw in enumerate(lines, start=1):
            if not raw.strip():
                continue
            if not raw.endswith(b'\n'):
                # A line without its newline is a write a crash cut short: it was never
                # acknowledged, so it does not count (kept aside all the same).
                damaged.append((number, raw, f'incomplete last line ({len(raw)} bytes): a '
                                             'write interrupted by a crash'))
                continue
            try:
                reading = reading_from_dict(json.loads(raw.decode('utf-8')),
                                            self.position_limits)
            except (ValueError, UnicodeDecodeError) as error:   # JSONDecodeError is one
                if not repair:
                    raise DatasetError(f'{self.path}, line {number}: {error} (the calibrator '
                                       'quarantines damaged lines when it starts)') from None
                damaged.append((number, raw, str(error)))
                continue
            kept.append(raw)
            if reading.key in self._keys:
                self.load_notes.append(f'{self.path}, line {number}: duplicate reading ignored')
                continue
            self._keys.add(reading.key)
            self.readings.append(reading)
        if not damaged:
            return
        self.quarantined = [(number, reason) for number, _, reason in damaged]
        side = quarantine_path(self.path)
        for number, _, reason in damaged:
            self.load_notes.append(
                f'{self.path}, line {number}: damaged line '
                + (f'quarantined to {side}' if repair else 'skipped') + f': {reason}')
        if repair:
            self._quarantine(damaged, kept)

    def _quarantine(self, damaged, kept):
        """Append the damaged lines to the side file, then rewrite the dataset without them."""
        side = quarantine_path(self.path)
        now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
        entries = b''.join(
            (json.dumps({'line': number, 'reason': reason, 'quarantined': now,
                         'text': raw.decode('utf-8', 'replace').rstrip('\n')}) + '\n')
            .encode('utf-8') for number, raw, reason in damaged)
        with open(side, 'ab') as stream:
            stream.write(entries)
            stream.flush()
            os.fsync(stream.fileno())
        temporary = self.path.with_name(f'.{self.path.name}.tmp')
        with open(temporary, 'wb') as stream:
            stream.write(b''.join(kept))
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, self.path)
        _fsync_directory(self.path)

    def add(self, reading):
        """
        Append `reading` (a StoredReading) to the file, fsync'd; return False for a duplicate.

        When this returns True the reading is on disk.
        """
        return bool(self.add_many([reading]))

    def add_many(self, readings):
        """
        Append the new ones of `readings` (StoredReading) in one write and one fsync.

        Return the readings stored (duplicates of stored ones, or within `readings`, left
        out). All or nothing: when the write or the fsync fails the file is truncated back
        to its previous size, nothing is added and the OSError is raised.
        """
        fresh, keys = [], set()
        for reading in readings:
            if reading.key in self._keys or reading.key in keys:
                continue
            keys.add(reading.key)
            fresh.append(reading)
        if not fresh:
            return []
        created = not self.path.exists()
        if created:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, 'ab') as stream:
            size = stream.seek(0, os.SEEK_END)
            try:
                _write_all(stream.fileno(), b''.join(reading.line() for reading in fresh))
                os.fsync(stream.fileno())
            except OSError:
                _roll_back(stream.fileno(), size)
                raise
        if created:
            _fsync_directory(self.path)
        self._keys.update(keys)
        self.readings.extend(fresh)
        return fresh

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
