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

"""Check the node-test harness: environment of child processes, stopping them, entry points."""

from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest
import ros_harness
from ros_harness import wait_for_message

TIMEOUT_SEC = 10.0

# A child node that publishes its own ROS_DOMAIN_ID, proving it found the ROS libraries and
# the session's domain through the harness environment.
PUBLISHER_CHILD = """
import os, rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('harness_child')
publisher = node.create_publisher(String, 'harness_check', 10)
node.create_timer(0.05, lambda: publisher.publish(String(data=os.environ['ROS_DOMAIN_ID'])))
try:
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.2)
except Exception:
    pass
"""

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


def test_child_process_joins_the_session_domain(ros_processes, ros_node, ros_domain_id):
    from std_msgs.msg import String

    child = ros_processes.start(sys.executable, '-c', PUBLISHER_CHILD, name='publisher')
    message = wait_for_message(ros_node, String, 'harness_check', TIMEOUT_SEC)
    assert message.data == str(ros_domain_id)
    assert ros_processes.stop(child) is not None
    assert child.poll() is not None


def test_child_environment_finds_both_packages(ros_env, ros_domain_id):
    assert ros_env['ROS_DOMAIN_ID'] == str(ros_domain_id)
    assert ros_env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    lookup = ('from ament_index_python.packages import get_package_share_directory as share\n'
              "print(share('prs3_calibration'))\nprint(share('prs3_calibration_msgs'))")
    completed = subprocess.run([sys.executable, '-c', lookup], env=ros_env, capture_output=True,
                               text=True, timeout=60, check=False)
    assert completed.returncode == 0, completed.stderr
    share_dirs = [Path(line) for line in completed.stdout.splitlines()]
    assert (share_dirs[0] / 'package.xml').is_file()
    assert (share_dirs[1] / 'msg' / 'SingularReading.msg').is_file()


def test_stop_kills_a_process_that_ignores_sigterm(ros_processes):
    child = ros_processes.start(sys.executable, '-c', IGNORES_TERM_CHILD, name='stubborn')
    wait_for_output(child, 'ready', TIMEOUT_SEC)
    assert ros_processes.stop(child, timeout_sec=0.5) == -signal.SIGKILL


def test_stop_all_terminates_processes(ros_processes):
    children = [ros_processes.start(sys.executable, '-c', 'import time; time.sleep(60)')
                for _ in range(2)]
    ros_processes.stop_all()
    assert [child.poll() for child in children] == [-signal.SIGTERM] * 2


@pytest.mark.parametrize('executable', ['driver_sim', 'detector', 'calibrator', 'prs3-calib'])
def test_console_scripts_are_installed(executable):
    assert ros_harness.resolve_executable(executable).is_file()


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
