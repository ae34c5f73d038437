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

"""Check the prs3_calibration_msgs interfaces against the ROS contract and the core's order."""

import numpy as np

PARAMETER_NAMES = ['alpha', 'beta', 'r_p', 'l1', 'l2', 'l3', 'gamma1', 'gamma2', 'gamma3',
                   'd01', 'd02', 'd03']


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
