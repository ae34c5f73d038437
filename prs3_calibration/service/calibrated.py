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
The result a calibrator keeps: the parameters in use and the figures of the fit behind them.

A failed calibration answers with the kept result's own figures (:class:`KeptCalibration`),
never with zeros that read like a perfect fit: those of the last successful calibration, of
the calibrated file the node resumed from, or NaN for the nominal parameters, which no fit
stands behind. :func:`resume_from` reads a calibrated YAML written by
:func:`prs3_calibration.service.solve.write_calibrated_yaml` and accepts it as the next start
only when it records a successful, finite result. :func:`absolute_reference` maps a result's
``reference`` to what fixes the absolute height (none | held | prior | measured points).
"""

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np
from prs3_calibration.core.extended_model import load_parameters
from prs3_calibration.service.solve import std_dev_vector
import yaml

NAN = float('nan')

#: What each kind of absolute reference leaves uncertain.
REFERENCE_NOTES = {
    'none': ('nothing fixes the absolute height: the readings determine the common height of '
             'the rails (d01, d02, d03 moving together) only weakly, so the platform height may '
             'be off by millimetres; give a homing value (priors) or measured heights'),
    'held': ('the absolute height rests on the held d0 value(s), which no measurement '
             'established: it is as uncertain as those initial values'),
    'prior': ('the absolute height is as certain as the prior(s) on d0: their standard '
              'deviation bounds it'),
    'measured points': ('the absolute height is as certain as the measured platform heights: '
                        'their standard deviations bound it'),
}


def absolute_reference(reference):
    """
    Return (kind, note) for a result's `reference` string.

    kind is one of 'none', 'held', 'prior', 'measured points'; note says what it leaves
    uncertain.
    """
    text = (reference or 'none').lower()
    if 'height' in text or 'point' in text or 'measured' in text:
        kind = 'measured points'
    elif 'prior' in text:
        kind = 'prior'
    elif 'fixed' in text or 'held' in text:
        kind = 'held'
    else:
        kind = 'none'
    return kind, REFERENCE_NOTES[kind]


@dataclass(frozen=True)
class KeptCalibration:
    """
    Parameters in use with the figures of the fit that produced them (SI units).

    `parameters` of either model; `std_dev` its vector (the model's name order, rad / m),
    `rms_residual` (m) and `condition_number`, all NaN when no fit stands behind the
    parameters; `source` says where they come from, for messages; `adequate` and
    `chi2_per_dof` the fit's adequacy verdict (None / NaN when unknown).
    """

    parameters: object
    std_dev: np.ndarray
    rms_residual: float
    condition_number: float
    iterations: int
    readings_used: int
    reference: str
    source: str
    calibrated: bool
    adequate: bool = None
    chi2_per_dof: float = NAN

    @classmethod
    def nominal(cls, parameters, source):
        """Return the kept state of uncalibrated `parameters` read from `source`."""
        return cls(parameters, np.full(parameters.model.size, NAN), NAN, NAN, 0, 0, 'none',
                   str(source), False)

    @classmethod
    def from_result(cls, result, source):
        """Return the kept state of a successful CalibrationResult."""
        return cls(result.parameters, np.asarray(result.std_dev, dtype=float),
                   float(result.rms_residual), float(result.condition_number),
                   int(result.iterations), int(result.readings_used), result.reference,
                   str(source), True, result.adequate, float(result.chi2_per_dof))

    def describe(self):
        """Return what the kept figures are, for a failure message."""
        if not self.calibrated:
            return (f'the kept parameters are the uncalibrated ones from {self.source}: no fit '
                    'stands behind them, so their std_dev, rms_residual and condition_number '
                    'are NaN')
        return (f'the kept parameters are those of {self.source} (RMS residual '
                f'{self.rms_residual * 1e6:.4g} um, condition number '
                f'{self.condition_number:.4g}); the figures returned are theirs')


def resume_from(path):
    """
    Return the KeptCalibration recorded in calibrated YAML `path`, or raise ValueError.

    The file must load as parameters and carry a ``calibration`` block of a successful result
    (``success: true``) with a finite RMS residual; the message says what is missing. A failed
    or suspicious result is never a start.
    """
    path = Path(path)
    parameters = load_parameters(path)   # either model; ValueError naming the file
    try:
        data = yaml.safe_load(path.read_text())
        block = data['calibration']
        success = block.get('success')
        rms = float(block['rms_residual'])
        condition = float(block['condition_number'])
        std_dev = std_dev_vector(data['std_dev'])
        iterations, used = int(block['iterations']), int(block['readings_used'])
    except (OSError, yaml.YAMLError, TypeError, KeyError, ValueError, AttributeError) as error:
        raise ValueError(f'{path}: no complete calibration record (keys calibration and '
                         f'std_dev): {type(error).__name__}: {error}') from None
    if success is not True:
        raise ValueError(f'{path}: records no successful calibration (calibration.success is '
                         f'{success!r})')
    if not (math.isfinite(rms) and std_dev.shape == (parameters.model.size,)
            and np.all(np.isfinite(std_dev))):
        raise ValueError(f'{path}: its RMS residual or std_dev is not finite')
    return KeptCalibration(parameters, std_dev, rms, condition, iterations, used,
                           str(block.get('reference') or 'none'),
                           f'the calibration of {path}', True, block.get('adequate'),
                           float(block.get('chi2_per_dof', NAN)))
