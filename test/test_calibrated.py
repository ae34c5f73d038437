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
Test the kept result and the checks of a calibration request.

The kept result: resuming from a calibrated file, the figures of the nominal parameters. The
request: readings left out, inline references, readings the model cannot produce.

Pure core: no ROS. Readings are the model's singular readings of the simulated robot for the
default plan with 1 um seeded noise.
"""

import math

import numpy as np
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.service.calibrated import absolute_reference, KeptCalibration, resume_from
from prs3_calibration.service.dataset import checked_reading
from prs3_calibration.service.request import (
    inline_references, request_settings, select_readings, unproducible_numbers)
from prs3_calibration.service.solve import solve, solve_settings, write_calibrated_yaml
import pytest
from synthetic_readings import NOMINAL_FILE, reference_yaml, stored_readings, true_robot
import yaml


@pytest.fixture(scope='module')
def calibrated(tmp_path_factory):
    """Return (path, result) of a successful calibration written as calibrated YAML."""
    folder = tmp_path_factory.mktemp('calibrated')
    settings = solve_settings(reference_file=reference_yaml(folder / 'ref.yaml'),
                              noise_std=1e-6)
    readings = [r.reading() for r in stored_readings(noise_std=1e-6, seed=11)]
    result = solve(readings, KinematicParameters.from_yaml(NOMINAL_FILE), settings)
    assert result.success
    path = folder / 'calibrated.yaml'
    write_calibrated_yaml(path, result, settings)
    return path, result


def test_resume_reads_back_the_result_and_its_figures_exactly(calibrated):
    path, result = calibrated
    kept = resume_from(path)
    assert np.array_equal(kept.parameters.as_vector(), result.parameters.as_vector())
    assert np.array_equal(kept.std_dev, result.std_dev)
    assert kept.rms_residual == result.rms_residual
    assert kept.condition_number == result.condition_number
    assert kept.readings_used == 48 and kept.calibrated
    assert str(path) in kept.describe() and 'NaN' not in kept.describe()


def test_a_failed_or_incomplete_result_is_never_a_start(calibrated, tmp_path):
    path, _ = calibrated
    data = yaml.safe_load(path.read_text())
    data['calibration']['success'] = False
    failed = tmp_path / 'failed.yaml'
    failed.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match='records no successful calibration'):
        resume_from(failed)
    del data['calibration']
    bare = tmp_path / 'bare.yaml'
    bare.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match='no complete calibration record'):
        resume_from(bare)
    data = yaml.safe_load(path.read_text())
    data['calibration']['rms_residual'] = float('nan')
    nan = tmp_path / 'nan.yaml'
    nan.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match='not finite'):
        resume_from(nan)
    with pytest.raises(ValueError):
        resume_from(NOMINAL_FILE)                  # parameters only: no fit behind them


def test_the_nominal_kept_state_says_its_figures_are_nan():
    kept = KeptCalibration.nominal(KinematicParameters.from_yaml(NOMINAL_FILE), NOMINAL_FILE)
    assert np.all(np.isnan(kept.std_dev)) and math.isnan(kept.rms_residual)
    assert math.isnan(kept.condition_number) and not kept.calibrated
    assert 'NaN' in kept.describe()


@pytest.mark.parametrize('reference, kind', [
    ('none', 'none'), ('fixed d0', 'held'), ('prior d0', 'prior'),
    ('height reference', 'measured points'), (None, 'none')])
def test_absolute_reference_kinds(reference, kind):
    found, note = absolute_reference(reference)
    assert found == kind and note


def test_readings_are_left_out_by_their_number():
    stored = stored_readings()[:5]
    readings, numbers = select_readings(stored, [2, 5])
    assert numbers == [1, 3, 4] and readings == [stored[i].reading() for i in (0, 2, 3)]
    for exclude, message in (([6], 'reading number 6 does not exist \\(accepted: 1 to 5'),
                             ([0], 'reading number 0 does not exist'),
                             ([3, 3], 'reading number 3 is named twice')):
        with pytest.raises(ValueError, match='request exclude_readings: ' + message):
            select_readings(stored, exclude)


def test_readings_the_model_cannot_produce_are_named_by_number():
    stored = stored_readings()[:4] + [checked_reading(0, [0.0, 0.0, 0.0], (5, 0))]
    readings, numbers = select_readings(stored, [2])
    nominal = KinematicParameters.from_yaml(NOMINAL_FILE)
    assert unproducible_numbers(nominal, readings, numbers) == [5]


def test_request_references_inline_or_from_a_file(tmp_path):
    d01 = float(true_robot().d0[0])
    priors, heights = inline_references(f'{{priors: {{d01: {{value: {d01!r}, std: 1.0e-6}}}}}}')
    assert priors == {'d01': (d01, 1e-6)} and heights == []
    base = solve_settings(noise_std=1e-6)
    inline = request_settings(base, references=f'priors: {{d01: {{value: {d01!r}, std: 1e-6}}}}')
    assert inline.priors == {'d01': (d01, 1e-6)} and inline.noise_std == 1e-6
    from_file = request_settings(base, reference_file=str(reference_yaml(tmp_path / 'r.yaml')))
    assert from_file.priors['d01'][0] == d01
    assert request_settings(base) is base
    with pytest.raises(ValueError, match='request references: inline YAML: not valid YAML'):
        request_settings(base, references='priors: [')
    with pytest.raises(ValueError, match='request reference_file: cannot read reference file'):
        request_settings(base, reference_file=str(tmp_path / 'missing.yaml'))
    with pytest.raises(ValueError, match='at most one'):
        request_settings(base, reference_file='a.yaml', references='{}')
    with pytest.raises(ValueError, match="request fixed_parameters: .*unknown parameter 'd04'"):
        request_settings(base, fixed=['d04'])
