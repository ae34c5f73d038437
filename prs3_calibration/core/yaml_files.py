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

"""Read and write the package's YAML files (parameters, plans) with messages naming the file."""

from pathlib import Path

import yaml


def read_yaml(path, what):
    """
    Return the data of the YAML file `path`, else raise ValueError naming it.

    `what` names the kind of file in the message ('parameter', 'plan').
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ValueError(f'cannot read {what} file {path}: {error.strerror}') from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f'{path}: not valid YAML: {error}') from None


def write_yaml(path, header, data, **dump_options):
    """Write `data` to the YAML file `path` after the comment line(s) `header`, keys in order."""
    Path(path).write_text(header + yaml.safe_dump(data, sort_keys=False, **dump_options))
