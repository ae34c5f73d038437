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
Test the calibrator node in its own process, fed SingularReading messages by this test.

The readings are the model's singular readings of the simulated robot for the default plan
(seeded noise), so every outcome is known: bad readings refused, duplicates ignored, a restart
losing nothing, a concurrent request refused at once, and a result identical to the offline
``prs3-calib solve`` of the saved dataset.
"""

import math
import os
import signal

import numpy as np
from prs3_calibration.apps.cli import main as cli_main
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.service.dataset import load_readings
import pytest
from ros_harness import (
    call_service, spin_until, STARTUP_TIMEOUT_SEC, wait_for_matches, wait_for_service)
from synthetic_readings import NOMINAL_FILE, reference_yaml, stored_readings
import yaml

TIMEOUT_SEC = 20.0
NOISE_STD = 1e-6


@pytest.fixture
def messages():
    """Return the interface modules (imported here: core tests run without ROS)."""
    from prs3_calibration_msgs import msg, srv
    from std_srvs.srv import Trigger

    return msg, srv, Trigger


class Calibrator:
    """A calibrator process with its files, and this test's node talking to it."""

    def __init__(self, ros_processes, ros_node, messages, folder, **parameters):
        self.msg, self.srv, self.trigger = messages
        self.processes, self.node, self.folder = ros_processes, ros_node, folder
        self.dataset = folder / 'readings.jsonl'
        self.output = folder / 'calibrated.yaml'
        self.parameters = {'dataset_file': self.dataset, 'output_file': self.output,
                           'noise_std': NOISE_STD, **parameters}
        self.progress = []
        self.published = []
        self.progress_sub = self.node.create_subscription(
            self.msg.CalibrationProgress, 'calibration/progress', self.progress.append, 100)
        # Deep enough to hold a whole burst until the calibrator has it (reliable).
        self.readings_pub = self.node.create_publisher(
            self.msg.SingularReading, 'singular_readings', 10000)

    def start(self):
        arguments = ['--ros-args']
        for name, value in self.parameters.items():
            arguments += ['-p', f'{name}:={value}']
        self.process = self.processes.start('calibrator', *arguments,
                                            name=f'calibrator-{len(self.processes.processes)}')
        self.calibrate_client = wait_for_service(self.node, self.srv.Calibrate, 'calibrate',
                                                 STARTUP_TIMEOUT_SEC)
        self.clear_client = wait_for_service(self.node, self.trigger, 'clear_readings',
                                             TIMEOUT_SEC)
        # Both volatile: what is sent before they match is lost.
        assert wait_for_matches(self.node, [(self.readings_pub, 1), (self.progress_sub, 1)],
                                STARTUP_TIMEOUT_SEC)
        return self

    def publish(self, readings, sequences=None, peak_std=None):
        """Publish StoredReadings, numbered by `sequences` (default: unnumbered)."""
        for n, reading in enumerate(readings):
            msg = self.msg.SingularReading()
            msg.header.stamp.sec, msg.header.stamp.nanosec = reading.stamp
            msg.released_joint = reading.released
            msg.position = [float(v) for v in reading.q]
            msg.fit_rms = reading.fit_rms
            msg.samples_used = reading.samples_used
            if sequences is not None:
                msg.sequence = sequences[n]
            if peak_std is not None:
                msg.peak_std = peak_std
            self.readings_pub.publish(msg)

    def publish_raw(self, released, position, fit_rms=0.0, **fields):
        msg = self.msg.SingularReading(released_joint=released, position=position,
                                       fit_rms=fit_rms, **fields)
        msg.header.stamp.sec = 5
        self.readings_pub.publish(msg)

    def wait_for_readings(self, count, timeout_sec=TIMEOUT_SEC):
        """Wait for a progress report of `count` stored readings; return whether it came."""
        return spin_until(self.node, lambda: any(p.readings == count for p in self.progress),
                          timeout_sec)

    def calibrate(self, fixed=(), **fields):
        request = self.srv.Calibrate.Request(fixed_parameters=list(fixed), **fields)
        return call_service(self.node, self.calibrate_client, request, 60.0)

    def clear(self):
        return call_service(self.node, self.clear_client, self.trigger.Request(), TIMEOUT_SEC)

    def alive(self):
        return self.process.poll() is None


