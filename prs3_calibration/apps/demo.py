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
``prs3-calib demo``: the simulated end-to-end calibration, three nodes over DDS.

Starts ``driver_sim`` (the simulated robot, true parameters from
``config/simulated_robot.yaml``), ``detector`` and ``calibrator`` as separate processes on a
ROS domain of their own (localhost discovery), wired as ``launch/demo.launch.py`` wires them
(:data:`prs3_calibration.service.wiring.DEMO_SYSTEM`), runs the plan, waits for its readings,
calls ``calibrate`` and compares the published parameters with the simulated truth. Only this
summary reads the truth; the calibrator starts from the nominal robot and gets, as a homing
measurement would give it, the true d01 as a tight prior (unless ``--no-reference``). rclpy is
imported only inside :func:`run`.
"""

import contextlib
import json
from pathlib import Path
import tempfile
import time

import numpy as np
from prs3_calibration.apps.report import parameter_table
from prs3_calibration.core.model import KinematicParameters, PARAMETER_NAMES
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.pose_error import pose_error
from prs3_calibration.service.dataset import ReadingDataset
from prs3_calibration.service.node_processes import (
    NodeProcessError, NodeProcesses, reserved_domain_id, ros_environment)
from prs3_calibration.service.paths import config_file
from prs3_calibration.service.solve import solve, solve_settings
from prs3_calibration.service.wiring import (
    DEMO_SYSTEM, DRIVER_SIM, JOINT_STATES_TOPIC, READINGS_TOPIC)

#: Standard deviation (m) of the homing reference for d01 given to the calibrator.
HOMING_STD = 1e-7
#: Longest wait for the nodes to come up, s (each imports numpy, scipy and rclpy).
NODE_START_TIMEOUT_SEC = 120.0
READINGS_AFTER_PLAN_SEC = 3.0


class DemoError(RuntimeError):
    """The demo could not run to the end; the message says where it stopped."""


def _say(text=''):
    print(text, flush=True)


def write_references(path, truth):
    """Write the homing reference: the true d01 as a prior of HOMING_STD (m)."""
    d01 = float(truth.d0[0])
    Path(path).write_text(
        '# Homing reference of the demo: d01 of the simulated robot, as a homing switch\n'
        f'# would measure it (std {HOMING_STD:g} m).\n'
        f'priors:\n  d01: {{value: {d01!r}, std: {HOMING_STD!r}}}\n')
    return Path(path)


def match_releases(events, stored):
    """
    Pair each finished release with the singular reading whose stamp falls inside it.

    `events`: the driver's event dicts; `stored`: StoredReadings. Return a list of
    (release index, released joint, locked (2,) m, true peak m or None, reading or None).
    """
    started = {e['index']: e for e in events if e.get('event') == 'release_started'}
    pairs = []
    for event in events:
        if event.get('event') != 'release_finished' or event.get('outcome') != 'passed_fold':
            continue
        begin = started.get(event['index'], {}).get('stamp', -np.inf)
        inside = [r for r in stored if r.released == event['released']
                  and begin <= r.stamp[0] + r.stamp[1] * 1e-9 <= event['end_stamp']]
        pairs.append((event['index'], event['released'], event['locked'],
                      event.get('true_peak'), inside[0] if inside else None))
    return pairs


def detection_summary(pairs):
    """Return lines on how many releases the detector caught and how close it came."""
    caught = [(truth, r) for _, _, _, truth, r in pairs if r is not None and truth is not None]
    lines = [f'detector: {sum(r is not None for *_, r in pairs)} of {len(pairs)} releases '
             f'that passed their fold gave a singular reading']
    if caught:
        errors = np.array([r.q[r.released] - truth for truth, r in caught])
        lines.append(f'  detected - true peak (simulator ground truth): RMS '
                     f'{np.sqrt(np.mean(errors ** 2)) * 1e6:.3g} um, max '
                     f'{np.max(np.abs(errors)) * 1e6:.3g} um')
    for index, joint, locked, _, reading in pairs:
        if reading is None:
            lines.append(f'  WARNING: no reading for release {index + 1} (joint {joint}, '
                         f'locked {locked} m)')
    return lines


class Collector:
    """What the demo's client node hears: progress, driver events, published parameters."""

    def __init__(self):
        self.readings = 0
        self.costs = []
        self.events = []
        self.parameters = []
        self.plan_complete = None
        self.finished = 0

    def on_progress(self, msg):
        from prs3_calibration_msgs.msg import CalibrationProgress

        self.readings = max(self.readings, msg.readings)
        if msg.state == CalibrationProgress.RUNNING and msg.iteration > 0:
            self.costs.append(msg.cost)

    def on_event(self, event):
        self.events.append(event)
        if event.get('event') == 'release_finished':
            self.finished += 1
            if self.finished % 12 == 0 or self.finished == event.get('count'):
                _say(f'  {self.finished}/{event["count"]} releases done, '
                     f'{self.readings} singular readings stored')
        elif event.get('event') == 'plan_complete':
            self.plan_complete = event


