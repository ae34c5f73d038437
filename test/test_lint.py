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
Run the ament linters on the package, test and bench code, as `colcon test` would.

ament_flake8 and ament_pep257 run with their own ament configuration (line length 99, google
import order, single quotes). ament_copyright is not published on PyPI, so the copyright test
here checks what it checks for this project: every Python file starts with a copyright notice
followed by the Apache-2.0 header, and the license is declared identically everywhere.
"""

import ast
from pathlib import Path
import re
import xml.etree.ElementTree as ElementTree

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINTED = [ROOT / name for name in ('prs3_calibration', 'test', 'bench', 'launch', 'setup.py')]
LICENSE = 'Apache-2.0'

COPYRIGHT_NOTICE = re.compile(r'# Copyright (\d{4}|\d{4}-\d{4}) \S.*')
APACHE_2_HEADER = """#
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
# limitations under the License.""".splitlines()


def linted_paths():
    """Return the linted folders and files that exist (bench/ may not yet)."""
    return [str(path) for path in LINTED if path.exists()]


def python_files():
    """Return every Python file under the linted paths."""
    files = []
    for path in map(Path, linted_paths()):
        files.extend(sorted(path.rglob('*.py')) if path.is_dir() else [path])
    return files


def copyright_problem(text):
    """Return why ``text`` lacks the copyright and license header, or None if it has them."""
    lines = text.splitlines()
    if lines and lines[0].startswith('#!'):
        lines = lines[1:]
    notices = 0
    while notices < len(lines) and COPYRIGHT_NOTICE.fullmatch(lines[notices]):
        notices += 1
    if notices == 0:
        return 'no "# Copyright YEAR HOLDER" line at the top'
    header = lines[notices:notices + len(APACHE_2_HEADER)]
    if header != APACHE_2_HEADER:
        mismatch = next((i for i, (got, want) in enumerate(zip(header, APACHE_2_HEADER))
                         if got != want), len(header))
        return f'Apache-2.0 header differs at its line {mismatch + 1}'
    return None


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    from ament_flake8.main import main_with_errors

    rc, errors = main_with_errors(argv=linted_paths())
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


@pytest.mark.pep257
@pytest.mark.linter
def test_pep257():
    from ament_pep257.main import main

    assert main(argv=linted_paths()) == 0, 'Found docstring style errors (see output above)'


@pytest.mark.copyright
@pytest.mark.linter
def test_copyright():
    files = python_files()
    assert files, 'no Python files found to check'
    problems = {}
    for path in files:
        problem = copyright_problem(path.read_text(encoding='utf-8'))
        if problem:
            problems[str(path.relative_to(ROOT))] = problem
    assert not problems, 'Missing or wrong copyright/license header:\n' + '\n'.join(
        f'{name}: {problem}' for name, problem in sorted(problems.items()))


def test_copyright_check_rejects_a_wrong_header():
    good = '# Copyright 2026 The prs3_calibration authors\n' + '\n'.join(APACHE_2_HEADER)
    assert copyright_problem(good + '\n"""Doc."""\n') is None
    assert copyright_problem('#!/usr/bin/env python3\n' + good) is None
    assert copyright_problem('"""Doc."""\n') is not None
    assert copyright_problem(good.replace('Version 2.0', 'Version 3.0')) is not None
    assert copyright_problem(good.replace('# Copyright 2026 ', '# Copyright ')) is not None


@pytest.mark.copyright
@pytest.mark.linter
def test_license_is_declared_identically():
    declared = {}
    for package_xml in (ROOT / 'package.xml', ROOT / 'msg_defs' / 'package.xml'):
        licenses = [element.text for element in ElementTree.parse(package_xml).iter('license')]
        declared[str(package_xml.relative_to(ROOT))] = licenses
    setup_call = next(node for node in ast.walk(ast.parse((ROOT / 'setup.py').read_text()))
                      if isinstance(node, ast.Call) and getattr(node.func, 'id', '') == 'setup')
    declared['setup.py'] = [keyword.value.value for keyword in setup_call.keywords
                            if keyword.arg == 'license']
    assert declared == {name: [LICENSE] for name in declared}
