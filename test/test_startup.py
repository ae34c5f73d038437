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

"""Test the nodes' start-up on malformed ROS arguments: a message and exit status 2."""

import pytest

STARTUP_SEC = 60.0

MALFORMED = [
    ('driver_sim', ['-p', 'rate_hz:=[1,'], "Couldn't parse parameter override rule: "
                                           "'-p rate_hz:=[1,'"),
    ('detector', ['-p', 'fit_drop'], "Couldn't parse parameter override rule: '-p fit_drop'"),
    ('calibrator', ['--params-file', '/no/such/params.yaml'], "Couldn't parse params file"),
]


def test_rcl_message_drops_the_c_source_positions():
    from prs3_calibration.ros.runner import rcl_message

    error = RuntimeError("failed to initialize rcl: Couldn't parse parameter override rule: "
                         "'-p a:=[1,'. Error: Error parsing an event, at /src/parse.c:935, "
                         'at /src/rcl/arguments.c:352')
    assert rcl_message(error) == "Couldn't parse parameter override rule: '-p a:=[1,'"


def test_init_reports_malformed_arguments_and_returns_false(capsys):
    from prs3_calibration.ros import runner

    assert runner.init('some_node', ['some_node', '--ros-args', '-p', 'x:=[1,']) is False
    assert ("some_node: invalid ROS arguments: Couldn't parse parameter override rule: "
            "'-p x:=[1,'") in capsys.readouterr().err


@pytest.mark.parametrize('executable, arguments, message', MALFORMED)
def test_malformed_ros_arguments_exit_2_with_a_message(ros_processes, executable, arguments,
                                                       message):
    process = ros_processes.start(executable, '--ros-args', *arguments)
    assert process.wait(STARTUP_SEC) == 2, ros_processes.report()
    output = process.output()
    assert f'{executable}: invalid ROS arguments: {message}' in output, output
    assert 'Traceback' not in output


def test_an_override_of_the_wrong_type_exits_2_naming_the_parameter(ros_processes):
    process = ros_processes.start('detector', '--ros-args', '-p', 'joint_names:=5')
    assert process.wait(STARTUP_SEC) == 2, ros_processes.report()
    output = process.output()
    assert 'detector: invalid parameter:' in output and 'joint_names' in output, output
    assert 'Traceback' not in output
