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
ROS domain of their own (localhost discovery), runs the plan, waits for its readings, calls
``calibrate`` and compares the published parameters with the simulated truth. Only this
summary reads the truth; the calibrator starts from the nominal robot and gets, as a homing
measurement would give it, the true d01 as a tight prior (unless ``--no-reference``). rclpy is
imported only inside :func:`run`.
"""

import contextlib
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
from prs3_calibration.apps.report import parameter_table
from prs3_calibration.core.model import KinematicParameters, PARAMETER_NAMES
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.planning import validate
from prs3_calibration.service.dataset import ReadingDataset
from prs3_calibration.service.paths import config_file
from prs3_calibration.service.solve import solve, solve_settings

#: Standard deviation (m) of the homing reference for d01 given to the calibrator.
HOMING_STD = 1e-7
NODE_START_TIMEOUT_SEC = 30.0
READINGS_AFTER_PLAN_SEC = 3.0
CONNECT_SETTLE_SEC = 1.0
STOP_TIMEOUT_SEC = 5.0
EVENTS_TOPIC = 'driver_sim/events'


class DemoError(RuntimeError):
    """The demo could not run to the end; the message says where it stopped."""


def _say(text=''):
    print(text, flush=True)


def executable(name):
    """Return the console script `name` installed beside this interpreter (or by ament)."""
    candidates = [Path(sys.executable).parent / name]
    with contextlib.suppress(ImportError, LookupError, OSError, ValueError):
        from ament_index_python.packages import get_package_prefix

        candidates.append(Path(get_package_prefix('prs3_calibration')) / 'lib'
                          / 'prs3_calibration' / name)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise DemoError(f'executable {name!r} not found in ' + ', '.join(map(str, candidates)))


class NodeGroup:
    """Node processes of the demo, each in its own process group, logs in `log_dir`."""

    def __init__(self, env, log_dir):
        self.env = env
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.processes = {}

    def start(self, name, parameters):
        """
        Start console script `name` with its installed parameter file and `parameters`.

        The file is ``config/<name>.yaml`` when the package has one (what a launch file would
        pass); `parameters` {name: value} override it.
        """
        arguments = ['--ros-args']
        with contextlib.suppress(FileNotFoundError):
            arguments += ['--params-file', str(config_file(f'{name}.yaml'))]
        for key, value in parameters.items():
            arguments += ['-p', f'{key}:={value}']
        with open(self.log_dir / f'{name}.log', 'wb') as log:
            self.processes[name] = subprocess.Popen(
                [str(executable(name)), *arguments], env=self.env, stdin=subprocess.DEVNULL,
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def check_running(self):
        """Raise DemoError with its log's end if a node has exited."""
        for name, process in self.processes.items():
            if process.poll() is not None:
                raise DemoError(f'{name} exited with status {process.returncode}:\n'
                                + self.tail(name))

    def tail(self, name, lines=15):
        """Return the last `lines` lines of node `name`'s log."""
        text = (self.log_dir / f'{name}.log').read_text(errors='replace')
        return '\n'.join(text.splitlines()[-lines:])

    def stop_all(self):
        """Stop every node: SIGTERM, wait, then SIGKILL; return True if one was killed."""
        for process in self.processes.values():
            if process.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(process.pid, signal.SIGTERM)
        killed = False
        for process in self.processes.values():
            try:
                process.wait(STOP_TIMEOUT_SEC)
            except subprocess.TimeoutExpired:
                killed = True
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(process.pid, signal.SIGKILL)
                process.wait(STOP_TIMEOUT_SEC)
        return killed


def clean_shared_memory():
    """Remove Fast DDS shared-memory files left by killed nodes (``fastdds shm clean``)."""
    tool = Path(sys.prefix) / 'tools' / 'fastdds' / 'fastdds.py'
    if tool.exists():
        subprocess.run([sys.executable, str(tool), 'shm', 'clean'], check=False,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30)


