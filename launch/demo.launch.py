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
The simulated robot, wired as ``prs3-calib demo`` wires it: driver_sim, detector, calibrator.

``ros2 launch prs3_calibration demo.launch.py`` (arguments ``driver_sim_params:=FILE``,
``detector_params:=FILE``, ``calibrator_params:=FILE``). The driver runs its plan once the
detector is heard; then ``ros2 service call /calibrate prs3_calibration_msgs/srv/Calibrate``.
"""

from prs3_calibration.ros.launching import launch_description
from prs3_calibration.service.wiring import DEMO_SYSTEM


def generate_launch_description():
    """Return the launch description of the simulated system."""
    return launch_description(DEMO_SYSTEM)
