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
How the three nodes are wired (rclpy-free).

Node and executable names, topic and service names, which parameter file each node reads,
and the two systems that run them.

One description read by the demo (:mod:`prs3_calibration.apps.demo`), the launch files
(``launch/*.launch.py``) and the tests, so they cannot drift apart. Names are relative, so a
namespace (``__ns``) or a remapping applies to all of them. The QoS profiles and message
conversions that go with these names are in :mod:`prs3_calibration.ros.interface`.
"""

from dataclasses import dataclass, field

PACKAGE = 'prs3_calibration'

# Topics and services (relative names).
JOINT_STATES_TOPIC = 'joint_states'
READINGS_TOPIC = 'singular_readings'
EVENTS_TOPIC = 'driver_sim/events'
PROGRESS_TOPIC = 'calibration/progress'
PARAMETERS_TOPIC = 'calibration/parameters'
EXTENDED_PARAMETERS_TOPIC = 'calibration/extended_parameters'
RUN_PLAN_SERVICE = 'run_plan'
CALIBRATE_SERVICE = 'calibrate'
CLEAR_READINGS_SERVICE = 'clear_readings'
#: Names of joints 0, 1, 2 in sensor_msgs/JointState (driver_sim and detector defaults).
DEFAULT_JOINT_NAMES = ('joint_0', 'joint_1', 'joint_2')


@dataclass(frozen=True)
class NodeLaunch:
    """
    One node of a system: its executable, node name and installed parameter file.

    `parameters_file` is a file name under the package's ``config/``; `remappings` are
    (from, to) topic names; `parameters` {name: value} override the file.
    """

    executable: str
    name: str
    parameters_file: str
    remappings: tuple = ()
    parameters: dict = field(default_factory=dict)


DRIVER_SIM = NodeLaunch('driver_sim', 'driver_sim', 'driver_sim.yaml')
DETECTOR = NodeLaunch('detector', 'detector', 'detector.yaml')
CALIBRATOR = NodeLaunch('calibrator', 'calibrator', 'calibrator.yaml')

#: The simulated robot: driver_sim -> joint_states -> detector -> singular_readings ->
#: calibrator. The driver runs its plan at start-up, once its joint_states publisher has
#: matched the detector (so the first release is heard); the demo also starts it only when
#: the calibrator and the detector are up. The events executor takes ~4x less CPU per message
#: in the detector: headroom on a loaded machine and for streams above 1 kHz.
DEMO_SYSTEM = (
    CALIBRATOR,
    NodeLaunch('detector', 'detector', 'detector.yaml', parameters={'executor': 'events'}),
    NodeLaunch('driver_sim', 'driver_sim', 'driver_sim.yaml',
               parameters={'auto_start': True, 'min_subscribers': 1}),
)

#: A real robot: its driver publishes ``joint_states`` (calibration.launch.py remaps it with
#: its argument `joint_states_topic`); the detector and the calibrator come from this package.
CALIBRATION_SYSTEM = (CALIBRATOR, DETECTOR)


def ros_arguments(node, parameters_file=None, overrides=None):
    """
    Return the ``--ros-args`` command-line arguments that start `node` as a launch file would.

    `parameters_file`: path of its parameter file (None: none); `overrides` {name: value} are
    applied after `node.parameters`, both after the file.
    """
    arguments = ['--ros-args', '-r', f'__node:={node.name}']
    if parameters_file is not None:
        arguments += ['--params-file', str(parameters_file)]
    for source, target in node.remappings:
        arguments += ['-r', f'{source}:={target}']
    for key, value in {**node.parameters, **(overrides or {})}.items():
        arguments += ['-p', f'{key}:={value}']
    return arguments
