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
Check that the core of prs3_calibration imports with ROS 2 made unimportable.

The core is every module of the package except the ``ros`` subpackage; it is discovered
from the package folder, so a new module is covered without editing this test.
"""

import json
from pathlib import Path
import subprocess
import sys

import prs3_calibration

# Runs in a fresh interpreter: block rclpy and the interface package, then import every core
# module and report, per module, the error (or None) and whether any ROS module got loaded.
SANDBOX = r"""
import importlib, importlib.abc, json, pkgutil, sys, traceback

BLOCKED = ('rclpy', 'prs3_calibration_msgs')

class BlockRos(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in BLOCKED:
            raise ImportError(f'{name} is blocked: the core must not import ROS')
        return None

sys.meta_path.insert(0, BlockRos())
try:
    import rclpy  # noqa: F401
    block_works = False
except ImportError:
    block_works = True

results = {}
for name in json.loads(sys.argv[1]):
    try:
        importlib.import_module(name)
        results[name] = None
    except Exception:
        results[name] = traceback.format_exc()
loaded = sorted(m for m in sys.modules if m.split('.')[0] in BLOCKED or m.startswith(
    'prs3_calibration.ros'))
print(json.dumps({'block_works': block_works, 'results': results, 'loaded': loaded}))
"""


def core_module_names():
    """Return the dotted names of the package and every core module, found on disk."""
    package_dir = Path(prs3_calibration.__file__).parent
    names = ['prs3_calibration']
    for path in sorted(package_dir.rglob('*.py')):
        relative = path.relative_to(package_dir).with_suffix('')
        if relative.parts[0] == 'ros' or relative.name == '__init__':
            continue
        names.append('.'.join(('prs3_calibration',) + relative.parts))
    return names


def test_core_module_discovery_finds_the_cli():
    names = core_module_names()
    assert 'prs3_calibration.apps.cli' in names
    assert not any(name.startswith('prs3_calibration.ros') for name in names)


def test_core_imports_without_rclpy():
    names = core_module_names()
    completed = subprocess.run(
        [sys.executable, '-c', SANDBOX, json.dumps(names)], capture_output=True, text=True,
        timeout=120, check=False)
    assert completed.returncode == 0, completed.stderr
    report = json.loads(completed.stdout.splitlines()[-1])

    assert report['block_works'], 'the sandbox failed to make rclpy unimportable'
    failures = {name: error for name, error in report['results'].items() if error}
    assert not failures, '\n'.join(f'{name}:\n{error}' for name, error in failures.items())
    assert report['loaded'] == [], f'core imports pulled in ROS modules: {report["loaded"]}'
    assert sorted(report['results']) == sorted(names)
