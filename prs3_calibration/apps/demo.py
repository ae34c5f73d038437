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

Starts ``driver_sim`` (the simulated robot: ``--robot simulated``, config/simulated_robot.yaml,
which the 12-parameter model matches, or ``manufactured``, config/manufactured_robot.yaml, with
machining errors beyond the 12 parameters, or a truth YAML), ``detector`` and ``calibrator`` as
separate processes on a ROS domain of their own (localhost discovery), wired as
``launch/demo.launch.py`` wires them (:data:`prs3_calibration.service.wiring.DEMO_SYSTEM`),
runs the plan the package recommends for that robot, waits for its readings, calls
``calibrate`` once per model ('12', then 'extended' for a robot beyond the 12 parameters) and
compares each result with the simulated truth, side by side (:mod:`.demo_models`). A fit the
calibrator refuses (inadequate, say) keeps its previous parameters, so the next model starts
from those, not from the refused fit. Only this summary reads the truth; the calibrator starts
from the nominal robot and gets, as a homing measurement would give it, the true d01 as a
tight prior (unless ``--no-reference``). rclpy is imported only inside :func:`run`.
"""

import contextlib
import json
import math
from pathlib import Path
import tempfile
import time

import numpy as np
from prs3_calibration.apps.demo_models import (
    aligned, DEFAULT_MODELS, DEFAULT_PLANS, evaluate, MODEL_LABELS, ModelOutcome, resolve_robot)
from prs3_calibration.apps.report import (
    identifiable_error_table, model_comparison_table, parameter_table)
from prs3_calibration.core.calibration import CalibrationError
from prs3_calibration.core.extended_model import EXTENDED_MODEL, ExtendedParameters
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.pose_error import pose_error
from prs3_calibration.core.singularity import LOCKED_JOINTS, solve_folds
from prs3_calibration.service.dataset import ReadingDataset
from prs3_calibration.service.model_choice import solve_model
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
#: After the plan, wait for the last readings while they keep coming: give up once none has
#: arrived for this long (s), a CPU-starved detector may still be working through its queue.
READINGS_AFTER_PLAN_SEC = 10.0
#: Peak speed of the driver's commanded moves between releases, m/s: half the simulated time
#: of the extended plan is moves at the driver's default 0.2 m/s (kinematic, they do not touch
#: the releases' physics).
MOVE_SPEED = 0.5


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
        self.extended = []
        self.costs_of = {}
        self.stored_at_call = {}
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
        # noise_std 0: each reading's precision is the standard error the detector's peak fit
        # reports (stored with it), so covariances are absolute and the chi-square test says
        # whether a model fits.
        'calibrator': {'nominal_file': files['nominal'], 'dataset_file': files['dataset'],
                       'output_file': files['output'], 'noise_std': 0.0,
                       'reference_file': files['references'] or ''},
        'driver_sim': {'robot_file': files['truth'], 'plan_file': files['plan'],
                       'encoder_noise_std': args.noise, 'encoder_resolution': args.resolution,
                       'time_scale': args.time_scale, 'seed': args.seed,
                       'move_speed': MOVE_SPEED},
    }


def run_nodes(args, files, domain, models):
    """
    Run the three nodes and the plan, then one calibration per model, in order.

    Return ({model: Calibrate response}, collector).
    """
    from prs3_calibration.ros.client import RosSession

    collector = Collector()
    overrides = node_overrides(args, files)
    with NodeProcesses(ros_environment(domain), files['out'] / 'logs') as nodes, \
            RosSession('prs3_calib_demo', domain_id=domain) as session:
        # Transient local, as published: no event is lost to a late match.
        session.subscribe_events(collector.on_event)
        session.subscribe_progress(collector.on_progress)
        session.subscribe_parameters(collector.parameters.append)
        session.subscribe_extended_parameters(collector.extended.append)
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
        waits = complete.get('publish_waits', 0)
        _say(f'plan complete: outcomes {complete["outcomes"]}, '
             f'{complete["simulated_sec"]:.1f} s simulated in {complete["wall_sec"]:.1f} s'
             + (f'; driver_sim waited {waits} times ({complete["publish_wait_sec"]:.1f} s) '
                'for the detector to catch up' if waits else ''))
        _wait_for_readings(session, nodes, collector, passed)
        if collector.readings < passed:
            _say(f'WARNING: {collector.readings} readings stored for {passed} releases '
                 f'that passed their fold (detector summary below; logs in '
                 f'{nodes.log_dir})')
        answers = {}
        for model in models:
            _say(f'calling calibrate (model {model!r}) on {collector.readings} readings ...')
            collector.costs = []
            collector.stored_at_call[model] = _stored_count(files['dataset'])
            answers[model] = session.calibrate(wait_sec=NODE_START_TIMEOUT_SEC,
                                               timeout_sec=args.timeout, model=model)
            collector.costs_of[model] = collector.costs
            if answers[model].success:
                _check_published(session, nodes, collector, answers[model])
        session.spin_for(0.2)
    return answers, collector


def _stored_count(path):
    """Return how many readings the dataset file holds now (0 when there is none)."""
    return len(ReadingDataset(path, repair=False).readings) if Path(path).exists() else 0


def _wait_for_readings(session, nodes, collector, count):
    """Wait until `count` readings are stored, or none has arrived for a while."""
    while collector.readings < count:
        seen = collector.readings
        with contextlib.suppress(DemoError):
            _wait(session, nodes, lambda: collector.readings > seen,
                  READINGS_AFTER_PLAN_SEC, 'the last readings')
        if collector.readings == seen:
            return


def _check_published(session, nodes, collector, response):
    """Raise DemoError unless the calibrator published the parameters it answered with."""
    from prs3_calibration.ros.client import extended_vector, parameters_vector

    if response.model == 'extended':
        received, vector, answered = collector.extended, extended_vector, \
            extended_vector(response.extended_parameters)
        topic = 'calibration/extended_parameters'
    else:
        received, vector, answered = collector.parameters, parameters_vector, \
            parameters_vector(response.parameters)
        topic = 'calibration/parameters'
    with contextlib.suppress(DemoError):
        _wait(session, nodes, lambda: received and vector(received[-1]) == answered, 10.0,
              topic)
    if not received or vector(received[-1]) != answered:
        raise DemoError(f'the parameters published on {topic} differ from the calibrate '
                        'answer (or none arrived within 10 s)')


def _files(args, out, robot):
    files = {'out': out, 'dataset': out / 'readings.jsonl', 'output': out / 'calibrated.yaml',
             'truth': robot.path}
    try:
        files['nominal'] = config_file('nominal_robot.yaml')
        files['plan'] = (Path(args.plan) if args.plan else
                         config_file(DEFAULT_PLANS[robot.truth.model.name]))
    except FileNotFoundError as error:
        raise DemoError(str(error)) from None
    return files


def _introduce(args, files, robot, plan, models, out):
    _say('prs3-calib demo: simulated 3-PRS self-calibration, driver_sim -> detector -> '
         'calibrator over DDS')
    _say(f'  robot {robot.name!r}: {robot.description} ({files["truth"].name}, '
         f'{robot.truth.model.name} model); used only by the simulator and this summary')
    _say(f'  plan {files["plan"]} ({len(plan)} releases); encoder noise {args.noise:g} m, '
         f'resolution {args.resolution:g} m; time scale {args.time_scale:g}; output in {out}')
    _say('  the calibrator starts from the nominal robot, each reading weighted by the '
         "standard error of the detector's peak fit; models asked for, in order: "
         + ', '.join(MODEL_LABELS[m] for m in models))
    if files['references']:
        _say(f'  absolute reference: homing-style known d01 = {robot.truth.d0[0] * 1e3:.6f} '
             f'mm from the simulated robot, a prior of std {HOMING_STD * 1e6:g} um')
    else:
        _say('  absolute reference: none (--no-reference): the platform height is weakly '
             'determined')


def run(args):
    """Run the demo with the parsed ``prs3-calib demo`` arguments; return success (bool)."""
    wall_start = time.monotonic()
    try:
        robot = resolve_robot(args.robot)
    except (ValueError, FileNotFoundError) as error:
        raise DemoError(str(error)) from None
    models = tuple(args.models or DEFAULT_MODELS[robot.truth.model.name])
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix='prs3-calib-demo-'))
    out.mkdir(parents=True, exist_ok=True)
    files = _files(args, out, robot)
    try:
        plan = Plan.from_yaml(files['plan'])
        nominal = KinematicParameters.from_yaml(files['nominal'])
    except ValueError as error:
        raise DemoError(str(error)) from None
    if files['dataset'].exists():
        raise DemoError(f'{files["dataset"]} exists already: give an empty --out folder')
    files['references'] = (None if args.no_reference
                           else write_references(out / 'references.yaml', robot.truth))
    _introduce(args, files, robot, plan, models, out)
    try:
        with reserved_domain_id() as domain:
            _say(f'  ROS_DOMAIN_ID {domain} (reserved), discovery LOCALHOST')
            answers, collector = run_nodes(args, files, domain, models)
    except NodeProcessError as error:
        raise DemoError(str(error)) from None
    stored = (ReadingDataset(files['dataset'], repair=False).readings
              if files['dataset'].exists() else [])
    for line in detection_summary(match_releases(collector.events, stored)):
        _say(line)
    # The gauge convention's reference: nominal, with the homing d01 the calibrator holds.
    reference = (EXTENDED_MODEL.embed(nominal).replace(d01=float(robot.truth.d0[0]))
                 if files['references'] else nominal)
    outcomes = model_outcomes(answers, models, stored, collector.stored_at_call, files, nominal,
                              robot.truth, reference)
    before = pose_error(nominal, robot.truth)
    summary = demo_summary(outcomes, nominal, robot, before, collector, reference)
    held = summary['held']
    _report(args, files, nominal, robot, outcomes, held, before, collector, stored)
    del summary['held']
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + '\n')
        _say(f'summary written to {args.json}')
    _say(f'demo finished in {time.monotonic() - wall_start:.1f} s wall time; files in {out}')
    return summary['success']


def _answer_vectors(response):
    """Return (parameters, std_dev vector) of a successful Calibrate answer's model."""
    from prs3_calibration.ros.client import extended_vector, parameters_vector

    if response.model == 'extended':
        return (ExtendedParameters.from_vector(extended_vector(response.extended_parameters)),
                np.array(extended_vector(response.extended_std_dev)))
    return (KinematicParameters.from_vector(parameters_vector(response.parameters)),
            np.array(parameters_vector(response.std_dev)))


