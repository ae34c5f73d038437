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
Verification of a calibrated YAML, shared by ``prs3-calib verify`` and the calibrator's service.

A calibrated YAML (written by :func:`prs3_calibration.service.solve.write_calibrated_yaml`)
holds the parameters and, under ``calibration``, the covariance and the encoder noise the fit
assumed; :func:`load_calibration` reads them back, :func:`run_verification` tests readings
against them. The readings of a verification are never added to a calibration dataset.
"""

from dataclasses import dataclass
import math

import numpy as np
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.verification import (
    checked_covariance, DEFAULT_FALSE_ALARM_RATE, VerificationError, verify)
import yaml


@dataclass(frozen=True)
class Calibration:
    """A calibration to verify: `parameters`, `covariance` (12, 12; m, rad), `noise_std` (m)."""

    parameters: KinematicParameters
    covariance: np.ndarray
    noise_std: float
    source: str


def load_calibration(path):
    """
    Return the :class:`Calibration` of a calibrated YAML; raise VerificationError naming the fault.

    `noise_std` is the encoder noise the calibration assumed, or None when it was unknown.
    """
    try:
        parameters = KinematicParameters.from_yaml(path)
        with open(path) as stream:
            data = yaml.safe_load(stream)
    except (OSError, ValueError) as error:     # yaml.YAMLError is caught by from_yaml first
        raise VerificationError(str(error)) from None
    metadata = data.get('calibration') if isinstance(data, dict) else None
    if not isinstance(metadata, dict) or 'covariance' not in metadata:
        raise VerificationError(
            f'{path} has no calibration.covariance: it is not a calibrated YAML, or one written '
            'before verification existed; calibrate again (prs3-calib solve --out, or the '
            'calibrator node) to get one')
    try:
        covariance = checked_covariance(metadata['covariance'])
    except VerificationError as error:
        raise VerificationError(f'{path}: calibration.covariance: {error}') from None
    noise = metadata.get('noise_std')
    if noise is not None:
        try:
            noise = float(noise)
        except (TypeError, ValueError):
            raise VerificationError(f'{path}: calibration.noise_std must be a number (m), got '
                                    f'{noise!r}') from None
        if not (math.isfinite(noise) and noise > 0.0):
            raise VerificationError(f'{path}: calibration.noise_std must be > 0 m, got {noise!r}')
    return Calibration(parameters, covariance, noise, str(path))


def verification_noise(calibration, noise_std=None):
    """Return the readings' noise to test with: `noise_std` if given, else the calibration's."""
    if noise_std:
        return float(noise_std)
    if calibration.noise_std is None:
        raise VerificationError(
            f'the encoder noise is unknown: {calibration.source} was calibrated without one; '
            "give the readings' noise std (m), e.g. --noise 1e-6")
    return calibration.noise_std


def run_verification(calibration, readings, noise_std=None,
                     false_alarm_rate=DEFAULT_FALSE_ALARM_RATE):
    """
    Verify `readings` (Reading or StoredReading items) against `calibration`.

    Returns the :class:`~prs3_calibration.core.verification.VerificationResult`; raises
    VerificationError with a clear message when it cannot be run.
    """
    readings = [r.reading() if hasattr(r, 'reading') else r for r in readings]
    return verify(calibration.parameters, calibration.covariance, readings,
                  verification_noise(calibration, noise_std), false_alarm_rate)
