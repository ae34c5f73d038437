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
Calibrate a real robot: detector and calibrator on the robot driver's joint states.

``ros2 launch prs3_calibration calibration.launch.py joint_states_topic:=/robot/joint_states
detector_params:=FILE calibrator_params:=FILE`` (defaults: ``joint_states`` and the installed
``config/detector.yaml``, ``config/calibrator.yaml``).
"""

from prs3_calibration.ros.launching import launch_description
from prs3_calibration.service.wiring import CALIBRATION_SYSTEM, JOINT_STATES_TOPIC


def generate_launch_description():
    """Return the launch description of the detector and the calibrator."""
    return launch_description(CALIBRATION_SYSTEM,
                              remap_arguments={JOINT_STATES_TOPIC: 'joint_states_topic'})
