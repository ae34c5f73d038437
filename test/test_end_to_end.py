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
End to end: ``prs3-calib demo`` runs driver_sim, detector and calibrator over DDS.

The demo's estimate is what the calibrator published on ``calibration/parameters`` (it
checks that this equals the service's answer), compared here with the simulated robot's true
parameters. Default plan, d01 homing reference. When an accuracy check fails, its message
carries the demo's detector summary (releases without a reading, detected - true peak), the
stage that limits the result.
"""

import json

import numpy as np
from prs3_calibration.apps.cli import main as cli_main
from prs3_calibration.core.model import PARAMETER_NAMES
import yaml

DEMO_TIMEOUT_SEC = 240.0
SUMMARY_KEYS = {'success', 'parameter_names', 'nominal', 'estimate', 'std_dev', 'true',
                'readings', 'pose_error_before', 'pose_error_after',
                'pose_error_after_relative', 'robot', 'model', 'models'}


def run_demo(ros_processes, folder, *options):
    """Run the demo into `folder`; return (summary dict, printed output)."""
    summary_path = folder / 'summary.json'
    demo = ros_processes.start('prs3-calib', 'demo', '--out', folder / 'out', '--json',
                               summary_path, *options, name='demo')
    status = demo.wait(DEMO_TIMEOUT_SEC)
    output = demo.output()
    assert status == 0, output
    summary = json.loads(summary_path.read_text())
    assert set(summary) == SUMMARY_KEYS
    assert summary['success'] and summary['parameter_names'] == list(PARAMETER_NAMES)
    # The simulated robot matches the 12-parameter model: one model asked for, and adequate.
    assert summary['robot'] == 'simulated' and set(summary['models']) == {'12'}
    assert summary['models']['12']['adequate'] is True, summary['models']['12']
    return summary, output


def detector_lines(output):
    """Return the demo's lines about the detector (which releases gave no reading)."""
    return '\n'.join(line for line in output.splitlines()
                     if 'detector' in line or 'no reading' in line or 'true peak' in line)


def test_noise_free_encoders_give_the_true_parameters(ros_processes, tmp_path):
    summary, output = run_demo(ros_processes, tmp_path, '--noise', '0', '--resolution', '0')
    error = np.abs(np.array(summary['estimate']) - np.array(summary['true']))
    worst = int(np.argmax(error))
    assert error.max() <= 1e-7, (
        f'{PARAMETER_NAMES[worst]} off by {error[worst]:.3g} (m or rad) from '
        f'{summary["readings"]} readings\n{detector_lines(output)}')


def test_noisy_encoders_within_4_sigma_and_100x_better_poses(ros_processes, tmp_path):
    summary, output = run_demo(ros_processes, tmp_path)       # 1 um noise, 0.1 um steps
    estimate, truth, std_dev = (np.array(summary[key]) for key in ('estimate', 'true',
                                                                   'std_dev'))
    normalised = (estimate - truth) / std_dev
    assert np.all(np.abs(normalised) <= 4.0), (
        dict(zip(PARAMETER_NAMES, np.round(normalised, 2))), detector_lines(output))
    assert summary['pose_error_after'] * 100 <= summary['pose_error_before'], (
        summary, detector_lines(output))
    assert 'absolute reference: homing-style known d01' in output
    out = tmp_path / 'out'
    for plot in ('residuals.png', 'convergence.png', 'pose_error.png'):
        assert (out / plot).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'

    # `prs3-calib solve` on the saved dataset reproduces the node's result exactly.
    node_yaml = yaml.safe_load((out / 'calibrated.yaml').read_text())
    offline = tmp_path / 'offline.yaml'
    assert cli_main(['solve', str(out / 'readings.jsonl'), '--nominal',
                     node_yaml['calibration']['initial_parameters'], '--references',
                     str(out / 'references.yaml'), '--out',
                     str(offline)]) == 0
    offline_yaml = yaml.safe_load(offline.read_text())
    for key in ('alpha', 'beta', 'r_p', 'l', 'gamma', 'd0', 'std_dev'):
        assert offline_yaml[key] == node_yaml[key], key
    assert offline_yaml['calibration']['readings_used'] == summary['readings']
