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
Test the verification of a calibration: the chi-square test, attribution, planning, commands.

The calibration's covariance is the linear prediction of the default plan (d01 homed, 1 um),
which is what a calibration of that plan reports; the robot is the simulated one (it matches
the model). Statistical checks use enough trials for 4-sigma binomial bounds.
"""

import math

import numpy as np
from prs3_calibration.apps.cli import main
from prs3_calibration.core.model import KinematicParameters, PARAMETER_NAMES
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.planning import predict_accuracy, workspace
from prs3_calibration.core.readings import Reading
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.core.verification import (
    detection_probability, false_alarm_rate_at, pose_changes, position_weights,
    reference_changes, verification_plan, VerificationError, verify)
from prs3_calibration.service.dataset import checked_reading, ReadingDataset
from prs3_calibration.service.verify import load_calibration
import pytest
from synthetic_readings import NOMINAL_FILE, PLAN_FILE, reference_yaml, stored_readings
from synthetic_readings import true_robot
import yaml

NOISE = 1e-6


@pytest.fixture(scope='module')
def setting():
    """Return (robot, covariance, candidates, space) for the default plan's calibration."""
    robot = true_robot()
    plan = Plan.from_yaml(PLAN_FILE)
    space = workspace(robot)
    covariance = predict_accuracy(plan, robot, NOISE, priors={'d01': (robot.d0[0], 1e-7)},
                                  space=space).covariance
    keep, seen = [], set()
    for index, (released, locked) in enumerate(plan):
        key = (int(released), *np.round(locked, 9))
        if key not in seen:
            seen.add(key)
            keep.append(index)
    return robot, covariance, plan.take(keep), space


def changed(robot, name, value):
    """Return `robot` with parameter `name` moved by `value` (m or rad)."""
    vector = robot.as_vector()
    vector[PARAMETER_NAMES.index(name)] += value
    return KinematicParameters.from_vector(vector)


def exact(robot, plan):
    """Return the noise-free Readings of `robot` for `plan`."""
    q = solve_folds(robot, plan.released, plan.q_locked).readings
    return [Reading(int(j), triple) for j, triple in zip(plan.released, q)]


def test_readings_of_the_calibrated_robot_itself_pass_with_zero_statistic(setting):
    robot, covariance, candidates, space = setting
    result = verify(robot, covariance, exact(robot, candidates), NOISE, space=space)
    assert not result.drifted
    assert result.statistic < 1e-10 and result.p_value > 0.999999
    assert np.max(np.abs(result.residuals)) < 1e-12
    assert result.reading_shift_rms == 0.0
    assert 'still valid' in result.message


@pytest.fixture(scope='module')
def reference_plan(setting):
    """Return the verification plan of the acceptance figures' changes."""
    robot, covariance, candidates, _ = setting
    return verification_plan(robot, covariance, NOISE, reference_changes(),
                             candidates=candidates)


@pytest.mark.parametrize('label', ['l2 5 um', 'd03 5 um', 'gamma1 0.002 deg'])
def test_a_single_change_is_found_sized_and_matches_the_planned_noncentrality(
        setting, reference_plan, label):
    robot, covariance, _, space = setting
    step = reference_changes()[label]
    j = int(np.flatnonzero(step)[0])
    name, value = PARAMETER_NAMES[j], float(step[j])
    moved = KinematicParameters.from_vector(robot.as_vector() + step)
    result = verify(robot, covariance, exact(moved, reference_plan.plan), NOISE, space=space)
    # Noise-free readings: T is the non-centrality the planner predicted (linearisation of a
    # few-um change: relative error ~1e-4 here).
    assert result.statistic == pytest.approx(reference_plan.noncentrality[label], rel=1e-3)
    assert result.drifted
    # The changed parameter alone explains all of T (so it ties with the best candidate; a
    # short plan may not tell it from a parameter of similar effect) and is sized right.
    found = {c.name: c for c in result.candidates}[name]
    assert found.statistic == pytest.approx(result.statistic, rel=1e-6)
    assert found.relative_likelihood > 0.999
    assert found.change == pytest.approx(value, rel=1e-3)
    best = result.candidates[0]
    b = PARAMETER_NAMES.index(best.name)
    assert result.position_shift == pytest.approx(
        abs(best.change) * math.sqrt(position_weights(space)[b, b]), rel=1e-12)
    assert 'DRIFTED' in result.message and best.name in result.message