def vector(msg):
    """Return the 12-vector of a KinematicParameters message."""
    return np.array([msg.alpha, msg.beta, msg.r_p, *msg.l, *msg.gamma, *msg.d0])


def test_calibrator_collects_refuses_bad_input_and_calibrates(ros_processes, ros_node,
                                                              messages, tmp_path):
    msg, srv, _ = messages
    references = reference_yaml(tmp_path / 'references.yaml')
    node = Calibrator(ros_processes, ros_node, messages, tmp_path,
                      reference_file=references, min_readings=12).start()

    # No readings yet: a clear refusal naming the parameter, and a FAILED progress report.
    response = node.calibrate()
    assert not response.success
    assert '0 readings collected, at least 12 needed (parameter min_readings)' in response.message
    assert spin_until(ros_node, lambda: any(
        p.state == msg.CalibrationProgress.FAILED for p in node.progress), TIMEOUT_SEC)

    # Long enough a calibration (8 x 48 readings) to send a second request while it runs.
    readings = stored_readings(noise_std=NOISE_STD, seed=7, repeat=8)
    node.publish(readings[:5])
    node.publish_raw(5, [0.3, 0.25, 0.26])                      # no such joint
    node.publish_raw(0, [0.3, float('nan'), 0.26])              # NaN reading
    node.publish_raw(1, [0.3, 0.25, 7.0])                       # implausible 7 m
    node.publish_raw(2, [0.3, 0.25, 0.26], fit_rms=-1.0)        # negative fit RMS
    node.publish(readings[3:])                                  # two re-delivered
    assert node.wait_for_readings(len(readings))
    assert len(node.dataset.read_text().splitlines()) == len(readings)
    log = node.process.output()
    assert 'released_joint must be 0 to 2, got 5' in log
    assert 'position[1] must be finite' in log
    assert 'outside the plausible range' in log
    assert 'fit_rms must be finite and >= 0 m' in log
    assert 'rejected so far: 4' in log
    assert 'duplicates so far: 2' in log

    # An unknown name in the request: refused, naming it.
    response = node.calibrate(['d04'])
    assert not response.success and "unknown parameter 'd04'" in response.message

    # Two requests: the one sent while the first runs is refused at once.
    first = node.calibrate_client.call_async(srv.Calibrate.Request())
    running = spin_until(ros_node, lambda: any(
        p.state == msg.CalibrationProgress.RUNNING and p.iteration >= 1
        for p in node.progress), STARTUP_TIMEOUT_SEC)   # the first iteration: slow under load
    assert running and not first.done()
    second = node.calibrate()
    cleared = node.clear()
    assert not first.done(), 'the refusal had to wait for the running calibration'
    assert not second.success and 'already running' in second.message
    assert not cleared.success and 'calibration is running' in cleared.message
    assert spin_until(ros_node, first.done, 60.0)
    result = first.result()
    assert result.success, result.message
    assert result.readings_used == len(readings)
    assert 'absolute reference: prior' in result.message and result.absolute_reference == 'prior'
    assert result.model == '12' and result.adequate and math.isfinite(result.chi2_per_dof)
    from prs3_calibration.ros.interface import extended_vector
    assert np.all(np.isnan(extended_vector(result.extended_parameters)))

    # Published (transient local: a late subscriber gets it), written, and equal to the answer.
    published = []
    ros_node.create_subscription(
        msg.KinematicParameters, 'calibration/parameters', published.append,
        _transient_local())
    assert spin_until(ros_node, lambda: published, TIMEOUT_SEC)
    assert np.array_equal(vector(published[0]), vector(result.parameters))
    saved = KinematicParameters.from_yaml(node.output)
    assert np.array_equal(saved.as_vector(), vector(result.parameters))
    iterations = [p.iteration for p in node.progress
                  if p.state == msg.CalibrationProgress.RUNNING and p.iteration > 0]
    assert iterations == list(range(1, result.iterations + 1))
    assert node.progress[-1].state == msg.CalibrationProgress.SUCCEEDED

    # The offline solve of the saved dataset reproduces the node's result bit for bit.
    offline = tmp_path / 'offline.yaml'
    assert cli_main(['solve', str(node.dataset), '--nominal', str(NOMINAL_FILE),
                     '--references', str(references), '--noise', str(NOISE_STD),
                     '--out', str(offline)]) == 0
    node_yaml, offline_yaml = (yaml.safe_load(path.read_text())
                               for path in (node.output, offline))
    for key in ('alpha', 'beta', 'r_p', 'l', 'gamma', 'd0', 'std_dev'):
        assert node_yaml[key] == offline_yaml[key], key
    for key in ('rms_residual', 'condition_number', 'iterations', 'readings_used'):
        assert node_yaml['calibration'][key] == offline_yaml['calibration'][key], key
    assert np.array_equal(vector(result.std_dev),
                          np.array(yaml_vector(offline_yaml['std_dev'])))

    # clear_readings archives the dataset; the node is still running throughout.
    cleared = node.clear()
    assert cleared.success and 'archived' in cleared.message
    archived = list(tmp_path.glob('readings.*.jsonl'))
    assert len(archived) == 1 and len(load_readings(archived[0])) == len(readings)
    assert not node.dataset.exists()
    assert spin_until(ros_node, lambda: node.progress[-1].readings == 0, TIMEOUT_SEC)
    assert node.alive()


