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

"""Check that the prs3_calibration_msgs interfaces work through rclpy on an isolated domain."""

import numpy as np
from ros_harness import call_service
from ros_harness import wait_for_message
from ros_harness import wait_for_service

TIMEOUT_SEC = 10.0
PARAMETER_NAMES = ['alpha', 'beta', 'r_p', 'l1', 'l2', 'l3', 'gamma1', 'gamma2', 'gamma3',
                   'd01', 'd02', 'd03']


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


def test_kinematic_parameters_follow_the_parameter_vector_order():
    from prs3_calibration_msgs.msg import KinematicParameters as KinematicParametersMsg

    # Scalars keep their name, 3-arrays expand to name1..name3: the result must be k's order.
    flattened = []
    for field, field_type in KinematicParametersMsg.get_fields_and_field_types().items():
        if field_type == 'double':
            flattened.append(field)
        else:
            assert field_type == 'double[3]', field
            flattened.extend(f'{field}{joint}' for joint in (1, 2, 3))
    assert flattened == PARAMETER_NAMES


def test_message_fields_match_the_ros_contract():
    from prs3_calibration_msgs.msg import CalibrationProgress
    from prs3_calibration_msgs.msg import SingularReading
    from prs3_calibration_msgs.srv import Calibrate

    assert SingularReading.get_fields_and_field_types() == {
        'header': 'std_msgs/Header', 'released_joint': 'uint8', 'position': 'double[3]',
        'fit_rms': 'double', 'samples_used': 'uint32', 'peak_std': 'double',
        'sequence': 'uint64'}
    assert list(CalibrationProgress.get_fields_and_field_types()) == [
        'header', 'state', 'readings', 'iteration', 'cost', 'rms_residual', 'message']
    assert Calibrate.Request.get_fields_and_field_types() == {
        'fixed_parameters': 'sequence<string>', 'exclude_readings': 'sequence<uint32>',
        'reference_file': 'string', 'references': 'string', 'model': 'string'}
    assert list(Calibrate.Response.get_fields_and_field_types()) == [
        'success', 'message', 'parameters', 'std_dev', 'rms_residual', 'condition_number',
        'iterations', 'readings_used', 'absolute_reference', 'reference_note', 'model',
        'adequate', 'chi2_per_dof', 'extended_parameters', 'extended_std_dev']


def test_extended_parameters_round_trip_in_the_extended_name_order():
    from prs3_calibration.core.extended_model import ExtendedParameters
    from prs3_calibration.ros.interface import extended_message, extended_vector

    vector = ExtendedParameters.nominal().as_vector() + np.linspace(1e-4, 3.6e-3, 36)
    robot = ExtendedParameters.from_vector(vector)
    message = extended_message(robot)
    assert np.array_equal(extended_vector(message), vector)
    # Field by field: branch 2's rail point is a[3:6], its yaw the second yaw, and so on.
    assert np.array_equal(message.a[3:6], robot.a[1])
    assert np.array_equal(message.p[6:9], robot.p[2])
    assert message.yaw[1] == robot.yaw[1] and message.d0[2] == robot.d0[2]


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
