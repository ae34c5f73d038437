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

"""Locate the package's configuration files (installed share directory, or the checkout)."""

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