def yaml_vector(layout):
    """Return the 12-vector of a parameter layout dict (alpha .. d0)."""
    return [layout['alpha'], layout['beta'], layout['r_p'], *layout['l'], *layout['gamma'],
            *layout['d0']]


def _transient_local():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def test_a_crash_and_restart_lose_and_duplicate_nothing(ros_processes, ros_node, messages,
                                                        tmp_path):
    readings = stored_readings(noise_std=NOISE_STD, seed=8)
    node = Calibrator(ros_processes, ros_node, messages, tmp_path).start()
    node.publish(readings[:20])
    assert node.wait_for_readings(20)
    os.kill(node.process.pid, signal.SIGKILL)       # a crash: no shutdown code runs
    node.process.wait(TIMEOUT_SEC)
    node.progress.clear()
    node.start()
    # Discovery may still list the killed node's endpoints for a while, so the new one may
    # not be matched yet, and the new process may still be starting: send again until it
    # reports them all (copies are ignored anyway).
    for _ in range(int(STARTUP_TIMEOUT_SEC / 2.0)):
        node.publish(readings[15:])                  # 15-19 again: re-delivered copies
        if node.wait_for_readings(len(readings), timeout_sec=2.0):
            break
    stored = load_readings(node.dataset)
    assert [(r.released, tuple(r.q)) for r in stored] == [
        (r.released, r.q) for r in readings]
    output = node.process.output()
    assert '20 loaded' in output
    duplicates = [int(line.rsplit(' ', 1)[1]) for line in output.splitlines()
                  if 'duplicates so far:' in line]
    assert duplicates and duplicates[-1] >= 5
    response = node.calibrate()
    assert response.success, response.message
    assert response.readings_used == len(readings)


@pytest.mark.parametrize('parameter, value, message', [
    ('nominal_file', '/nonexistent/nominal.yaml',
     'nominal_file: cannot read parameter file /nonexistent/nominal.yaml'),
    ('nominal_file', str(NOMINAL_FILE.parent / 'demo_plan.yaml'),
     'nominal_file: ' + str(NOMINAL_FILE.parent / 'demo_plan.yaml') + ': missing parameter'),
    ('noise_std', '-1.0', 'noise_std must be >= 0 m'),
    ('fixed_parameters', '[d04]', "fixed_parameters: unknown parameter 'd04'"),
])
def test_bad_parameters_stop_the_node_at_start_with_a_message(ros_processes, tmp_path,
                                                              parameter, value, message):
    process = ros_processes.start(
        'calibrator', '--ros-args', '-p', f'dataset_file:={tmp_path / "d.jsonl"}',
        '-p', f'{parameter}:={value}', name='calibrator')
    assert process.wait(STARTUP_TIMEOUT_SEC) == 2
    output = process.output()
    assert message in output and 'Traceback' not in output


