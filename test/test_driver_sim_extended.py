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

"""driver_sim with a robot as built (an extended truth file): a bad field stops it, named."""

from pathlib import Path

import yaml

CONFIG = Path(__file__).resolve().parents[1] / 'config'
STARTUP_SEC = 30.0


def broken_copies(tmp_path):
    """Yield (path, expected words) for manufactured-robot files with one field broken."""
    data = yaml.safe_load((CONFIG / 'manufactured_robot.yaml').read_text())
    missing = yaml.safe_load(yaml.safe_dump(data))
    del missing['branches'][1]['tilt']
    not_finite = yaml.safe_load(yaml.safe_dump(data))
    not_finite['branches'][2]['p'][0] = float('nan')
    for name, broken, words in (('missing', missing, ('branch 2: missing tilt',)),
                                ('nan', not_finite, ('branch 3: p[0] must be finite',))):
        path = tmp_path / f'{name}.yaml'
        path.write_text(yaml.safe_dump(broken))
        yield path, words


def test_an_extended_truth_file_with_a_bad_field_stops_the_driver(ros_processes, tmp_path):
    cases = list(broken_copies(tmp_path))
    processes = [ros_processes.start('driver_sim', '--ros-args', '-p', f'robot_file:={path}')
                 for path, _ in cases]
    for process, (path, words) in zip(processes, cases):
        assert process.wait(STARTUP_SEC) == 2, path
        output = process.output()
        assert 'invalid parameter: robot_file' in output, output
        for word in words:
            assert word in output, (word, output)
        assert 'Traceback' not in output