def _wait(session, nodes, condition, timeout_sec, what):
    deadline = time.monotonic() + timeout_sec
    while not condition():
        try:
            nodes.raise_if_exited()
        except NodeProcessError as error:
            raise DemoError(str(error)) from None
        if time.monotonic() > deadline:
            raise DemoError(f'timed out after {timeout_sec:g} s waiting for {what}')
        session.spin_until(condition, 0.2)


def node_overrides(args, files):
    """Return the demo's parameters {node name: {name: value}} over the system's wiring."""
    return {
        # Reading noise unknown (0): the std devs come from the fit's residuals, since the
        # detector's peak fit averages encoder samples and beats the encoder noise.
        'calibrator': {'nominal_file': files['nominal'], 'dataset_file': files['dataset'],
                       'output_file': files['output'], 'noise_std': 0.0,
                       'reference_file': files['references'] or ''},
        'driver_sim': {'robot_file': files['truth'], 'plan_file': files['plan'],
                       'encoder_noise_std': args.noise, 'encoder_resolution': args.resolution,
                       'time_scale': args.time_scale, 'seed': args.seed},
    }


def run_nodes(args, files, domain):
    """Run the three nodes, the plan and the calibration; return (response, collector)."""
    from prs3_calibration.ros.client import parameters_vector, RosSession

    collector = Collector()
    overrides = node_overrides(args, files)
    with NodeProcesses(ros_environment(domain), files['out'] / 'logs') as nodes, \
            RosSession('prs3_calib_demo', domain_id=domain) as session:
        # Transient local, as published: no event is lost to a late match.
        session.subscribe_events(collector.on_event)
        session.subscribe_progress(collector.on_progress)
        session.subscribe_parameters(collector.parameters.append)
        graph = session.node
        receivers = [node for node in DEMO_SYSTEM if node.name != DRIVER_SIM.name]
        driver = next(node for node in DEMO_SYSTEM if node.name == DRIVER_SIM.name)
        for node in receivers:
            nodes.start_node(node, overrides.get(node.name))

        def receivers_up():
            return (graph.count_subscribers(JOINT_STATES_TOPIC) >= 1
                    and graph.count_publishers(READINGS_TOPIC) >= 1
                    and graph.count_subscribers(READINGS_TOPIC) >= 1)
        # The calibrator and the detector listen before the driver exists; the driver then
        # runs its plan once its own joint_states publisher has matched the detector
        # (auto_start with min_subscribers, in the wiring), so the first release is heard.
        _wait(session, nodes, receivers_up, NODE_START_TIMEOUT_SEC, 'the detector and the '
              'calibrator to start')
        nodes.start_node(driver, overrides[driver.name])
        _wait(session, nodes, lambda: collector.events, NODE_START_TIMEOUT_SEC,
              'driver_sim to start its plan')
        _say(f'driver_sim: plan started: {collector.events[0]["count"]} releases')
        _wait(session, nodes, lambda: collector.plan_complete is not None, args.timeout,
              'the plan to complete')
        complete = collector.plan_complete
        passed = complete['outcomes'].get('passed_fold', 0)
        _say(f'plan complete: outcomes {complete["outcomes"]}, '
             f'{complete["simulated_sec"]:.1f} s simulated in {complete["wall_sec"]:.1f} s')
        with contextlib.suppress(DemoError):
            _wait(session, nodes, lambda: collector.readings >= passed,
                  READINGS_AFTER_PLAN_SEC, 'the last readings')
        if collector.readings < passed:
            _say(f'WARNING: {collector.readings} readings stored for {passed} releases '
                 f'that passed their fold (detector summary below; logs in '
                 f'{nodes.log_dir})')
        _say(f'calling calibrate on {collector.readings} readings ...')
        response = session.calibrate(wait_sec=NODE_START_TIMEOUT_SEC, timeout_sec=args.timeout)
        if response.success:
            _wait(session, nodes, lambda: collector.parameters, 10.0,
                  'calibration/parameters')
            published = parameters_vector(collector.parameters[-1])
            if published != parameters_vector(response.parameters):
                raise DemoError('the parameters published on calibration/parameters '
                                'differ from the calibrate answer')
        else:
            session.spin_for(0.2)
    return response, collector


