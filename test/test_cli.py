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
Test the ``prs3-calib`` command line: usage errors, offline solve and plan, and the client.

``solve`` and ``plan`` run in-process (no ROS); ``calibrate`` and ``watch`` run as processes
against a calibrator node fed model readings by this test.
"""

import io

import numpy as np
from prs3_calibration.apps.cli import main
from prs3_calibration.core.calibration import calibrate
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.references import centre_and_gradient
from prs3_calibration.service.dataset import ReadingDataset
import pytest
from ros_harness import spin_until, STARTUP_TIMEOUT_SEC, wait_for_service
from synthetic_readings import NOMINAL_FILE, reference_yaml, stored_readings, true_robot
import yaml

TIMEOUT_SEC = 20.0


@pytest.fixture
def dataset(tmp_path):
    """Return a dataset file of the default plan's readings with 1 um noise."""
    path = tmp_path / 'readings.jsonl'
    store = ReadingDataset(path)
    for reading in stored_readings(noise_std=1e-6, seed=21):
        store.add(reading)
    return path


@pytest.mark.parametrize('arguments, message', [
    ([], 'the following arguments are required: COMMAND'),
    (['frobnicate'], "invalid choice: 'frobnicate'"),
    (['solve'], 'the following arguments are required: DATASET'),
    (['solve', 'x.jsonl', '--fix', 'd04'], "invalid choice: 'd04'"),
    (['solve', 'x.jsonl', '--noise=-1e-6'], 'must be a finite length >= 0 m'),
    (['plan', '--count', '0', '--out', 'p.yaml'], 'must be >= 1'),
    (['plan', '--count', '100000', '--out', 'p.yaml'], 'must be <= 1000 releases'),
    (['plan', '--count', '12'], 'the following arguments are required: --out'),
    (['demo', '--time-scale', 'fast'], "expected a number, got 'fast'"),
    (['demo', '--noise', 'big'], "expected a length in metres, got 'big'"),
    (['demo', '--robot', 'factory'],
     "expected simulated, manufactured or a truth YAML file, got 'factory'"),
    (['demo', '--models', '36'], "invalid choice: '36'"),
])
def test_bad_usage_exits_2_with_a_message(capsys, arguments, message):
    with pytest.raises(SystemExit) as exit_info:
        main(arguments)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize('command, option', [
    ('demo', '--noise'), ('calibrate', '--fix'), ('watch', '--until-done'),
    ('solve', '--references'), ('plan', '--count')])
def test_every_command_has_help(capsys, command, option):
    with pytest.raises(SystemExit) as exit_info:
        main([command, '--help'])
    assert exit_info.value.code == 0
    assert option in capsys.readouterr().out


