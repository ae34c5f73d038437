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

"""Install the ament_python package prs3_calibration (colcon, pip or setuptools)."""

from glob import glob
import os

from setuptools import find_packages
from setuptools import setup

package_name = 'prs3_calibration'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=[package_name, package_name + '.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', [f for f in glob('config/*') if os.path.isfile(f)]),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='The prs3_calibration authors',
    maintainer_email='prs3-calibration@example.com',
    description='Self-calibration of 3-PRS parallel manipulators through direct kinematic '
                'singularities, from actuator encoders alone.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'driver_sim = prs3_calibration.ros.driver_sim:main',
            'detector = prs3_calibration.ros.detector:main',
            'calibrator = prs3_calibration.ros.calibrator:main',
            'prs3-calib = prs3_calibration.apps.cli:main',
        ],
    },
)
