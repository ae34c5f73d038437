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
Which kinematic model a calibration request fits, and the ``auto`` choice between them.

``auto`` fits the 12-parameter model first; only when the chi-square test finds it inadequate
and the readings identify the extended model (core.identifiability) is the extended model
fitted too. The simplest adequate model is returned, with both chi-square per degree of
freedom in the note (docs/design.md section 8).
"""

from types import SimpleNamespace

import numpy as np
from prs3_calibration.core.calibration import CalibrationError
from prs3_calibration.core.extended_model import ExtendedParameters
from prs3_calibration.core.identifiability import identifiability
from prs3_calibration.core.kinematics import KinematicsError

#: Models a request or the node's `model` parameter may name.
MODEL_CHOICES = ('12', 'extended', 'auto')


def request_model(requested, default):
    """
    Return the model a request fits: `requested`, or `default` (the node's) when empty.

    Raise ValueError naming the field and the accepted names for anything else.
    """
    name = str(requested or default)
    if name not in MODEL_CHOICES:
        raise ValueError(f'request model: unknown model {requested!r}; accepted: '
                         "'' (the node's model parameter), "
                         + ', '.join(repr(n) for n in MODEL_CHOICES))
    return name


def start_for(model, current):
    """
    Return the initial parameters of a `model` ('12' or 'extended') fit from `current`.

    A 12-parameter fit from extended parameters starts at their nearest 12-parameter robot
    (a start only); the extended fit embeds a 12-parameter start itself.
    """
    if model == '12' and isinstance(current, ExtendedParameters):
        return current.approximate_12()
    return current


def identifies_extended(readings, params):
    """Return True when the releases of `readings` identify the extended model at `params`."""
    plan = SimpleNamespace(
        released=np.array([r.released for r in readings], dtype=int),
        q_locked=np.array([r.q_locked for r in readings], dtype=float).reshape(-1, 2))
    try:
        return identifiability(plan, params, model='extended').ok
    except (KinematicsError, ValueError, ArithmeticError):
        return False


def _chi2(result):
    return f'{result.chi2_per_dof:.4g}' if result.adequate is not None else 'unknown'


def solve_model(solve, readings, current, settings, model, progress=None):
    """
    Fit `model` ('12', 'extended' or 'auto') with ``solve(readings, initial, settings, ...)``.

    Return (result, note): note is '' unless ``auto`` compared models or kept to one, then it
    says why. Raise CalibrationError as `solve` does.
    """
    if model != 'auto':
        return solve(readings, start_for(model, current), settings, progress=progress,
                     model=model), ''
    simple = solve(readings, start_for('12', current), settings, progress=progress, model='12')
    if simple.adequate is None:
        return simple, ('auto: kept the 12-parameter model: the reading precision is unknown, '
                        'so its adequacy cannot be tested')
    if simple.success and simple.adequate:
        return simple, (f'auto: the 12-parameter model is adequate (chi2/dof '
                        f'{_chi2(simple)}); the extended model was not fitted')
    if not identifies_extended(readings, simple.parameters):
        return simple, (f'auto: the 12-parameter model is inadequate (chi2/dof '
                        f'{_chi2(simple)}) but the readings do not identify the extended '
                        'model; use a plan with more distinct locked levels')
    try:
        extended = solve(readings, current, settings, progress=progress, model='extended')
    except CalibrationError as error:
        return simple, (f'auto: the 12-parameter model is inadequate (chi2/dof '
                        f'{_chi2(simple)}); the extended fit failed: {error}')
    comparison = f'chi2/dof 12-parameter {_chi2(simple)}, extended {_chi2(extended)}'
    if extended.success and extended.adequate:
        return extended, ('auto: chose the extended model, the simplest adequate one '
                          f'({comparison})')
    better = (extended if extended.success and extended.chi2_per_dof < simple.chi2_per_dof
              else simple)
    which = 'extended' if better is extended else '12-parameter'
    return better, (f'auto: neither model is adequate ({comparison}); returned the '
                    f'{which} model, the better fit')