def test_false_alarm_rate_holds_when_the_calibration_error_is_drawn_from_its_covariance(
        setting):
    """Robot = calibrated + N(0, C), readings + 1 um noise: 'drifted' at the test's level."""
    robot, covariance, candidates, space = setting
    check = candidates.take(list(range(0, len(candidates), 2)))
    rng = np.random.default_rng(11)
    warm = solve_folds(robot, check.released, check.q_locked)
    level, trials, alarms = 0.2, 100, 0
    for _ in range(trials):
        error = rng.multivariate_normal(np.zeros(12), covariance)
        truth = KinematicParameters.from_vector(robot.as_vector() + error)
        q = solve_folds(truth, check.released, check.q_locked, warm=warm).readings
        q = q + rng.normal(0.0, NOISE, q.shape)
        readings = [Reading(int(j), triple) for j, triple in zip(check.released, q)]
        alarms += verify(robot, covariance, readings, NOISE, level, space=space,
                         warm=warm).drifted
    bound = 4.0 * math.sqrt(trials * level * (1.0 - level))
    assert abs(alarms - trials * level) <= bound, alarms
    # Without the calibration's covariance the statistic is larger for the same robot: S >= I.
    zero = np.zeros((12, 12))
    for e in rng.multivariate_normal(np.zeros(12), covariance, size=10):
        readings = exact(KinematicParameters.from_vector(robot.as_vector() + e), check)
        without = verify(robot, zero, readings, NOISE, level, space=space, warm=warm)
        with_c = verify(robot, covariance, readings, NOISE, level, space=space, warm=warm)
        assert without.statistic > with_c.statistic


def test_reference_plan_reaches_the_acceptance_figures_within_nine_releases(reference_plan):
    proposal = reference_plan
    assert proposal.reached and len(proposal.plan) <= 9
    assert set(proposal.detection) == {
        'l1 5 um', 'l2 5 um', 'l3 5 um', 'd01 5 um', 'd02 5 um', 'd03 5 um',
        'gamma1 0.002 deg', 'gamma2 0.002 deg', 'gamma3 0.002 deg'}
    assert min(proposal.detection.values()) >= 0.99
    for label, probability in proposal.detection.items():
        assert probability == pytest.approx(detection_probability(
            proposal.noncentrality[label], len(proposal.plan)), rel=1e-12)


def test_pose_changes_move_the_platform_by_the_asked_drift(setting):
    robot, _, _, space = setting
    weights = position_weights(space)
    for label, step in pose_changes(robot, 10e-6, space=space).items():
        assert math.sqrt(step @ weights @ step) == pytest.approx(10e-6, rel=1e-12), label


def test_false_alarm_figures():
    assert detection_probability(0.0, 5, 0.01) == 0.01
    assert detection_probability(40.0, 5, 0.01) > detection_probability(20.0, 5, 0.01)
    assert false_alarm_rate_at(1.0, 7, 0.01) == pytest.approx(0.01, rel=1e-9)
    assert false_alarm_rate_at(1.25, 7, 0.01) > 0.05


@pytest.mark.parametrize('covariance, noise, message', [
    (np.full((12, 12), np.inf), NOISE, 'rank-deficient'),
    (np.zeros((3, 3)), NOISE, 'must be 12 x 12'),
    (np.triu(np.ones((12, 12))), NOISE, 'symmetric'),
    (np.zeros((12, 12)), 0.0, 'noise std must be > 0'),
])
def test_bad_inputs_are_refused_with_the_reason(setting, covariance, noise, message):
    robot, _, candidates, space = setting
    with pytest.raises(VerificationError, match=message):
        verify(robot, covariance, exact(robot, candidates), noise, space=space)


def test_no_readings_and_files_without_covariance_are_refused(setting, tmp_path):
    robot, covariance, _, space = setting
    with pytest.raises(VerificationError, match='no readings'):
        verify(robot, covariance, [], NOISE, space=space)
    with pytest.raises(VerificationError, match='has no calibration.covariance'):
        load_calibration(NOMINAL_FILE)


