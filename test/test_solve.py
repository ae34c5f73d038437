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
Test the shared solve (the calibrator node's and the CLI's) and the calibrated-YAML writer.

Pure core: no ROS. Readings are the model's exact singular readings of the simulated robot
for the default plan, with seeded Gaussian noise where a fit needs it.
"""

import datetime

import numpy as np
from prs3_calibration.core.calibration import CalibrationError
from prs3_calibration.core.model import KinematicParameters, PARAMETER_NAMES
from prs3_calibration.service.solve import parameter_layout, solve, solve_settings
from prs3_calibration.service.solve import write_calibrated_yaml
import pytest
from synthetic_readings import NOMINAL_FILE, reference_yaml, stored_readings, true_robot
import yaml


@pytest.fixture(scope='module')
def noisy_fit(tmp_path_factory):
    """Return (settings, result, readings) of a 1 um noise calibration with d01 known."""
    folder = tmp_path_factory.mktemp('fit')
    settings = solve_settings(reference_file=reference_yaml(folder / 'ref.yaml'),
                              noise_std=1e-6)
    readings = [r.reading() for r in stored_readings(noise_std=1e-6, seed=11)]
    result = solve(readings, KinematicParameters.from_yaml(NOMINAL_FILE), settings)
    return settings, result, readings


def test_solve_is_deterministic(noisy_fit):
    settings, result, readings = noisy_fit
    again = solve(readings, KinematicParameters.from_yaml(NOMINAL_FILE), settings)
    assert np.array_equal(again.parameters.as_vector(), result.parameters.as_vector())
    assert np.array_equal(again.std_dev, result.std_dev)


def test_calibrated_yaml_loads_back_exactly_with_its_figures(tmp_path, noisy_fit):
    settings, result, _ = noisy_fit
    assert result.success and result.reference == 'prior'
    path = tmp_path / 'out' / 'calibrated.yaml'
    write_calibrated_yaml(path, result, settings, dataset=tmp_path / 'd.jsonl',
                          initial_source=NOMINAL_FILE)
    loaded = KinematicParameters.from_yaml(path)
    assert np.array_equal(loaded.as_vector(), result.parameters.as_vector())
    data = yaml.safe_load(path.read_text())
    assert data['std_dev'] == parameter_layout(result.std_dev)
    assert data['std_dev']['d0'][0] == pytest.approx(1e-7, rel=1e-3)   # the prior's std
    block = data['calibration']
    assert block['readings_used'] == 48
    assert block['rms_residual'] == result.rms_residual
    assert block['condition_number'] == result.condition_number
    assert block['source_dataset'] == str((tmp_path / 'd.jsonl').resolve())
    assert block['priors']['d01']['value'] == float(true_robot().d0[0])
    assert block['noise_std'] == 1e-6 and block['reference'] == 'prior'
    datetime.datetime.fromisoformat(block['date'])
    assert not list(path.parent.glob('.*.tmp'))


def test_parameter_layout_follows_the_vector_order():
    layout = parameter_layout(np.arange(12.0))
    flat = [layout['alpha'], layout['beta'], layout['r_p'], *layout['l'], *layout['gamma'],
            *layout['d0']]
    assert flat == list(range(12)) and len(PARAMETER_NAMES) == 12


def test_solve_settings_validate_and_explain(tmp_path):
    assert solve_settings(noise_std=0.0).noise_std is None
    with pytest.raises(ValueError, match="unknown parameter 'd04'; accepted: alpha"):
        solve_settings(fixed=['d04'])
    with pytest.raises(ValueError, match='named twice'):
        solve_settings(fixed=['d01', 'd01'])
    with pytest.raises(ValueError, match='noise_std must be >= 0'):
        solve_settings(noise_std=-1e-6)
    with pytest.raises(ValueError, match='cannot read reference file'):
        solve_settings(reference_file=tmp_path / 'missing.yaml')
    fixed = solve_settings(noise_std=1e-6).with_fixed(['d01', 'd02'])
    assert fixed.fixed == ('d01', 'd02') and fixed.noise_std == 1e-6
    assert 'fixed: d01, d02' in fixed.describe()


def test_solve_refuses_too_few_readings_clearly():
    readings = [r.reading() for r in stored_readings()[:5]]
    with pytest.raises(CalibrationError, match='5 readings .* need at least 11'):
        solve(readings, KinematicParameters.from_yaml(NOMINAL_FILE), solve_settings())
