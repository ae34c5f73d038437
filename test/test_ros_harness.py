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

"""Check the node-test harness: stopping child processes, entry points, starting the nodes."""

import signal
import sys
import time

import pytest
import ros_harness

TIMEOUT_SEC = 10.0

IGNORES_TERM_CHILD = """
import signal, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
print('ready', flush=True)
time.sleep(60)
"""


def wait_for_output(process, text, timeout_sec):
    deadline = time.monotonic() + timeout_sec
    while text not in process.output():
        assert process.poll() is None, f'{process.name} exited early:\n{process.output()}'
        assert time.monotonic() < deadline, f'{process.name} never printed {text!r}'
        time.sleep(0.05)


def test_stop_kills_a_process_that_ignores_sigterm(ros_processes):
    child = ros_processes.start(sys.executable, '-c', IGNORES_TERM_CHILD, name='stubborn')
    wait_for_output(child, 'ready', TIMEOUT_SEC)
    assert ros_processes.stop(child, timeout_sec=0.5) == -signal.SIGKILL


def test_stop_all_terminates_processes(ros_processes):
    children = [ros_processes.start(sys.executable, '-c', 'import time; time.sleep(60)')
                for _ in range(2)]
    ros_processes.stop_all()
    assert [child.poll() for child in children] == [-signal.SIGTERM] * 2


def test_unknown_executable_names_the_fix():
    with pytest.raises(FileNotFoundError, match='bootstrap'):
        ros_harness.resolve_executable('no_such_node')


# Each node's first log line once it is up.
STARTED = {'driver_sim': 'simulating robot', 'detector': 'detecting singular readings',
           'calibrator': 'collecting singular readings'}


def test_every_node_of_the_wiring_starts_and_stops_the_same_way(ros_processes, tmp_path):
    from prs3_calibration.service import wiring

    overrides = {'calibrator': {'dataset_file': tmp_path / 'r.jsonl',
                                'output_file': tmp_path / 'c.yaml'},
                 'driver_sim': {'workers': 1}}
    started = ros_processes.start_system(wiring.DEMO_SYSTEM, overrides)
    assert sorted(started) == sorted(STARTED)
    for name, process in started.items():
        wait_for_output(process, STARTED[name], ros_harness.STARTUP_TIMEOUT_SEC)
    for name, process in started.items():
        # SIGTERM: the same clean stop for all three (exit 0, shutdown completed, no traceback).
        assert ros_processes.stop(process) == 0, process.output()
        assert 'Traceback' not in process.output()
    assert 'readings received: 0, stored: 0' in started['calibrator'].output()
    assert 'joint_states messages received:' in started['detector'].output()