def _files(args, out):
    files = {'out': out, 'dataset': out / 'readings.jsonl', 'output': out / 'calibrated.yaml'}
    try:
        files['nominal'] = config_file('nominal_robot.yaml')
        files['truth'] = config_file('simulated_robot.yaml')
        files['plan'] = Path(args.plan) if args.plan else config_file('demo_plan.yaml')
    except FileNotFoundError as error:
        raise DemoError(str(error)) from None
    return files


def run(args):
    """Run the demo with the parsed ``prs3-calib demo`` arguments; return success (bool)."""
    from prs3_calibration.ros.client import parameters_vector

    wall_start = time.monotonic()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix='prs3-calib-demo-'))
    out.mkdir(parents=True, exist_ok=True)
    files = _files(args, out)
    try:
        plan = Plan.from_yaml(files['plan'])
        nominal = KinematicParameters.from_yaml(files['nominal'])
        truth = KinematicParameters.from_yaml(files['truth'])
    except ValueError as error:
        raise DemoError(str(error)) from None
    if files['dataset'].exists():
        raise DemoError(f'{files["dataset"]} exists already: give an empty --out folder')
    files['references'] = (None if args.no_reference
                           else write_references(out / 'references.yaml', truth))
    _say('prs3-calib demo: simulated 3-PRS self-calibration, driver_sim -> detector -> '
         'calibrator over DDS')
    _say(f'  plan {files["plan"]} ({len(plan)} releases); encoder noise {args.noise:g} m, '
         f'resolution {args.resolution:g} m; output in {out}')
    _say('  the calibrator starts from the nominal robot; the true robot '
         f'({files["truth"].name}) is used only by the simulator and this summary')
    if files['references']:
        _say(f'  absolute reference: homing-style known d01 = {truth.d0[0] * 1e3:.6f} mm from '
             f'the simulated robot, a prior of std {HOMING_STD * 1e6:g} um')
    else:
        _say('  absolute reference: none (--no-reference): the platform height is weakly '
             'determined')
    try:
        with reserved_domain_id() as domain:
            _say(f'  ROS_DOMAIN_ID {domain} (reserved), discovery LOCALHOST')
            response, collector = run_nodes(args, files, domain)
    except NodeProcessError as error:
        raise DemoError(str(error)) from None
    success = bool(response.success)
    _say(('calibration succeeded: ' if success else 'CALIBRATION FAILED: ') + response.message)
    stored = (ReadingDataset(files['dataset'], repair=False).readings
              if files['dataset'].exists() else [])
    for line in detection_summary(match_releases(collector.events, stored)):
        _say(line)
    summary = {'success': success, 'parameter_names': list(PARAMETER_NAMES),
               'nominal': nominal.as_vector().tolist(), 'estimate': None, 'std_dev': None,
               'true': truth.as_vector().tolist(), 'readings': int(collector.readings),
               'pose_error_before': None, 'pose_error_after': None,
               'pose_error_after_relative': None}
    before = pose_error(nominal, truth)
    summary['pose_error_before'] = before.rms_position
    if success:
        estimate = KinematicParameters.from_vector(parameters_vector(response.parameters))
        std_dev = np.array(parameters_vector(response.std_dev))
        after = pose_error(estimate, truth)
        summary.update(estimate=estimate.as_vector().tolist(), std_dev=std_dev.tolist(),
                       readings=int(response.readings_used),
                       pose_error_after=after.rms_position,
                       pose_error_after_relative=after.rms_position_relative)
        _report(args, files, nominal, truth, estimate, std_dev, before, after, collector,
                stored)
    else:
        _say(f'pose error with the nominal parameters: {before.rms_position * 1e6:.4g} um RMS')
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + '\n')
        _say(f'summary written to {args.json}')
    _say(f'demo finished in {time.monotonic() - wall_start:.1f} s wall time; files in {out}')
    return success