def test_without_a_reference_the_common_height_stays_at_the_initial_value(
        ros_processes, ros_node, messages, tmp_path):
    """The default plan, 1 um noise, from nominal, no reference: the height is held, and said."""
    from synthetic_readings import true_robot

    readings = stored_readings(noise_std=NOISE_STD, seed=3)
    calibrator = Calibrator(ros_processes, ros_node, messages, tmp_path,
                            nominal_file=NOMINAL_FILE).start()
    calibrator.publish(readings)
    assert calibrator.wait_for_readings(len(readings)), ros_processes.report()
    result = calibrator.calibrate()
    assert result.success, result.message
    assert result.absolute_reference == 'held'
    assert 'initial' in result.reference_note and 'tolerance' in result.reference_note
    nominal = KinematicParameters.from_yaml(NOMINAL_FILE)
    truth = true_robot()
    common_error = abs(np.mean(vector(result.parameters)[9:]) - np.mean(truth.d0))
    assert common_error <= abs(np.mean(nominal.d0) - np.mean(truth.d0)) + 1e-12


def test_the_request_names_the_model_and_auto_returns_the_simplest_adequate(
        ros_processes, ros_node, messages, tmp_path):
    from prs3_calibration.core.extended_model import ExtendedParameters, load_parameters
    from prs3_calibration.core.plan import Plan
    from prs3_calibration.core.readings import full_readings
    from prs3_calibration.core.singularity import solve_folds
    from prs3_calibration.ros.interface import extended_vector
    from prs3_calibration.service.dataset import checked_reading
    from prs3_calibration.simulation.as_built import as_built
    from synthetic_readings import true_robot

    msg, _, _ = messages
    levels = np.linspace(0.235, 0.295, 4)
    pairs = np.array([(a, b) for a in levels for b in levels])
    plan = Plan(np.repeat(np.arange(3), len(pairs)), np.tile(pairs, (3, 1)))
    robot = as_built(true_robot(), np.random.default_rng(12), 3e-4, math.radians(0.2))
    folds = solve_folds(robot, plan.released, plan.q_locked)
    exact = full_readings(plan.released, plan.q_locked, folds.q_star)
    readings = [checked_reading(int(j), q, (1000, 1000 * n), 1e-8, 25)
                for n, (j, q) in enumerate(zip(plan.released, exact))]
    # Exact readings with a declared 0.1 um precision: the 12-parameter fit of this robot as
    # built leaves micrometre residuals (inadequate), the extended one fits.
    node = Calibrator(ros_processes, ros_node, messages, tmp_path, noise_std=1e-7,
                      min_readings=12).start()
    node.publish(readings)
    assert node.wait_for_readings(len(readings))

    response = node.calibrate(model='36')
    assert not response.success
    assert "request model: unknown model '36'; accepted:" in response.message
    assert "'12', 'extended', 'auto'" in response.message
    assert not node.output.exists() and response.model == '12'

    response = node.calibrate(model='auto')
    assert response.success, response.message
    assert response.model == 'extended' and response.adequate
    assert 'auto: chose the extended model' in response.message
    assert math.isfinite(response.chi2_per_dof)
    fitted = np.array(extended_vector(response.extended_parameters))
    assert np.all(np.isfinite(fitted))
    assert np.all(np.isfinite(extended_vector(response.extended_std_dev)))
    assert np.all(np.isnan(vector(response.std_dev)))
    saved = load_parameters(node.output)
    assert isinstance(saved, ExtendedParameters)
    assert np.array_equal(saved.as_vector(), fitted)
    published = []
    ros_node.create_subscription(msg.ExtendedParameters, 'calibration/extended_parameters',
                                 published.append, _transient_local())
    assert spin_until(ros_node, lambda: published, TIMEOUT_SEC)
    assert np.array_equal(extended_vector(published[0]), fitted)

    # A restart resumes the extended file; an empty request fits the node's model parameter
    # (default '12'), which cannot fit this robot: it fails, and the extended result is kept.
    os.kill(node.process.pid, signal.SIGKILL)
    node.process.wait(TIMEOUT_SEC)
    node.progress.clear()
    node.start()
    # Its first progress reports (repeated while idle) say the new process is up and serving.
    assert node.wait_for_readings(len(readings), STARTUP_TIMEOUT_SEC)
    assert f'resuming from {node.output}' in node.process.output()
    response = node.calibrate()
    assert not response.success
    assert 'the model does not fit the readings' in response.message
    assert "try the extended model (model='extended')" in response.message
    assert response.model == 'extended' and response.adequate
    assert np.array_equal(extended_vector(response.extended_parameters), fitted)
    assert np.array_equal(load_parameters(node.output).as_vector(), fitted)