def model_outcomes(answers, models, stored, stored_at_call, files, nominal, truth, reference):
    """
    Return the ModelOutcome of each model, in order, checked against an offline solve.

    Each call is solved again offline from the same readings (the dataset's first
    `stored_at_call[model]`), settings and start (the nominal robot, then the last parameters
    the calibrator kept) as `prs3-calib solve` would: the
    calibrator's accepted results must be identical; a refused fit (inadequate, say) is not
    in the answer, which carries the kept parameters, so its figures come from that solve.
    """
    settings = solve_settings((), files['references'], None)
    start, outcomes = nominal, []
    for model in models:
        response = answers[model]
        readings = [r.reading() for r in stored[:stored_at_call[model]]]
        try:
            offline, _ = solve_model(solve, readings, start, settings, model)
        except CalibrationError as error:
            offline, offline_note = None, str(error)
        outcome = ModelOutcome(model, bool(response.success), response.message)
        if response.success:
            outcome.parameters, outcome.std_dev = _answer_vectors(response)
            outcome.adequate = bool(response.adequate) if math.isfinite(
                response.chi2_per_dof) else None
            outcome.chi2_per_dof = float(response.chi2_per_dof)
            outcome.kept = True
            identical = offline is not None and np.array_equal(
                offline.parameters.as_vector(), outcome.parameters.as_vector())
            _say(f'offline solve of {files["dataset"].name} ({MODEL_LABELS[model]}): '
                 + ("identical to the calibrator's result" if identical else
                    "DIFFERS from the calibrator's result"))
            start = outcome.parameters
        elif offline is not None:
            outcome.parameters, outcome.std_dev = offline.parameters, offline.std_dev
            outcome.adequate, outcome.chi2_per_dof = offline.adequate, offline.chi2_per_dof
            _say(f'{MODEL_LABELS[model]} fit refused by the calibrator (previous parameters '
                 'kept); its figures below are those of the same fit solved offline from '
                 f'{files["dataset"].name}'
                 + ('' if not offline.success else ', which SUCCEEDS offline: check the logs'))
        else:
            _say(f'{MODEL_LABELS[model]} fit failed, offline too: {offline_note}')
        outcomes.append(evaluate(outcome, truth, reference))
    return outcomes


