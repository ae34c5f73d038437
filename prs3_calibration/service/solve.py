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
One calibration as the calibrator node runs it, shared with the offline ``prs3-calib solve``.

The node and the command line both build :class:`SolveSettings` with :func:`solve_settings`,
run :func:`solve` and write the result with :func:`write_calibrated_yaml`, so solving a saved
dataset offline with the same settings and initial parameters reproduces the node's result
bit for bit.
"""

from dataclasses import dataclass, field
import datetime
import math
import os
from pathlib import Path

import numpy as np
from prs3_calibration.core.calibration import calibrate, DEFAULT_HEIGHT_PRIOR_STD
from prs3_calibration.core.extended_model import BRANCH_FIELDS, ExtendedParameters
from prs3_calibration.core.model import parameter_index, PARAMETER_NAMES
from prs3_calibration.core.references import describe_references, HeightReference
from prs3_calibration.core.references import load_references

#: LM iterations (Jacobian evaluations) allowed per calibration.
DEFAULT_MAX_ITERATIONS = 100


@dataclass(frozen=True)
class SolveSettings:
    """
    How to calibrate: held parameters, absolute references, encoder noise.

    `fixed` names parameters held at the initial values; `priors` {name: (value, std)} and
    `references` (HeightReference / PointReference items) come from `reference_file`;
    `noise_std` is the encoder noise (m) or None when unknown (the covariance is then scaled by
    the fit's chi-square).
    `height_prior_std` (m, default 1 mm; None: not held) is the tolerance to which the initial
    parameters' common height is held when no absolute reference fixes it.
    """

    fixed: tuple = ()
    priors: dict = field(default_factory=dict)
    references: tuple = ()
    noise_std: float = None
    reference_file: str = None
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    height_prior_std: float = DEFAULT_HEIGHT_PRIOR_STD

    def with_fixed(self, fixed):
        """Return these settings with `fixed` (names, validated) held instead."""
        return solve_settings(fixed, self.reference_file, self.noise_std, self.max_iterations,
                              loaded=(self.priors, self.references),
                              height_prior_std=self.height_prior_std)

    def describe(self):
        """Return a one-line description (held parameters, reference, noise)."""
        parts = [f'fixed: {", ".join(self.fixed) if self.fixed else "none"}']
        if self.priors:
            parts.append('priors: ' + ', '.join(
                f'{name} = {value:.9g} +- {std:.3g}' for name, (value, std)
                in self.priors.items()))
        if self.references:
            parts.append(describe_references(self.references))
        if self.reference_file:
            parts.append(f'from {self.reference_file}')
        parts.append('encoder noise: ' + ('unknown (covariance scaled by the fit)'
                                          if self.noise_std is None
                                          else f'{self.noise_std:.3g} m'))
        return '; '.join(parts)


def checked_fixed(names, what='fixed parameters'):
    """Return `names` as a tuple of distinct known parameter names, else raise ValueError."""
    names = tuple(names)
    for name in names:
        if not isinstance(name, str):
            raise ValueError(f'{what}: expected parameter names, got {name!r}')
        try:
            parameter_index(name)
        except ValueError:
            raise ValueError(f'{what}: unknown parameter {name!r}; accepted: '
                             f'{" ".join(PARAMETER_NAMES)}') from None
    if len(set(names)) != len(names):
        raise ValueError(f'{what}: a parameter is named twice: {" ".join(names)}')
    return names


def solve_settings(fixed=(), reference_file=None, noise_std=None,
                   max_iterations=DEFAULT_MAX_ITERATIONS, loaded=None,
                   height_prior_std=DEFAULT_HEIGHT_PRIOR_STD):
    """
    Return validated :class:`SolveSettings`; raise ValueError with a clear message.

    `reference_file`: YAML for :func:`prs3_calibration.core.calibration.load_references` (None or
    '' for none). `noise_std`: encoder noise (m), > 0, or None / 0 for unknown.
    `max_iterations` >= 1. `loaded` (priors, references) skips reading the file again.
    `height_prior_std`: tolerance (m, > 0) of the held common height without an absolute
    reference, default 1 mm; None or 0: not held.
    """
    fixed = checked_fixed(fixed)
    if noise_std is not None:
        noise_std = float(noise_std)
        if not math.isfinite(noise_std) or noise_std < 0.0:
            raise ValueError(f'noise_std must be >= 0 m (0: unknown), got {noise_std!r}')
        noise_std = noise_std or None
    if (isinstance(max_iterations, bool) or not isinstance(max_iterations, int)
            or max_iterations < 1):
        raise ValueError(f'max_iterations must be an integer >= 1, got {max_iterations!r}')
    if height_prior_std is not None:
        try:
            height_prior_std = float(height_prior_std)
        except (TypeError, ValueError):
            raise ValueError(f'height_prior_std must be >= 0 m (0: not held), got '
                             f'{height_prior_std!r}') from None
        if not math.isfinite(height_prior_std) or height_prior_std < 0.0:
            raise ValueError(f'height_prior_std must be >= 0 m (0: not held), got '
                             f'{height_prior_std!r}')
        height_prior_std = height_prior_std or None
    reference_file = str(reference_file) if reference_file else None
    if loaded is not None:
        priors, references = loaded
    elif reference_file:
        priors, references = load_references(reference_file)
    else:
        priors, references = {}, []
    return SolveSettings(fixed, dict(priors), tuple(references), noise_std, reference_file,
                         max_iterations, height_prior_std)


def solve(readings, initial, settings, progress=None, model='12'):
    """
    Calibrate `readings` from `initial` (parameters of either model) with `settings`.

    `model` '12' or 'extended' is the model fitted (see core.calibration.calibrate).

    Return the :class:`prs3_calibration.core.calibration.CalibrationResult`; raise
    CalibrationError when the inputs cannot be calibrated. `progress(iteration, cost, rms)`
    is called once per LM iteration.
    """
    return calibrate(readings, initial, fixed=settings.fixed, priors=settings.priors,
                     references=settings.references, noise_std=settings.noise_std,
                     progress=progress, max_iterations=settings.max_iterations,
                     height_prior_std=settings.height_prior_std, model=model)


def parameter_layout(vector):
    """Return a 12-vector (PARAMETER_NAMES order) in the YAML layout alpha .. d0."""
    v = [float(x) for x in np.asarray(vector, dtype=float)]
    return {'alpha': v[0], 'beta': v[1], 'r_p': v[2], 'l': v[3:6], 'gamma': v[6:9],
            'd0': v[9:12]}


def std_dev_layout(parameters, std_dev):
    """Return `std_dev` in the YAML layout of `parameters`' model (rad, m)."""
    if not isinstance(parameters, ExtendedParameters):
        return parameter_layout(std_dev)
    rows = np.asarray(std_dev, dtype=float).reshape(3, -1)
    branches = []
    for row in rows:
        branch, start = {}, 0
        for name, size in BRANCH_FIELDS:
            values = [float(x) for x in row[start:start + size]]
            branch[name] = values if size == 3 else values[0]
            start += size
        branches.append(branch)
    return {'model': 'extended', 'branches': branches}


def std_dev_vector(layout):
    """Return the std-dev vector (12 or 36, the model's name order) of a YAML layout."""
    if isinstance(layout, dict) and layout.get('model') == 'extended':
        return np.array([value for branch in layout['branches'] for name, size in BRANCH_FIELDS
                         for value in (branch[name] if size == 3 else [branch[name]])],
                        dtype=float)
    return np.array([layout['alpha'], layout['beta'], layout['r_p'], *layout['l'],
                     *layout['gamma'], *layout['d0']], dtype=float)


def result_metadata(result, settings, dataset=None, initial_source=None, date=None):
    """Return the ``calibration`` metadata block of a calibrated YAML (plain types, SI)."""
    date = date or datetime.datetime.now(datetime.timezone.utc)
    return {
        'date': date.isoformat(timespec='seconds'),
        'source_dataset': str(Path(dataset).resolve()) if dataset else None,
        'initial_parameters': str(initial_source) if initial_source else None,
        'readings_used': int(result.readings_used),
        'success': bool(result.success),
        'rms_residual': float(result.rms_residual),
        'condition_number': float(result.condition_number),
        'iterations': int(result.iterations),
        'reference': result.reference,
        'reference_note': result.reference_note,
        'height_prior_std': settings.height_prior_std,
        'excluded': [{'index': index, 'residual': residual}
                     for index, residual in result.excluded],
        'chi2_per_dof': float(result.chi2_per_dof),
        'adequate': result.adequate,
        'model': result.parameters.model.name,
        'fixed': list(settings.fixed),
        'priors': {name: {'value': value, 'std': std}
                   for name, (value, std) in settings.priors.items()},
        'height_references': sum(isinstance(r, HeightReference) for r in settings.references),
        'point_references': sum(not isinstance(r, HeightReference) for r in settings.references),
        'reference_file': settings.reference_file,
        'noise_std': settings.noise_std,
        'message': result.message,
        'warnings': list(result.warnings),
        # 12 x 12, PARAMETER_NAMES order (m, rad): what `prs3-calib verify` tests against.
        'covariance': [[float(v) for v in row] for row in result.covariance],
    }


def write_calibrated_yaml(path, result, settings, dataset=None, initial_source=None,
                          date=None):
    """
    Write `result`'s parameters, std devs and metadata to `path`, atomically.

    The file loads with :func:`prs3_calibration.core.extended_model.load_parameters` (either
    model); ``std_dev`` has the same layout as the parameters (0 for fixed ones),
    ``calibration`` the figures of the fit.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = {
        'std_dev': std_dev_layout(result.parameters, result.std_dev),
        'calibration': result_metadata(result, settings, dataset, initial_source, date),
        'description': (f'Calibrated by prs3_calibration from {result.readings_used} singular '
                        f'readings (absolute reference: {result.reference}).'),
    }
    temporary = path.with_name(f'.{path.name}.tmp')
    result.parameters.to_yaml(temporary, extra=extra)
    with open(temporary, 'rb') as stream:
        os.fsync(stream.fileno())
    os.replace(temporary, path)
