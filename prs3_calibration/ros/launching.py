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
Launch descriptions of the package's systems, built from their one wiring.

``launch/demo.launch.py`` and ``launch/calibration.launch.py`` call
:func:`launch_description` with :data:`~prs3_calibration.service.wiring.DEMO_SYSTEM` and
:data:`~prs3_calibration.service.wiring.CALIBRATION_SYSTEM`, the descriptions the demo starts
too, so the demo and the launch files cannot drift apart. Each node's parameter file is a
launch argument ``<node>_params`` (default: the installed ``config/<node>.yaml``). Needs the
``launch`` and ``launch_ros`` packages of a ROS 2 install (not on PyPI).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from prs3_calibration.service.paths import config_file
from prs3_calibration.service.wiring import PACKAGE


def parameters_argument(node):
    """Return the name of the launch argument that holds `node`'s parameter file."""
    return f'{node.name}_params'


def launch_description(system, remap_arguments=None):
    """
    Return a LaunchDescription that starts every node of `system` as the demo does.

    `remap_arguments` {topic: argument name} adds a launch argument per topic (default: the
    topic itself) that every node's `topic` is remapped to, e.g. a robot's joint_states.
    """
    actions = []
    remappings = []
    for topic, argument in (remap_arguments or {}).items():
        actions.append(DeclareLaunchArgument(
            argument, default_value=topic, description=f'Topic the nodes use for {topic}'))
        remappings.append((topic, LaunchConfiguration(argument)))
    for node in system:
        argument = parameters_argument(node)
        actions.append(DeclareLaunchArgument(
            argument, default_value=str(config_file(node.parameters_file)),
            description=f'Parameter file of {node.name}'))
        actions.append(Node(
            package=PACKAGE, executable=node.executable, name=node.name, output='screen',
            parameters=[LaunchConfiguration(argument)] + ([node.parameters]
                                                          if node.parameters else []),
            remappings=list(node.remappings) + remappings))
    return LaunchDescription(actions)