def test_solve_prints_the_result_and_writes_a_loadable_yaml(tmp_path, dataset, capsys):
    references = reference_yaml(tmp_path / 'references.yaml')
    out = tmp_path / 'calibrated.yaml'
    assert main(['solve', str(dataset), '--nominal', str(NOMINAL_FILE), '--references',
                 str(references), '--noise', '1e-6', '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    assert '48 readings' in printed and 'absolute reference: prior' in printed
    assert 'd01        mm' in printed
    # The same fit as calibrate() itself on those readings.
    readings = ReadingDataset(dataset).calibration_readings()
    direct = calibrate(readings, KinematicParameters.from_yaml(NOMINAL_FILE),
                       priors={'d01': (float(true_robot().d0[0]), 1e-7)}, noise_std=1e-6)
    saved = KinematicParameters.from_yaml(out)
    assert np.array_equal(saved.as_vector(), direct.parameters.as_vector())
    assert yaml.safe_load(out.read_text())['calibration']['readings_used'] == 48


def test_solve_with_point_references_counts_them(tmp_path, dataset, capsys):
    q = [[0.25, 0.26, 0.27], [0.23, 0.29, 0.26], [0.28, 0.24, 0.25]]
    centre = centre_and_gradient(true_robot(), q)[0]
    references = tmp_path / 'references.yaml'
    references.write_text(yaml.safe_dump({
        'heights': [{'q': q[0], 'z': float(centre[0, 2]), 'std': 1e-6}],
        'points': [{'q': q[1], 'x': float(centre[1, 0]), 'z': float(centre[1, 2]),
                    'std': {'x': 2e-6, 'z': 1e-6}},
                   {'q': q[2], 'y': float(centre[2, 1]), 'std': 2e-6}]}))
    out = tmp_path / 'calibrated.yaml'
    assert main(['solve', str(dataset), '--references', str(references), '--noise', '1e-6',
                 '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    assert '1 height and 2 point references' in printed
    assert 'absolute reference: measured points' in printed
    saved = yaml.safe_load(out.read_text())['calibration']
    assert saved['height_references'] == 1 and saved['point_references'] == 2


def test_solve_with_fixed_parameters_holds_them(tmp_path, dataset, capsys):
    # Held at the true robot's values (known from homing and the drawing), they stay exactly.
    true = true_robot()
    initial = tmp_path / 'initial.yaml'
    KinematicParameters.from_yaml(NOMINAL_FILE).replace(d01=true.d0[0], alpha=true.alpha).to_yaml(
        initial)
    out = tmp_path / 'calibrated.yaml'
    assert main(['solve', str(dataset), '--nominal', str(initial), '--fix', 'd01', 'alpha',
                 '--out', str(out)]) == 0
    saved = KinematicParameters.from_yaml(out)
    assert saved.d0[0] == true.d0[0] and saved.alpha == true.alpha
    assert 'fixed: d01, alpha' in capsys.readouterr().out


def test_solve_with_a_wrongly_held_parameter_fails_naming_the_misfit(dataset, capsys):
    # alpha held 0.3 deg off: the readings that see alpha cannot be reproduced.
    assert main(['solve', str(dataset), '--fix', 'd01', 'alpha']) == 1
    assert 'cannot be reproduced' in capsys.readouterr().err


def test_solve_failures_exit_1_with_a_message(tmp_path, capsys):
    assert main(['solve', str(tmp_path / 'missing.jsonl')]) == 1
    assert 'does not exist' in capsys.readouterr().err
    few = tmp_path / 'few.jsonl'
    store = ReadingDataset(few)
    for reading in stored_readings()[:6]:
        store.add(reading)
    assert main(['solve', str(few)]) == 1
    assert 'calibration failed: 6 readings' in capsys.readouterr().err
    assert main(['solve', str(few), '--references', str(tmp_path / 'none.yaml')]) == 1
    assert 'cannot read reference file' in capsys.readouterr().err


def test_plan_writes_the_requested_number_of_releases(tmp_path, capsys):
    out = tmp_path / 'plan.yaml'
    assert main(['plan', '--count', '12', '--out', str(out)]) == 0
    assert len(Plan.from_yaml(out)) == 12
    assert 'predicted RMS platform position error' in capsys.readouterr().out


def test_client_without_a_calibrator_says_so(ros_processes):
    process = ros_processes.start('prs3-calib', 'calibrate', '--wait', '1', name='calibrate')
    assert process.wait(TIMEOUT_SEC) == 1
    assert "service '/calibrate' not available within 1 s" in process.output()


def test_calibrate_and_watch_talk_to_the_node(ros_processes, ros_node, tmp_path):
    from prs3_calibration_msgs.msg import SingularReading
    from prs3_calibration_msgs.srv import Calibrate

    namespace = '/cell_7'
    node = ros_processes.start(
        'calibrator', '--ros-args', '-r', f'__ns:={namespace}',
        '-p', f'dataset_file:={tmp_path / "d.jsonl"}', '-p', f'output_file:={tmp_path / "o.yaml"}',
        name='calibrator')
    # Bounds on start-up, not on behaviour: a node starts in seconds on a quiet machine.
    wait_for_service(ros_node, Calibrate, f'{namespace}/calibrate', STARTUP_TIMEOUT_SEC)
    publisher = ros_node.create_publisher(SingularReading, f'{namespace}/singular_readings',
                                          1000)
    assert spin_until(ros_node, lambda: publisher.get_subscription_count() > 0, TIMEOUT_SEC)
    for reading in stored_readings(noise_std=1e-6, seed=4):
        msg = SingularReading(released_joint=reading.released, position=list(reading.q))
        msg.header.stamp.sec, msg.header.stamp.nanosec = reading.stamp
        publisher.publish(msg)
    assert spin_until(ros_node, lambda: (tmp_path / 'd.jsonl').exists() and len(
        (tmp_path / 'd.jsonl').read_text().splitlines()) == 48, TIMEOUT_SEC)
    ros_args = ['--ros-args', '-r', f'__ns:={namespace}']
    watch = ros_processes.start('prs3-calib', 'watch', '--until-done', '--timeout',
                                f'{STARTUP_TIMEOUT_SEC:g}', *ros_args, name='watch')
    # The node's state is latched: once the watcher prints it, its subscription has matched
    # and will see the calibration's first iteration.
    assert spin_until(ros_node, lambda: '] readings 48' in watch.output(), STARTUP_TIMEOUT_SEC), \
        watch.output()
    client = ros_processes.start('prs3-calib', 'calibrate', '--fix', 'd01', *ros_args,
                                 name='calibrate')
    assert client.wait(STARTUP_TIMEOUT_SEC) == 0, client.output()
    assert watch.wait(TIMEOUT_SEC) == 0, watch.output()
    printed = client.output()
    assert 'calibration succeeded: calibrated from 48 readings' in printed
    assert 'absolute reference: held' in printed
    assert 'd01        mm' in printed and '(fixed)' in printed
    watched = watch.output()
    assert '[RUNNING] readings 48, iteration 1,' in watched
    assert '[SUCCEEDED] readings 48' in watched
    assert node.poll() is None


@pytest.mark.parametrize('command', [
    lambda out, data: ['solve', str(data), '--out', out],
    lambda out, data: ['plan', '--count', '48', '--out', out],
])
@pytest.mark.parametrize('make_out', [
    lambda tmp: str(tmp / 'no_such_dir' / 'out.yaml'),
    lambda tmp: str(tmp),                                 # a directory
])
def test_an_unwritable_out_fails_before_the_work(tmp_path, dataset, capsys, command, make_out):
    out = make_out(tmp_path)
    assert main(command(out, dataset)) == 1
    captured = capsys.readouterr()
    assert ('cannot write' in captured.err or 'is a directory' in captured.err), captured.err
    assert out in captured.err
    # Nothing was computed: neither the dataset was read nor the plan search started.
    assert 'readings from' not in captured.out and 'choosing' not in captured.out


def test_a_writable_out_is_only_probed_before_the_work(tmp_path):
    from prs3_calibration.apps.cli import _checked_out

    target = tmp_path / 'later.yaml'
    _checked_out(str(target), 'plan file')
    assert not target.exists()


def test_plan_progress_is_shown_on_a_terminal_only():
    from prs3_calibration.apps.cli import _Progress

    class Terminal(io.StringIO):
        def __init__(self, tty):
            super().__init__()
            self.tty = tty

        def isatty(self):
            return self.tty

    shown = Terminal(True)
    progress = _Progress('optimising', shown)
    for done in range(1, 201):
        progress(done, 200)
    lines = shown.getvalue().split('\r')[1:]
    assert len(lines) == 101                     # once per percent (0 to 100), not per step
    assert lines[-1] == 'optimising: 100 % (200/200)\n'
    silent = Terminal(False)
    _Progress('optimising', silent)(1, 2)
    assert silent.getvalue() == ''