def truth_as(model, truth, reference):
    """
    Return `truth` in `model`'s parameters, comparable with its estimate entry by entry.

    Extended: the gauge representative at `reference` (the convention the calibrator's
    estimate satisfies); 12-parameter: the truth itself, or, for an extended truth, its
    nearest 12-parameter robot.
    """
    if model is EXTENDED_MODEL:
        return aligned(truth, reference)
    return truth.approximate_12() if isinstance(truth, ExtendedParameters) else truth


def demo_summary(outcomes, nominal, robot, before, collector, reference):
    """
    Return the JSON summary: the parameters the calibrator holds at the end, and per model.

    The top-level keys describe the last calibration the calibrator kept (`held`), in its
    model's parameters; `models` has one entry per model asked for.
    """
    kept = [o for o in outcomes if o.kept]
    held = kept[-1] if kept else None
    model = held.parameters.model if held else nominal.model
    summary = {
        'success': held is not None, 'robot': robot.name, 'model': model.name,
        'parameter_names': list(model.parameter_names),
        'nominal': model.embed(nominal).as_vector().tolist(), 'estimate': None,
        'std_dev': None, 'true': truth_as(model, robot.truth, reference).as_vector().tolist(),
        'readings': int(collector.readings), 'pose_error_before': before.rms_position,
        'pose_error_after': None, 'pose_error_after_relative': None,
        'models': {o.model: o.summary() for o in outcomes}, 'held': held}
    if held is not None:
        summary.update(estimate=held.parameters.as_vector().tolist(),
                       std_dev=np.asarray(held.std_dev, dtype=float).tolist(),
                       pose_error_after=held.pose.rms_position,
                       pose_error_after_relative=held.pose.rms_position_relative)
    return summary


