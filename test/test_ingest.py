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
Test group commit, all-or-nothing appends, quarantine of damaged lines and reading numbers.

Pure core: no ROS. Readings are the model's exact singular readings of the simulated robot for
the default plan (repeated with distinct stamps where many are needed).
"""

import errno
import json
import math
import threading

from prs3_calibration.service import dataset as dataset_module
from prs3_calibration.service.dataset import (
    checked_reading, load_readings, quarantine_path, ReadingDataset)
from prs3_calibration.service.ingest import IngestQueue
from prs3_calibration.service.sequence import SequenceTracker
import pytest
from synthetic_readings import stored_readings


def count_fsyncs(monkeypatch):
    """Count os.fsync calls of the dataset module; return the list of descriptors."""
    synced = []
    real_fsync = dataset_module.os.fsync
    monkeypatch.setattr(dataset_module.os, 'fsync',
                        lambda fd: (synced.append(fd), real_fsync(fd)))
    return synced


def test_add_many_writes_a_batch_with_one_fsync(tmp_path, monkeypatch):
    path = tmp_path / 'd.jsonl'
    ReadingDataset(path).add(stored_readings()[0])
    synced = count_fsyncs(monkeypatch)
    readings = stored_readings(repeat=3)
    dataset = ReadingDataset(path)
    stored = dataset.add_many(readings)
    assert stored == readings[1:]                 # the first was already stored
    assert len(synced) == 1
    assert ReadingDataset(path).readings == readings


def test_the_queue_commits_in_groups_and_loses_nothing(tmp_path, monkeypatch):
    readings = stored_readings(repeat=21)         # 1008 readings
    synced = count_fsyncs(monkeypatch)
    announced = []
    queue = IngestQueue(ReadingDataset(tmp_path / 'd.jsonl'),
                        on_stored=lambda first, batch: announced.append((first, len(batch))))
    for reading in readings:
        assert queue.submit(reading)
    assert not queue.submit(readings[-1])        # a copy still queued is a duplicate
    assert queue.flush(60.0)
    assert queue.readings() == readings
    assert ReadingDataset(tmp_path / 'd.jsonl').readings == readings
    # Numbers announced are consecutive from 1 and cover every reading once.
    assert [first for first, _ in announced] == [
        1 + sum(size for _, size in announced[:i]) for i in range(len(announced))]
    assert sum(size for _, size in announced) == len(readings)
    # Group commit: far fewer fsyncs than readings (one per batch, plus the folder once).
    assert len(synced) == len(announced) + 1 < len(readings) / 4
    assert queue.close()


def test_nothing_is_announced_before_it_is_on_disk(tmp_path, monkeypatch):
    readings = stored_readings()[:10]
    path = tmp_path / 'd.jsonl'
    release = threading.Event()
    real_fsync = dataset_module.os.fsync

    def slow_fsync(fd):
        release.wait(10.0)
        real_fsync(fd)

    monkeypatch.setattr(dataset_module.os, 'fsync', slow_fsync)
    announced = []
    queue = IngestQueue(ReadingDataset(path),
                        on_stored=lambda first, batch: announced.append(len(batch)))
    for reading in readings:
        queue.submit(reading)
    assert not queue.flush(0.3)                   # held in fsync: not stored, not announced
    assert announced == [] and queue.dataset.readings == []
    release.set()
    assert queue.flush(10.0)
    assert sum(announced) == 10 and queue.stored() == 10
    queue.close()


def test_a_failed_write_is_rolled_back_to_the_last_good_line(tmp_path, monkeypatch):
    path = tmp_path / 'd.jsonl'
    readings = stored_readings()
    dataset = ReadingDataset(path)
    dataset.add_many(readings[:5])
    good = path.read_bytes()
    real_write = dataset_module.os.write

    def disk_full(fd, data):
        real_write(fd, bytes(data[:len(data) // 2]))   # half a batch reaches the file
        raise OSError(errno.ENOSPC, 'No space left on device')

    monkeypatch.setattr(dataset_module.os, 'write', disk_full)
    failed = []
    queue = IngestQueue(dataset, on_failed=lambda batch, error: failed.append(
        (len(batch), error.errno)))
    for reading in readings[5:9]:
        queue.submit(reading)
    assert queue.flush(10.0)
    assert failed == [(4, errno.ENOSPC)] and queue.write_failures == 1
    assert path.read_bytes() == good              # truncated back: no half line left
    assert len(dataset) == 5
    monkeypatch.setattr(dataset_module.os, 'write', real_write)
    assert queue.submit(readings[5])              # not stored, so not a duplicate
    assert queue.flush(10.0)
    queue.close()
    reloaded = ReadingDataset(path)
    assert reloaded.readings == readings[:6] and reloaded.load_notes == []


def test_a_damaged_line_anywhere_is_quarantined_and_the_rest_loads(tmp_path):
    path = tmp_path / 'd.jsonl'
    readings = stored_readings()[:6]
    ReadingDataset(path).add_many(readings)
    lines = path.read_text().splitlines(keepends=True)
    glued = lines[2].rstrip('\n')[:30] + lines[3]                 # a half line, then the next
    bad_value = '{"released": 4, "q": [0.2, 0.2, 0.3]}\n'
    path.write_text(''.join(lines[:2] + [glued, bad_value] + lines[4:]))
    with pytest.raises(dataset_module.DatasetError, match='line 3'):
        load_readings(path)                        # offline reading stays strict
    dataset = ReadingDataset(path)
    assert dataset.readings == readings[:2] + readings[4:]
    assert dataset.quarantined[0][0] == 3 and dataset.quarantined[1][0] == 4
    assert any('line 3: damaged line quarantined to' in note for note in dataset.load_notes)
    assert any('line 4: damaged line quarantined' in note and 'released_joint' in note
               for note in dataset.load_notes)
    side = [json.loads(line) for line in quarantine_path(path).read_text().splitlines()]
    assert [(entry['line'], entry['text']) for entry in side] == [
        (3, glued.rstrip('\n')), (4, bad_value.rstrip('\n'))]
    # The dataset was rewritten without them: it loads cleanly offline and on restart.
    assert len(load_readings(path)) == 4
    again = ReadingDataset(path)
    assert again.load_notes == [] and len(again) == 4
    assert not list(tmp_path.glob('d.*.jsonl'))     # the side file is no archive


def test_peak_std_is_stored_under_std_and_checked(tmp_path):
    reading = checked_reading(0, [0.31, 0.25, 0.26], (1, 2), peak_std=3e-7)
    unknown = checked_reading(0, [0.31, 0.25, 0.26], (1, 3), peak_std=math.nan)
    assert unknown.peak_std is None
    ReadingDataset(tmp_path / 'd.jsonl').add_many([reading, unknown])
    first, second = [json.loads(line) for line in
                     (tmp_path / 'd.jsonl').read_text().splitlines()]
    assert first['std'] == 3e-7 and 'std' not in second
    assert ReadingDataset(tmp_path / 'd.jsonl').readings == [reading, unknown]
    for bad in (-1e-9, math.inf, 'x'):
        with pytest.raises(ValueError, match='peak_std must be'):
            checked_reading(0, [0.31, 0.25, 0.26], peak_std=bad)


def test_missing_reading_numbers_are_counted_per_stream():
    tracker = SequenceTracker()
    assert tracker.observe('a', 1).missing == 0
    assert tracker.observe('a', 2).missing == 0
    gap = tracker.observe('a', 5)
    assert gap.missing == 2 and 'numbers 3-4' in gap.note
    assert tracker.observe('b', 1).missing == 0           # another publisher: its own count
    assert tracker.observe('b', 3).missing == 1
    restart = tracker.observe('a', 1)                     # a restarted detector
    assert restart.missing == 0 and 'restarted at 1' in restart.note
    assert tracker.observe('a', 2).missing == 0
    late = tracker.observe('c', 40)                       # heard from the middle of its output
    assert late.missing == 0 and 'number 40' in late.note
    assert tracker.observe('c', 0).missing == 0           # unnumbered: not checked
    assert tracker.observe('c', 41).missing == 0
    assert tracker.missing == 3 and tracker.streams == 4
