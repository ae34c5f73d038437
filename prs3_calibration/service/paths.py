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

"""Locate the package's configuration files and check output paths before any work."""

from pathlib import Path

PACKAGE = 'prs3_calibration'
_SOURCE_CONFIG = Path(__file__).resolve().parents[2] / 'config'


def config_file(name):
    """
    Return the path of config file `name` (e.g. 'nominal_robot.yaml').

    Looks in the installed ``share/prs3_calibration/config`` (found through the ament index,
    as ``ros2 run`` would), then in the source checkout's ``config/``. Raises
    FileNotFoundError naming both places when neither has it.
    """
    places = []
    try:
        from ament_index_python.packages import get_package_share_directory

        places.append(Path(get_package_share_directory(PACKAGE)) / 'config')
    except (ImportError, LookupError, OSError, ValueError):
        pass   # no ament index (AMENT_PREFIX_PATH unset) or not installed: source tree
    places.append(_SOURCE_CONFIG)
    for place in places:
        if (place / name).is_file():
            return place / name
    raise FileNotFoundError(f'config file {name!r} not found in ' + ', '.join(map(str, places)))


def checked_writable(path, what, create_folder=False):
    """
    Return `path` as a Path once a file can be written there, else raise ValueError.

    Probes by opening for append (an existing file is left as it is, a new one is removed
    again: it is written when the work is done). `what` names the file in the message.
    `create_folder`: create a missing parent folder first (otherwise a missing folder fails).
    """
    target = Path(path)
    if target.is_dir():
        raise ValueError(f'{what} {path} is a directory; give a file name')
    if create_folder:
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ValueError(f'{what}: cannot create folder {target.parent}: '
                             f'{error.strerror}') from None
    existed = target.exists()
    try:
        with open(target, 'a'):
            pass
    except OSError as error:
        raise ValueError(f'cannot write {what} {path}: {error.strerror}') from None
    if not existed:
        target.unlink()
    return target
