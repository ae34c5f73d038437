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
The launch files and the demo start the same wiring; executables where ``ros2 run`` looks.

The wiring checks always run. The launch descriptions themselves are built only where the
``launch`` and ``launch_ros`` packages import (a ROS 2 install; they are not on PyPI): there
the test is skipped with that reason, and says so in pytest's summary.
"""

import ast
import importlib.util
from pathlib import Path
import subprocess
import sys

from prs3_calibration.apps import demo
from prs3_calibration.service import wiring
import pytest

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILES = {'demo.launch.py': 'DEMO_SYSTEM', 'calibration.launch.py': 'CALIBRATION_SYSTEM'}
EXECUTABLES = ('driver_sim', 'detector', 'calibrator', 'prs3-calib')


def console_scripts():
    """Return the console script names declared in setup.py."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return {entry.value.split('=')[0].strip() for entry in value.elts}
    raise AssertionError('setup.py declares no console_scripts')


@pytest.mark.parametrize('file_name, system', LAUNCH_FILES.items())
def test_launch_files_start_a_system_of_the_wiring(file_name, system):
    tree = ast.parse((ROOT / 'launch' / file_name).read_text())
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                and node.module == 'prs3_calibration.service.wiring' for alias in node.names}
    assert system in imported
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)
             and getattr(node.func, 'id', None) == 'launch_description']
    assert len(calls) == 1 and calls[0].args[0].id == system


def test_the_demo_starts_the_demo_system():
    source = Path(demo.__file__).read_text()
    assert 'DEMO_SYSTEM' in source and 'start_node(' in source
    names = [node.name for node in wiring.DEMO_SYSTEM]
    assert sorted(names) == ['calibrator', 'detector', 'driver_sim']
    driver = next(node for node in wiring.DEMO_SYSTEM if node.name == 'driver_sim')
    # The plan starts only once the detector's joint_states subscription has matched.
    assert driver.parameters['auto_start'] is True and driver.parameters['min_subscribers'] >= 1
    assert [node.name for node in wiring.CALIBRATION_SYSTEM] == ['calibrator', 'detector']


def test_every_wired_node_has_its_executable_and_parameter_file():
    scripts = console_scripts()
    for node in wiring.DEMO_SYSTEM + wiring.CALIBRATION_SYSTEM:
        assert node.executable in scripts
        assert (ROOT / 'config' / node.parameters_file).is_file()


def test_ros_arguments_follow_the_wiring():
    detector = next(node for node in wiring.DEMO_SYSTEM if node.name == 'detector')
    arguments = wiring.ros_arguments(detector, '/p/detector.yaml', {'max_gap': 0.1})
    assert arguments == ['--ros-args', '-r', '__node:=detector', '--params-file',
                         '/p/detector.yaml', '-p', 'executor:=events', '-p', 'max_gap:=0.1']


def test_setup_installs_the_launch_files():
    setup = (ROOT / 'setup.py').read_text()
    assert "'/launch', glob('launch/*.launch.py')" in setup
    assert sorted(path.name for path in (ROOT / 'launch').glob('*.launch.py')) == sorted(
        LAUNCH_FILES)


def _launch_importable():
    return all(importlib.util.find_spec(name) is not None for name in ('launch', 'launch_ros'))


@pytest.mark.skipif(not _launch_importable(),
                    reason='launch/launch_ros do not import here (not on PyPI; a ROS 2 install '
                           'has them): launch descriptions NOT tested')
@pytest.mark.parametrize('file_name, system', LAUNCH_FILES.items())
def test_launch_descriptions_start_the_wired_nodes(file_name, system):
    from launch_ros.actions import Node

    spec = importlib.util.spec_from_file_location('launch_file', ROOT / 'launch' / file_name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    nodes = [entity for entity in description.entities if isinstance(entity, Node)]
    wired = getattr(wiring, system)
    assert [node.node_executable for node in nodes] == [node.executable for node in wired]
    arguments = {entity.name for entity in description.entities if hasattr(entity, 'name')
                 and not isinstance(entity, Node)}
    assert {f'{node.name}_params' for node in wired} <= arguments


# -- where `ros2 run` looks ---------------------------------------------------------------------

def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    text = (ROOT / 'setup.cfg').read_text()
    assert 'script_dir=$base/lib/prs3_calibration' in text
    assert 'install_scripts=$base/lib/prs3_calibration' in text


@pytest.mark.parametrize('executable', EXECUTABLES)
def test_executables_are_in_the_prefix_lib_folder(executable):
    installed = Path(sys.prefix) / 'lib' / 'prs3_calibration' / executable
    assert installed.is_file(), f'{installed} missing: run bash scripts/bootstrap.sh'
    assert installed.resolve() == (Path(sys.prefix) / 'bin' / executable).resolve()


def test_an_executable_of_the_lib_folder_runs():
    command = Path(sys.prefix) / 'lib' / 'prs3_calibration' / 'prs3-calib'
    completed = subprocess.run([str(command), '--help'], capture_output=True, text=True,
                               timeout=120, check=False)
    assert completed.returncode == 0, completed.stderr
    assert 'usage: prs3-calib' in completed.stdout
