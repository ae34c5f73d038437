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
What one calibration request asks for, checked: held parameters, references, readings left out.

Readings are named by their *reading number*, the 1-based position in the dataset as loaded
(see :mod:`prs3_calibration.service.dataset`), in requests and in messages alike. Every error
names the request field and the accepted values.
"""

import os
import tempfile

from prs3_calibration.core.kinematics import KinematicsError
from prs3_calibration.core.references import load_references
from prs3_calibration.core.singularity import solve_folds


def request_settings(settings, fixed=(), reference_file='', references=''):
    """
    Return `settings` (SolveSettings) with this request's choices; raise ValueError.

    `fixed` replaces the held parameters when not empty. `reference_file` (a path) or
    `references` (the same YAML inline) replaces the node's references; giving both is an
    error.
    """
    if reference_file and references:
        raise ValueError('request reference_file and references: give at most one of them '
                         '(a file path, or the same YAML inline)')
    if fixed:
        try:
            settings = settings.with_fixed(list(fixed))
        except ValueError as error:
            raise ValueError(f'request fixed_parameters: {error}') from None
    if reference_file:
        try:
            loaded = load_references(reference_file)
        except ValueError as error:
            raise ValueError(f'request reference_file: {error}') from None
        return _with_references(settings, loaded, reference_file)
    if references:
        loaded = inline_references(references)
        return _with_references(settings, loaded, 'the request (inline references)')
    return settings


def _with_references(settings, loaded, source):
    from prs3_calibration.service.solve import solve_settings

    return solve_settings(settings.fixed, source, settings.noise_std, settings.max_iterations,
                          loaded=loaded)


def inline_references(text):
    """
    Return (priors, references) of reference YAML given inline; raise ValueError naming the field.

    The layout is that of a reference file (:func:`load_references`).
    """
    descriptor, path = tempfile.mkstemp(prefix='references-', suffix='.yaml')
    try:
        with os.fdopen(descriptor, 'w') as stream:
            stream.write(text)
        return load_references(path)
    except ValueError as error:
        raise ValueError('request references: ' + str(error).replace(path, 'inline YAML')
                         .replace('reference file inline YAML', 'inline YAML')) from None
    finally:
        os.unlink(path)


def select_readings(stored, exclude=()):
    """
    Return (readings, numbers): the Readings of `stored` left after `exclude`, and theirs.

    `stored` are StoredReading in dataset order; `exclude` reading numbers (1-based), each
    at most once; an unknown number raises ValueError naming the field and the range.
    """
    count = len(stored)
    excluded = set()
    for number in exclude:
        number = int(number)
        if not 1 <= number <= count:
            raise ValueError(f'request exclude_readings: reading number {number} does not exist '
                             f"(accepted: 1 to {count}, the dataset's reading numbers)")
        if number in excluded:
            raise ValueError(f'request exclude_readings: reading number {number} is named twice')
        excluded.add(number)
    numbers = [n for n in range(1, count + 1) if n not in excluded]
    return [stored[n - 1].reading() for n in numbers], numbers


def unproducible_numbers(parameters, readings, numbers):
    """Return the reading numbers whose singular reading `parameters` cannot produce."""
    bad = []
    for reading, number in zip(readings, numbers):
        try:
            solve_folds(parameters, reading.released, reading.q_locked)
        except (KinematicsError, ValueError, ArithmeticError):
            bad.append(number)
    return bad


def exclusion_hint(bad):
    """Return the sentence that names readings the model cannot produce and how to leave out."""
    listed = ', '.join(str(n) for n in bad)
    return (f'reading number(s) {listed} of the dataset cannot be produced by the model from '
            f'the initial parameters; leave them out with the request field exclude_readings: '
            f'[{listed}] (they stay in the dataset)')