@contextlib.contextmanager
def isolated_domain():
    """Yield a ROS_DOMAIN_ID no other coordinated process uses (ros-domain-coordinator)."""
    try:
        import domain_coordinator
    except ImportError:
        raise DemoError('the demo needs the ros-domain-coordinator package to choose a free '
                        'ROS domain (bash scripts/bootstrap.sh installs it)') from None
    with domain_coordinator.domain_id() as domain:
        yield domain


def node_environment(domain):
    """Return the environment for the demo's nodes: its domain, localhost discovery."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    if (Path(sys.prefix) / 'share' / 'ament_index').is_dir():
        # This interpreter's prefix is a ROS prefix (PyPI wheels): let ament find it.
        parts = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
        env['AMENT_PREFIX_PATH'] = os.pathsep.join(
            [sys.prefix] + [p for p in parts if p != sys.prefix])
    return env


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
        nodes.check_running()
        if time.monotonic() > deadline:
            raise DemoError(f'timed out after {timeout_sec:g} s waiting for {what}')
        session.spin_until(condition, 0.2)


def run_nodes(args, files, domain):
    """Run the three nodes, the plan and the calibration; return (response, collector)."""
    from prs3_calibration.ros.client import parameters_vector, RosSession

    nodes = NodeGroup(node_environment(domain), files['out'] / 'logs')
    collector = Collector()
    try:
        nodes.start('calibrator', {
            'nominal_file': files['nominal'], 'dataset_file': files['dataset'],
            # Reading noise unknown (0): the std devs come from the fit's residuals, since the
            # detector's peak fit averages encoder samples and beats the encoder noise.
            'output_file': files['output'], 'noise_std': 0.0,
            'reference_file': files['references'] or ''})
        # The events executor needs ~4x less CPU per message: headroom for a loaded machine
        # and for streams above 1 kHz (time_scale > 1).
        nodes.start('detector', {'executor': 'events'})
        nodes.start('driver_sim', {
            'robot_file': files['truth'], 'plan_file': files['plan'],
            'encoder_noise_std': args.noise, 'encoder_resolution': args.resolution,
            'time_scale': args.time_scale, 'seed': args.seed})
        with RosSession('prs3_calib_demo', domain_id=domain) as session:
            session.subscribe_progress(collector.on_progress)
            session.subscribe_events(EVENTS_TOPIC, collector.on_event)
            session.subscribe_parameters(collector.parameters.append)
            graph = session.node

            def connected():
                return (graph.count_subscribers('joint_states') >= 1
                        and graph.count_publishers('singular_readings') >= 1
                        and graph.count_subscribers('singular_readings') >= 1
                        and graph.count_publishers(EVENTS_TOPIC) >= 1)
            _wait(session, nodes, connected, NODE_START_TIMEOUT_SEC, 'the three nodes to connect')
            # The graph lists an endpoint before every peer has matched it: give the
            # driver -> detector link a moment, or the first release may be missed.
            session.spin_for(CONNECT_SETTLE_SEC)
            started = session.trigger('run_plan', NODE_START_TIMEOUT_SEC)
            if not started.success:
                raise DemoError(f'driver_sim refused run_plan: {started.message}')
            _say(f'driver_sim: {started.message}')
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
            response = session.calibrate(wait_sec=NODE_START_TIMEOUT_SEC,
                                         timeout_sec=args.timeout)
            if response.success:
                _wait(session, nodes, lambda: collector.parameters, 10.0,
                      'calibration/parameters')
                published = parameters_vector(collector.parameters[-1])
                if published != parameters_vector(response.parameters):
                    raise DemoError('the parameters published on calibration/parameters '
                                    'differ from the calibrate answer')
            else:
                session.spin_for(0.2)
    finally:
        if nodes.stop_all():
            clean_shared_memory()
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
    with isolated_domain() as domain:
        _say(f'  ROS_DOMAIN_ID {domain} (reserved), discovery LOCALHOST')
        response, collector = run_nodes(args, files, domain)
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
    before = validate(nominal, truth)
    summary['pose_error_before'] = before.rms_position
    if success:
        estimate = KinematicParameters.from_vector(parameters_vector(response.parameters))
        std_dev = np.array(parameters_vector(response.std_dev))
        after = validate(estimate, truth)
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
