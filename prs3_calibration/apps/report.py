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

"""Text tables of calibration results for people: lengths in mm, angles in degrees."""

import math

import numpy as np
from prs3_calibration.core.model import ANGLE_PARAMETERS, PARAMETER_NAMES


def display_scale(name):
    """Return (factor, unit) turning parameter `name`'s SI value into its display unit."""
    if name in ANGLE_PARAMETERS:
        return 180.0 / math.pi, 'deg'
    return 1e3, 'mm'


def _value(number, width=13):
    return f'{number:{width}.6f}' if math.isfinite(number) else f'{number!s:>{width}}'


def parameter_table(estimate, std_dev, initial=None, truth=None, initial_label='nominal',
                    fixed=()):
    """
    Return a table (str) of the 12 parameters: initial, estimate +- std, true and error.

    All arguments are 12-vectors in PARAMETER_NAMES order, SI units (m, rad); `initial` and
    `truth` are optional columns (the error column needs `truth`). `fixed` names are marked.
    """
    estimate, std_dev = np.asarray(estimate, float), np.asarray(std_dev, float)
    header = f'{"parameter":<10} {"unit":<4}'
    if initial is not None:
        header += f' {initial_label:>13}'
    header += f' {"estimate":>13} {"+- std":>10}'
    if truth is not None:
        header += f' {"true":>13} {"error":>10} {"err/std":>7}'
    lines = [header, '-' * len(header)]
    for i, name in enumerate(PARAMETER_NAMES):
        factor, unit = display_scale(name)
        line = f'{name:<10} {unit:<4}'
        if initial is not None:
            line += ' ' + _value(factor * initial[i])
        held = name in fixed
        std_text = '(fixed)' if held else f'{factor * std_dev[i]:.2e}'
        line += f' {_value(factor * estimate[i])} {std_text:>10}'
        if truth is not None:
            error = estimate[i] - truth[i]
            ratio = ('' if held or not std_dev[i] > 0
                     else f'{error / std_dev[i]:+7.2f}')
            line += f' {_value(factor * truth[i])} {factor * error:+10.2e} {ratio:>7}'
        lines.append(line)
    return '\n'.join(lines)


def result_summary(result):
    """Return the fit figures of a CalibrationResult (str): RMS, conditioning, reference."""
    lines = [
        f'success: {result.success} ({result.message})',
        f'readings used: {result.readings_used}, iterations: {result.iterations}',
        f'RMS residual: {result.rms_residual * 1e6:.4g} um',
        f'condition number: {result.condition_number:.4g}',
        f'absolute reference: {result.reference}'
        + (f' ({result.reference_note})' if result.reference_note else ''),
        'model adequacy: ' + ('not tested (reading precision unknown)' if result.adequate is None
                              else f'{"adequate" if result.adequate else "INADEQUATE"} '
                                   f'(chi-square {result.chi2:.4g} for {result.dof} dof, '
                                   f'p = {result.adequacy_p_value:.3g})'),
    ]
    lines += [f'set aside: reading {index} (residual {residual * 1e6:+.1f} um)'
              for index, residual in result.excluded]
    lines += [f'warning: {warning}' for warning in result.warnings]
    return '\n'.join(lines)


def _error_scale(name, model):
    """Return (factor, unit) for an error of parameter `name`: um, or urad for angles."""
    return (1e6, 'urad') if model.unit_of(name) == 'rad' else (1e6, 'um')


def _cell(value, width, text=None):
    if text is not None:
        return f'{text:>{width}}'
    return f'{value:>{width}.3g}' if value is not None and math.isfinite(value) else \
        f'{"-":>{width}}'


def identifiable_error_table(outcomes):
    """
    Return a table (str) of the gauge-aligned identifiable parameter errors of each model.

    `outcomes` are ModelOutcome-like objects with `label`, `errors` ({name: error}, rad / m,
    or None without a fit) and `std` ({name: std} or {}); errors shown in um and urad, with
    error / std where the model reports a standard deviation for that parameter.
    """
    from prs3_calibration.core.extended_model import EXTENDED_MODEL

    names = next((list(o.errors) for o in outcomes if o.errors), [])
    header = f'{"parameter":<10} {"unit":<4}'
    for outcome in outcomes:
        header += f' {outcome.label + " error":>22} {"err/std":>7}'
    lines = [header, '-' * len(header)]
    for name in names:
        factor, unit = _error_scale(name, EXTENDED_MODEL)
        line = f'{name:<10} {unit:<4}'
        for outcome in outcomes:
            error = (outcome.errors or {}).get(name)
            std = (outcome.std or {}).get(name)
            # No ratio where the fit reports no finite spread (a rank-deficient fit: inf).
            ratio = (error / std if error is not None and std and math.isfinite(std)
                     else None)
            line += (' ' + _cell(None if error is None else factor * error, 22)
                     + ' ' + _cell(ratio, 7))
        lines.append(line)
    return '\n'.join(lines)


def _yes_no(value):
    return 'unknown' if value is None else ('yes' if value else 'NO')


def model_comparison_table(outcomes, before):
    """
    Return the side-by-side verdicts and pose errors (str) of the fitted models.

    `outcomes` ModelOutcome-like (label, success, kept, adequate, chi2_per_dof, pose); `before`
    the PoseError of the nominal parameters. Position errors are RMS (max) over the working
    space in um, absolute and gauge-aligned (best rigid alignment of the frames removed).
    """
    width = 26
    rows = [('', [o.label for o in outcomes])]
    rows.append(('calibrator answer', ['succeeded' if o.success else 'FAILED'
                                       for o in outcomes]))
    rows.append(('parameters kept', ['yes' if o.kept else 'no: previous kept'
                                     for o in outcomes]))
    rows.append(('chi2 / dof', [_cell(o.chi2_per_dof, 0).strip() for o in outcomes]))
    rows.append(('adequate (chi-square)', [_yes_no(o.adequate) for o in outcomes]))

    def microns(pose, rms, peak):
        if pose is None:
            return '-'
        return f'{getattr(pose, rms) * 1e6:.4g} ({getattr(pose, peak) * 1e6:.4g}) um'
    for title, rms, peak in (('after, absolute', 'rms_position', 'max_position'),
                             ('after, gauge-aligned', 'rms_position_aligned',
                              'max_position_aligned')):
        rows.append((title, [microns(o.pose, rms, peak) for o in outcomes]))
    lines = [f'{title:<24}' + ''.join(f'{cell:>{width}}' for cell in cells)
             for title, cells in rows]
    lines.insert(1, '-' * len(lines[0]))
    absolute = microns(before, 'rms_position', 'max_position')
    lines.append(f'{"before (nominal)":<24}{absolute:>{width}} absolute, '
                 f'{microns(before, "rms_position_aligned", "max_position_aligned")} '
                 'gauge-aligned')
    return '\n'.join(lines)
