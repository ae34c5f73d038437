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
Environment checks: the ROS 2 installation works here (rclpy, rosidl, DDS on the session domain).

These tests exercise rclpy and the generated interface code rather than this package's logic:
a message and a service round trip through DDS, child processes joining the session's domain
and finding both packages, the console scripts installed. A failure here points at the
environment (``make bootstrap``, the wheels, the network), not at the package. They carry the
``environment`` marker: ``pytest -m environment`` runs only them, ``-m "not environment"``
the rest.
"""

from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
import ros_harness
from ros_harness import call_service, wait_for_message, wait_for_service

pytestmark = pytest.mark.environment

TIMEOUT_SEC = 10.0
PARAMETER_NAMES = ['alpha', 'beta', 'r_p', 'l1', 'l2', 'l3', 'gamma1', 'gamma2', 'gamma3',
                   'd01', 'd02', 'd03']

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


def test_singular_reading_round_trip(ros_node):
    from prs3_calibration_msgs.msg import SingularReading

    sent = SingularReading()
    sent.header.stamp.sec = 12
    sent.header.stamp.nanosec = 345_000_000
    sent.header.frame_id = 'base'
    sent.released_joint = 2
    sent.position = [0.251, 0.262, 0.3017]
    sent.fit_rms = 2.5e-7
    sent.samples_used = 17

    publisher = ros_node.create_publisher(SingularReading, 'singular_readings', 10)
    # Publish until the subscription, created inside wait_for_message, has matched and received.
    timer = ros_node.create_timer(0.05, lambda: publisher.publish(sent))
    received = wait_for_message(ros_node, SingularReading, 'singular_readings', TIMEOUT_SEC)
    ros_node.destroy_timer(timer)

    assert received.header.stamp.sec == 12
    assert received.header.stamp.nanosec == 345_000_000
    assert received.header.frame_id == 'base'
    assert received.released_joint == 2
    np.testing.assert_array_equal(received.position, sent.position)
    assert received.fit_rms == sent.fit_rms
    assert received.samples_used == 17


def test_progress_states_are_distinct_constants():
    from prs3_calibration_msgs.msg import CalibrationProgress

    names = ['IDLE', 'COLLECTING', 'RUNNING', 'SUCCEEDED', 'FAILED']
    values = [getattr(CalibrationProgress, name) for name in names]
    assert len(set(values)) == len(names)


def test_calibrate_service_stub(ros_node):
    from prs3_calibration_msgs.srv import Calibrate

    requests = []

    def serve(request, response):
        requests.append(list(request.fixed_parameters))
        response.success = True
        response.message = 'stub'
        response.parameters.r_p = 0.1
        response.parameters.d0 = [0.1, 0.11, 0.12]
        response.std_dev.d0 = [1e-6, 2e-6, 3e-6]
        response.rms_residual = 1e-7
        response.condition_number = 250.0
        response.iterations = 7
        response.readings_used = 24
        return response

    ros_node.create_service(Calibrate, 'calibrate', serve)
    client = wait_for_service(ros_node, Calibrate, 'calibrate', TIMEOUT_SEC)
    fixed = [PARAMETER_NAMES[0], PARAMETER_NAMES[-1]]
    response = call_service(ros_node, client, Calibrate.Request(fixed_parameters=fixed),
                            TIMEOUT_SEC)

    assert requests == [fixed]
    assert response.success
    assert response.message == 'stub'
    assert response.parameters.r_p == 0.1
    np.testing.assert_array_equal(response.parameters.d0, [0.1, 0.11, 0.12])
    np.testing.assert_array_equal(response.std_dev.d0, [1e-6, 2e-6, 3e-6])
    assert (response.rms_residual, response.condition_number) == (1e-7, 250.0)
    assert (response.iterations, response.readings_used) == (7, 24)


def test_node_runs_on_the_session_domain(ros_node, ros_domain_id):
    assert ros_node.context.get_domain_id() == ros_domain_id
    assert 1 <= ros_domain_id <= 101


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


@pytest.mark.parametrize('executable', ['driver_sim', 'detector', 'calibrator', 'prs3-calib'])
def test_console_scripts_are_installed(executable):
    assert ros_harness.resolve_executable(executable).is_file()