def calibrated_yaml(path, params, covariance, noise=NOISE):
    """Write a calibrated YAML with `covariance` as the calibrator does; return its path."""
    params.to_yaml(path, extra={'calibration': {
        'covariance': [[float(v) for v in row] for row in covariance], 'noise_std': noise}})
    return path


def test_cli_verify_exit_status_and_verify_plan(setting, tmp_path, capsys):
    robot, covariance, candidates, _ = setting
    calibration = calibrated_yaml(tmp_path / 'calibrated.yaml', robot, covariance)
    candidates.to_yaml(tmp_path / 'candidates.yaml')
    plan_file = tmp_path / 'verify_plan.yaml'
    assert main(['verify-plan', str(calibration), '--reference-changes', '--candidates',
                 str(tmp_path / 'candidates.yaml'), '--out', str(plan_file)]) == 0
    out = capsys.readouterr().out
    assert 'least detectable' in out and 'false-alarm rate 1.00%' in out
    check = Plan.from_yaml(plan_file)
    for name, robot_now, status in (('same', robot, 0),
                                    ('moved', changed(robot, 'd02', 20e-6), 1)):
        dataset = ReadingDataset(tmp_path / f'{name}.jsonl')
        for n, reading in enumerate(exact(robot_now, check)):
            dataset.add(checked_reading(reading.released, reading.q, (1, n)))
        assert main(['verify', str(calibration), str(dataset.path)]) == status
        out = capsys.readouterr().out
        assert ('DRIFTED' in out) == bool(status) and ('still valid' in out) != bool(status)
    assert 'd02' in out


def test_solve_writes_the_covariance_that_verify_reads(tmp_path):
    dataset = ReadingDataset(tmp_path / 'readings.jsonl')
    for reading in stored_readings(noise_std=1e-6, seed=3):
        dataset.add(reading)
    out = tmp_path / 'calibrated.yaml'
    assert main(['solve', str(dataset.path), '--noise', '1e-6', '--references',
                 str(reference_yaml(tmp_path / 'reference.yaml')), '--out', str(out)]) == 0
    calibration = load_calibration(out)
    std = np.array(yaml.safe_load(out.read_text())['std_dev']['l'])
    np.testing.assert_allclose(np.sqrt(np.diag(calibration.covariance))[3:6], std, rtol=1e-12)
    assert calibration.noise_std == 1e-6


def test_calibrator_verify_service_tests_readings_without_storing_them(
        setting, tmp_path, ros_node, ros_processes):
    from prs3_calibration_msgs.msg import SingularReading
    from prs3_calibration_msgs.srv import Verify
    from ros_harness import call_service, wait_for_service

    robot, covariance, candidates, _ = setting
    output = calibrated_yaml(tmp_path / 'calibrated.yaml', robot, covariance)
    dataset = tmp_path / 'readings.jsonl'
    ros_processes.start('calibrator', '--ros-args', '-p', f'dataset_file:={dataset}',
                        '-p', f'output_file:={output}', '-p', 'noise_std:=1e-6',
                        name='calibrator')
    # A generous wait: a node starts in ~25 s on a loaded 2-core machine.
    client = wait_for_service(ros_node, Verify, 'verify', 90.0)

    def request(robot_now, released=None):
        readings = []
        for reading in exact(robot_now, candidates):
            msg = SingularReading(released_joint=reading.released,
                                  position=[float(v) for v in reading.q])
            msg.header.stamp.sec = 7
            readings.append(msg)
        if released is not None:
            readings[0].released_joint = released
        return call_service(ros_node, client, Verify.Request(readings=readings), 120.0)

    valid = request(robot)
    assert valid.success and not valid.drifted and 'still valid' in valid.message
    moved = request(changed(robot, 'l3', 20e-6))
    assert moved.success and moved.drifted and moved.statistic > moved.threshold
    assert len(moved.likely_parameters) == 3 and moved.position_shift > 0.0
    bad = request(robot, released=5)
    assert not bad.success and 'readings[0]' in bad.message and 'released_joint' in bad.message
    assert not dataset.exists() or dataset.read_text() == ''
