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
The demo's side-by-side report on fixed inputs (no ROS): robots, figures, tables, JSON.

The outcomes are built from known parameters (the truth itself, the truth's nearest
12-parameter robot, a gauge-equivalent copy of the truth), so every figure is known in advance.
"""

import json
import math
from types import SimpleNamespace

import numpy as np
from prs3_calibration.apps.cli import DEMO_ROBOTS
from prs3_calibration.apps.demo import demo_summary, truth_as
from prs3_calibration.apps.demo_models import (
    evaluate, IDENTIFIABLE, ModelOutcome, resolve_robot, ROBOTS)
from prs3_calibration.apps.report import identifiable_error_table, model_comparison_table
from prs3_calibration.core.extended_model import EXTENDED_MODEL, ExtendedParameters
from prs3_calibration.core.gauge import move_base, rotation_about
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.pose_error import pose_error
import pytest

#: The JSON keys the demo has always written; `models`, `robot` and `model` are added.
SUMMARY_KEYS = {'success', 'parameter_names', 'nominal', 'estimate', 'std_dev', 'true',
                'readings', 'pose_error_before', 'pose_error_after',
                'pose_error_after_relative'}
MODEL_KEYS = {'success', 'adequate', 'chi2_per_dof', 'pose_error_after',
              'pose_error_after_aligned'}


@pytest.fixture(scope='module')
def robot():
    return resolve_robot('manufactured')


@pytest.fixture(scope='module')
def nominal():
    return KinematicParameters.nominal()


def test_the_command_line_offers_the_named_robots():
    assert list(DEMO_ROBOTS) == list(ROBOTS)


def test_named_robots_and_a_truth_file_resolve_and_a_bad_name_is_refused(tmp_path):
    assert resolve_robot('simulated').truth.model.name == '12'
    manufactured = resolve_robot('manufactured')
    assert isinstance(manufactured.truth, ExtendedParameters)
    assert 'beyond the 12 parameters' in manufactured.description
    copy = tmp_path / 'truth.yaml'
    copy.write_text(manufactured.path.read_text())
    assert resolve_robot(str(copy)).truth == manufactured.truth
    with pytest.raises(ValueError, match='neither a robot name'):
        resolve_robot('factory')
    (tmp_path / 'bad.yaml').write_text('alpha: 1\n')
    with pytest.raises(ValueError, match='--robot'):
        resolve_robot(str(tmp_path / 'bad.yaml'))


def outcomes_of(robot, nominal):
    """Return a refused 12-parameter fit and an accepted extended one, with known errors."""
    truth = robot.truth
    twelve = ModelOutcome('12', False, 'the model does not fit the readings', adequate=False,
                          chi2_per_dof=517.0, parameters=truth.approximate_12(),
                          std_dev=np.full(12, 1e-6))
    # The extended estimate: the truth seen from a base frame turned and shifted (a gauge
    # motion), with 1 um std devs.
    moved = move_base(truth, rotation_about([1.0, 2.0, 3.0], 1e-3), [1e-4, -2e-4, 3e-4])
    extended = ModelOutcome('extended', True, 'converged', adequate=True, chi2_per_dof=1.02,
                            parameters=moved, std_dev=np.full(36, 1e-6), kept=True)
    return [evaluate(twelve, truth, nominal), evaluate(extended, truth, nominal)]


def test_a_gauge_motion_is_removed_by_the_aligned_figures_only(robot, nominal):
    _, extended = outcomes_of(robot, nominal)
    # Errors of the identifiable parameters: the gauge motion leaves none (rounding).
    assert set(extended.errors) == set(IDENTIFIABLE) and len(IDENTIFIABLE) == 21
    assert max(abs(e) for e in extended.errors.values()) <= 1e-12
    assert extended.pose.rms_position_aligned <= 1e-9
    assert extended.pose.rms_position >= 1e-5       # the frame moved by 0.1-0.3 mm
    truth_itself = pose_error(robot.truth, robot.truth)
    assert truth_itself.rms_position <= 1e-12 and truth_itself.rms_position_aligned <= 1e-12


def test_the_tables_show_both_models_side_by_side(robot, nominal):
    outcomes = outcomes_of(robot, nominal)
    before = pose_error(nominal, robot.truth)
    table = model_comparison_table(outcomes, before)
    header, *rows = table.splitlines()
    assert '12-parameter' in header and 'extended' in header
    answer = next(r for r in rows if r.startswith('calibrator answer'))
    assert answer.split()[2:] == ['FAILED', 'succeeded']
    assert next(r for r in rows if r.startswith('adequate')).split()[-2:] == ['NO', 'yes']
    assert next(r for r in rows if r.startswith('chi2')).split()[-2:] == ['517', '1.02']
    aligned = next(r for r in rows if r.startswith('after, gauge-aligned'))
    twelve_um = outcomes[0].pose.rms_position_aligned * 1e6
    assert f'{twelve_um:.4g} (' in aligned
    assert f'{before.rms_position * 1e6:.4g}' in rows[-1]
    errors = identifiable_error_table(outcomes).splitlines()
    assert len(errors) == 2 + 21
    theta2 = next(r for r in errors if r.startswith('theta2'))
    # 12-parameter column: its error in urad; extended column: ~0 with err/std ~0.
    expected = outcomes[0].errors['theta2'] * 1e6
    assert f'{expected:.3g}' in theta2


def test_the_summary_keeps_its_keys_and_gains_one_entry_per_model(robot, nominal):
    outcomes = outcomes_of(robot, nominal)
    before = pose_error(nominal, robot.truth)
    collector = SimpleNamespace(readings=150)
    summary = demo_summary(outcomes, nominal, robot, before, collector, nominal)
    held = summary.pop('held')
    assert held is outcomes[1]
    assert SUMMARY_KEYS <= set(summary) and set(summary) - SUMMARY_KEYS == {
        'models', 'robot', 'model'}
    assert summary['success'] and summary['robot'] == 'manufactured'
    assert summary['model'] == 'extended'
    assert summary['parameter_names'] == list(EXTENDED_MODEL.parameter_names)
    assert summary['pose_error_after'] == outcomes[1].pose.rms_position
    # `true` is the truth in the estimate's gauge: held entries equal, free ones compared.
    np.testing.assert_allclose(summary['true'], truth_as(EXTENDED_MODEL, robot.truth,
                                                         nominal).as_vector(), atol=0)
    assert set(summary['models']) == {'12', 'extended'}
    for name, entry in summary['models'].items():
        assert MODEL_KEYS <= set(entry), name
    twelve, extended = summary['models']['12'], summary['models']['extended']
    assert twelve['success'] is False and twelve['adequate'] is False
    assert twelve['chi2_per_dof'] == 517.0 and not twelve['kept_by_calibrator']
    assert extended['adequate'] is True and extended['pose_error_after_aligned'] <= 1e-9
    assert twelve['pose_error_after_aligned'] > 1e3 * extended['pose_error_after_aligned']
    text = json.dumps(summary)          # JSON-safe: NaN would not be
    assert 'NaN' not in text


def test_no_accepted_fit_gives_a_failed_summary_with_null_figures(robot, nominal):
    refused = ModelOutcome('12', False, 'too few readings')
    before = pose_error(nominal, robot.truth)
    summary = demo_summary([refused], nominal, robot, before, SimpleNamespace(readings=2),
                           nominal)
    assert summary.pop('held') is None
    assert summary['success'] is False and summary['estimate'] is None
    entry = summary['models']['12']
    assert entry['adequate'] is None and entry['chi2_per_dof'] is None
    assert entry['pose_error_after'] is None and entry['pose_error_after_aligned'] is None
    assert math.isfinite(summary['pose_error_before'])


def test_a_parameter_without_a_finite_std_gets_no_ratio():
    # A rank-deficient fit reports an infinite spread on its undetermined combination.
    outcome = SimpleNamespace(label='extended', errors={'l1': 1e-3, 'l2': 2e-6},
                              std={'l1': math.inf, 'l2': 1e-6})
    _, _, l1, l2 = identifiable_error_table([outcome]).splitlines()
    assert l1.split() == ['l1', 'um', '1e+03', '-']
    assert l2.split() == ['l2', 'um', '2', '2']
