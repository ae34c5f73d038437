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

"""The README's layout section names every module of the package, under its folder."""

from pathlib import Path
import re

ROOT = Path(__file__).resolve().parents[1]


def _layout_block():
    text = (ROOT / 'README.md').read_text()
    section = text[text.index('\n## Layout'):]
    return section[section.index('```') + 3:section.index('```', section.index('```') + 3)]


def test_the_readme_layout_names_every_module_under_its_folder():
    block = _layout_block()
    folders = re.split(r'^  (\w+)/', block, flags=re.M)
    listed = {folders[i]: folders[i + 1] for i in range(1, len(folders) - 1, 2)}
    package = ROOT / 'prs3_calibration'
    actual = {path.name for path in package.iterdir()
              if path.is_dir() and (path / '__init__.py').exists()}
    assert set(listed) == actual, (sorted(listed), sorted(actual))
    for folder, text in listed.items():
        for module in sorted((package / folder).glob('*.py')):
            if module.name != '__init__.py':
                assert re.search(rf'\b{re.escape(module.name)}\b', text), \
                    f'README layout: {folder}/{module.name} not listed under {folder}/'
