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
Test the calibrator's dataset (JSON Lines): storage, redelivery, crash recovery, validation.

Pure core: no ROS. Readings are the model's exact singular readings of the simulated robot
for the default plan, with seeded Gaussian noise where a fit needs it.
"""

import datetime
import json
import math

from prs3_calibration.service import dataset as dataset_module
from prs3_calibration.service.dataset import (
    checked_reading, DatasetError, load_readings, ReadingDataset, StoredReading)
import pytest
from synthetic_readings import stored_readings


def fill(path, readings):
    """Return a ReadingDataset at `path` holding `readings` (appended one by one)."""
    dataset = ReadingDataset(path)
    for reading in readings:
        assert dataset.add(reading)
    return dataset


def test_readings_round_trip_bit_exactly_and_in_order(tmp_path):
    readings = stored_readings(noise_std=1e-6, seed=3)
    fill(tmp_path / 'd.jsonl', readings)
    loaded = ReadingDataset(tmp_path / 'd.jsonl')
    assert loaded.readings == readings       # dataclass equality: every float identical
    assert loaded.load_notes == []
    assert [r.value for r in load_readings(tmp_path / 'd.jsonl')] == [
        r.q[r.released] for r in readings]


def test_every_append_is_fsynced(tmp_path, monkeypatch):
    synced = []
    real_fsync = dataset_module.os.fsync
    monkeypatch.setattr(dataset_module.os, 'fsync',
                        lambda fd: (synced.append(fd), real_fsync(fd)))
    fill(tmp_path / 'new' / 'd.jsonl', stored_readings()[:3])
    # Three file syncs, plus one of the folder when the file was created.
    assert len(synced) == 4


def test_a_redelivered_reading_is_stored_once(tmp_path):
    readings = stored_readings()[:5]
    dataset = fill(tmp_path / 'd.jsonl', readings)
    assert not dataset.add(readings[2])
    assert len(dataset) == 5
    # Same joint and readings at another stamp is a new reading, not a copy.
    assert dataset.add(StoredReading(readings[2].released, readings[2].q, (7, 7)))
    reloaded = ReadingDataset(tmp_path / 'd.jsonl')
    assert len(reloaded) == 6
    assert not reloaded.add(readings[0])
    assert len((tmp_path / 'd.jsonl').read_text().splitlines()) == 6


def test_a_duplicate_line_in_the_file_is_loaded_once_and_reported(tmp_path):
    path = tmp_path / 'd.jsonl'
    fill(path, stored_readings()[:3])
    lines = path.read_text().splitlines(keepends=True)
    path.write_text(''.join(lines + [lines[1]]))
    dataset = ReadingDataset(path)
    assert len(dataset) == 3
    assert any('line 4: duplicate' in note for note in dataset.load_notes)


def test_a_line_cut_short_by_a_crash_is_dropped_and_cut_off(tmp_path):
    path = tmp_path / 'd.jsonl'
    fill(path, stored_readings()[:4])
    whole = path.read_bytes()
    path.write_bytes(whole + b'{"released": 1, "q": [0.2')
    offline = load_readings(path)            # offline reading leaves the file alone
    assert len(offline) == 4
    assert path.read_bytes() != whole
    dataset = ReadingDataset(path)           # the node repairs it before appending
    assert len(dataset) == 4
    assert any('incomplete last line' in note for note in dataset.load_notes)
    assert path.read_bytes() == whole
    assert dataset.add(stored_readings()[4])
    assert len(ReadingDataset(path)) == 5


def test_a_malformed_line_names_the_file_and_line(tmp_path):
    path = tmp_path / 'd.jsonl'
    fill(path, stored_readings()[:2])
    with open(path, 'a') as stream:
        stream.write('{"released": 4, "q": [0.2, 0.2, 0.3]}\n')
    with pytest.raises(DatasetError, match=r'd\.jsonl, line 3: released_joint must be 0 to 2'):
        ReadingDataset(path, repair=False)       # offline: strict, the file left as it is
    path.write_text('not json\n')
    with pytest.raises(DatasetError, match='line 1'):
        load_readings(path)
    with pytest.raises(DatasetError, match='does not exist'):
        load_readings(tmp_path / 'missing.jsonl')


@pytest.mark.parametrize('fields, message', [
    ({'released': 3}, 'released_joint must be 0 to 2, got 3'),
    ({'released': True}, 'released_joint must be an integer'),
    ({'q': [0.2, 0.3]}, 'position must have 3 entries'),
    ({'q': [0.2, math.nan, 0.3]}, r'position\[1\] must be finite'),
    ({'q': [0.2, 0.25, 7.0]}, r'position\[2\] = 7.0 m is outside the plausible range'),
    ({'q': 'abc'}, 'position must be 3 numbers'),
    ({'stamp': (1, 2_000_000_000)}, 'stamp.nanosec must be 0 to 999999999'),
    ({'fit_rms': -1e-9}, 'fit_rms must be finite and >= 0'),
    ({'fit_rms': math.inf}, 'fit_rms must be finite and >= 0'),
    ({'samples_used': -1}, 'samples_used must be >= 0'),
])
def test_bad_readings_are_refused_naming_the_field(fields, message):
    arguments = {'released': 0, 'q': [0.31, 0.25, 0.26], **fields}
    with pytest.raises(ValueError, match=message):
        checked_reading(**arguments)


def test_position_limits_are_configurable():
    assert checked_reading(0, [0.31, 0.25, 0.26], position_limits=(0.2, 0.4)).released == 0
    with pytest.raises(ValueError, match=r'\[0.26, 0.4\]'):
        checked_reading(0, [0.31, 0.25, 0.26], position_limits=(0.26, 0.4))


def test_archive_moves_the_file_aside_and_starts_empty(tmp_path):
    path = tmp_path / 'd.jsonl'
    dataset = fill(path, stored_readings()[:3])
    when = datetime.datetime(2026, 1, 2, 3, 4, 5, tzinfo=datetime.timezone.utc)
    first = dataset.archive(now=when)
    assert first.name == 'd.20260102T030405Z.jsonl'
    assert len(load_readings(first)) == 3
    assert len(dataset) == 0 and not path.exists()
    assert dataset.add(stored_readings()[0])       # the archived copy does not count
    second = dataset.archive(now=when)
    assert second.name == 'd.20260102T030405Z-1.jsonl'
    assert dataset.archive(now=when) is None


def test_dataset_lines_are_plain_json(tmp_path):
    fill(tmp_path / 'd.jsonl', stored_readings()[:1])
    line = json.loads((tmp_path / 'd.jsonl').read_text())
    assert set(line) == {'released', 'q', 'stamp', 'fit_rms', 'samples_used'}
    assert line['stamp'] == {'sec': 1000, 'nanosec': 0}