def _report(args, files, nominal, truth, estimate, std_dev, before, after, collector, stored):
    from prs3_calibration.apps.plots import plot_convergence, plot_pose_errors, plot_residuals

    _say()
    _say(parameter_table(estimate.as_vector(), std_dev, nominal.as_vector(), truth.as_vector()))
    _say('(error = estimate - true; err/std in reported standard deviations)')
    _say()
    _say(f'platform position error over {after.poses} working-space poses, vs the true robot:')
    _say(f'  before (nominal):   RMS {before.rms_position * 1e6:10.4g} um, max '
         f'{before.max_position * 1e6:.4g} um')
    _say(f'  after (calibrated): RMS {after.rms_position * 1e6:10.4g} um, max '
         f'{after.max_position * 1e6:.4g} um; without the common vertical offset '
         f'({after.vertical_offset * 1e6:+.3g} um): RMS '
         f'{after.rms_position_relative * 1e6:.4g} um')
    _say(f'  improvement: {before.rms_position / after.rms_position:.0f}x')
    # The offline solve of the saved dataset, as `prs3-calib solve` runs it.
    readings = [r.reading() for r in stored]
    settings = solve_settings((), files['references'], None)
    offline = solve(readings, nominal, settings)
    identical = np.array_equal(offline.parameters.as_vector(), estimate.as_vector())
    _say(f'offline `prs3-calib solve` of {files["dataset"].name}: '
         + ("identical to the node's result" if identical else
            "DIFFERS from the node's result"))
    dof = max(len(readings) - len(offline.free), 1)
    reading_noise = offline.rms_residual * np.sqrt(len(readings) / dof)
    _say(f'reading noise estimated from the fit: {reading_noise * 1e6:.3g} um (encoder noise '
         f'{args.noise * 1e6:.3g} um: the peak fit of the detector averages samples); the std '
         'devs above are scaled to it')
    released = [r.released for r in readings]
    plots = [
        plot_residuals(files['out'] / 'residuals.png', released, offline.residuals,
                       reading_noise or None),
        plot_convergence(files['out'] / 'convergence.png', collector.costs),
        plot_pose_errors(files['out'] / 'pose_error.png',
                         ['nominal', 'calibrated', 'calibrated,\nno vertical offset'],
                         [before.rms_position, after.rms_position,
                          after.rms_position_relative],
                         [before.max_position, after.max_position,
                          after.max_position_relative]),
    ]
    _say('plots: ' + ', '.join(str(p) for p in plots))