def _report(args, files, nominal, robot, outcomes, held, before, collector, stored):
    from prs3_calibration.apps.plots import plot_convergence, plot_pose_errors, plot_residuals

    for outcome in outcomes:
        _say(('calibration succeeded: ' if outcome.success else 'CALIBRATION FAILED: ')
             + f'{outcome.label}: {outcome.message}')
    _say()
    truth = robot.truth
    if held is not None and held.model == '12' and not isinstance(truth, ExtendedParameters):
        _say(parameter_table(held.parameters.as_vector(), held.std_dev, nominal.as_vector(),
                             truth.as_vector()))
        _say('(error = estimate - true; err/std in reported standard deviations)')
        _say()
    if any(o.errors for o in outcomes):
        _say('identifiable parameters, gauge-aligned (estimate and truth both in the gauge '
             "convention: the calibrator's d01, nominal p1_x and p2_y): error = estimate - "
             'true')
        _say(identifiable_error_table(outcomes))
        _say()
    poses = [o.pose.poses for o in outcomes if o.pose is not None]
    _say(f'platform position error over {poses[0] if poses else before.poses} working-space '
         'poses vs the true robot, RMS (max); gauge-aligned: the best rigid motion between '
         "the model's and the robot's frames removed (encoder readings cannot see it):")
    _say(model_comparison_table(outcomes, before))
    if held is not None:
        _say(f'  improvement ({held.label}, absolute): '
             f'{before.rms_position / held.pose.rms_position:.0f}x; without the common '
             f'vertical offset ({held.pose.vertical_offset * 1e6:+.3g} um): RMS '
             f'{held.pose.rms_position_relative * 1e6:.4g} um')
    precisions = np.array([r.peak_std for r in stored if r.peak_std])
    if precisions.size:
        _say(f"reading precision (the detector's peak-fit standard error): median "
             f'{np.median(precisions) * 1e6:.3g} um over {precisions.size} readings (encoder '
             f'noise {args.noise * 1e6:.3g} um: the fit averages samples)')
    labels = ['nominal'] + [o.label + ('' if o.kept else '\n(fit refused)') for o in outcomes]
    plots = [plot_pose_errors(
        files['out'] / 'pose_error.png', labels,
        [('RMS, absolute', [before.rms_position]
          + [o.pose.rms_position if o.pose else None for o in outcomes]),
         ('RMS, gauge-aligned', [before.rms_position_aligned]
          + [o.pose.rms_position_aligned if o.pose else None for o in outcomes])])]
    if held is not None:
        readings = [r.reading() for r in stored]
        residuals = _residuals(held.parameters, readings)
        plots += [
            plot_residuals(files['out'] / 'residuals.png', [r.released for r in readings],
                           residuals, float(np.median(precisions)) if precisions.size
                           else None),
            plot_convergence(files['out'] / 'convergence.png',
                             collector.costs_of.get(held.model, [])),
        ]
    _say('plots: ' + ', '.join(str(p) for p in plots))


def _residuals(parameters, readings):
    """Return predicted - measured singular readings (m) of `readings` under `parameters`."""
    released = np.array([r.released for r in readings], dtype=int)
    locked = np.array([[r.q[j] for j in LOCKED_JOINTS[r.released]] for r in readings])
    measured = np.array([r.q[r.released] for r in readings])
    return solve_folds(parameters, released, locked).q_star - measured
