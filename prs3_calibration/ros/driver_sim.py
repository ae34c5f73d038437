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
Driver-simulator node: a simulated 3-PRS robot that publishes sensor_msgs/JointState.

A thin wrapper over :mod:`prs3_calibration.simulation.simulator`. It publishes ``joint_states`` at
``rate_hz`` all the time: holding still while idle, and while a plan runs, the commanded moves
to each release start (all joints moving) and the releases under gravity. Position in m,
velocity in m/s (noiseless, from the model), names ``joint_names``.

Clock: sample n of the node's life is stamped start + n / rate_hz (start = ROS time at
start-up), so stamps are strictly increasing and exactly 1 / rate_hz apart. While a plan runs
the node publishes ``time_scale`` simulated seconds per wall second (0: as fast as
``max_publish_rate``, which caps every time_scale); while idle it runs in real time.
Releases are simulated ``workers`` processes ahead, so publishing never waits for the physics.
``joint_states`` is reliable and KEEP_ALL
(:func:`~prs3_calibration.ros.interface.joint_states_qos`): when a KEEP_ALL subscriber (the
detector) falls behind and its queue is full, ``publish`` blocks, then fails, and the node
publishes that sample again later, at the set pace from then on, instead of losing it: the
simulated robot waits for its slowest reader (a real robot's driver would not). Each wait is
counted and reported with the plan.

A plan (``plan_file``) runs at start-up when ``auto_start`` is true (after ``start_delay``
wall seconds, and once ``min_subscribers`` subscriptions to ``joint_states`` are matched) or on
the ``run_plan`` service (std_srvs/Trigger). Each release and its outcome
are logged and announced as JSON on ``driver_sim/events`` (std_msgs/String), when the stream
reaches them (transient local, so late subscribers get the last 1000: subscribe with
:data:`~prs3_calibration.ros.interface.EVENTS_QOS`): ``release_started``,
``release_finished`` (outcome ``passed_fold``, ``stalled``, ``hit_limit`` or ``failed``;
``true_peak`` is the simulation's ground truth, for tests and diagnostics only) and
``plan_complete``. All names are relative, so namespaces and remapping apply. Invalid
parameters end the node at start-up with exit status 2 and a message naming the parameter;
``plan_file`` and ``robot_file`` show the files actually used (``ros2 param get``).
"""

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
import math
import multiprocessing
import os
from pathlib import Path
import signal
import sys
import time

import numpy as np
from prs3_calibration.core.extended_model import load_parameters
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.ros.interface import (
    DEFAULT_JOINT_NAMES, event_message, EVENTS_QOS, EVENTS_TOPIC, joint_states_qos,
    JOINT_STATES_TOPIC, RUN_PLAN_SERVICE)
from prs3_calibration.ros.parameters import (
    boolean, declare_parameters, integer, names, number, ParameterError, ParameterSpec)
from prs3_calibration.ros.runner import run_node
from prs3_calibration.simulation.plan_run import simulate_plan
from prs3_calibration.simulation.schedule import Block, samples_per_second, SampleSchedule
from prs3_calibration.simulation.simulator import (
    encoder_readings, ReleasePhysics, simulate_release)
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

#: Samples published per burst before the node serves its service and events.
BURST = 100
#: Length of the blocks of still samples published while idle, seconds.
IDLE_BLOCK_SEC = 0.05
#: Longest sleep in one loop, seconds (keeps the service and SIGTERM responsive).
MAX_SPIN_SEC = 0.01
#: Holding still published while the next release is still being simulated, seconds.
WAIT_HOLD_SEC = 0.01
#: Largest damping the node accepts, N s/m: a release then simulates in ~10 s of CPU; the
#: integration's work grows with the damping (see MAX_INTEGRATION_EVALUATIONS).
MAX_DAMPING = 1000.0
#: How often a worker checks that its node is still there, seconds.
WORKER_WATCH_SEC = 0.2
#: rclpy's error for a publish the middleware refused: with the KEEP_ALL joint_states writer,
#: its history full of samples a reader has not acknowledged (Fast DDS waits up to the
#: reliability max_blocking_time, 100 ms, first).
PublishRefused = rclpy_implementation.RCLError
#: Shortest interval between two log lines about waiting for a slow reader, seconds.
WAIT_LOG_INTERVAL_SEC = 5.0


#: The ReleasePhysics fields the node sets from its parameters (the rest keep their defaults).
NODE_PHYSICS = ('platform_mass', 'slider_mass', 'damping', 'coulomb_friction', 'retract_margin',
                'hold_before', 'hold_after')


def _package_config(name):
    """Return the path of config/`name` in the installed package share (or None)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('prs3_calibration')) / 'config' / name
    except (ImportError, LookupError, OSError, ValueError):
        return None


@dataclass(frozen=True)
class Settings:
    """The node's validated parameters (metres, seconds, kilograms, hertz)."""

    robot: object   # KinematicParameters or ExtendedParameters (the true robot)
    robot_file: str
    plan: Plan
    plan_file: str
    rate_hz: float
    encoder_resolution: float
    encoder_noise_std: float
    physics: ReleasePhysics
    move_speed: float
    time_scale: float
    max_publish_rate: float
    auto_start: bool
    start_delay: float
    min_subscribers: int
    joint_names: list
    seed: object
    workers: int


def _config_default(name):
    """Return a default computed at start-up: the installed config/`name`, or '' if none."""
    def default():
        path = _package_config(name)
        return str(path) if path is not None and path.is_file() else ''
    return default


def _existing_file(name, value):
    """Return `value` as the Path of an existing file, or raise naming `name`."""
    if not isinstance(value, str) or not value:
        raise ParameterError(f'{name} must be the path of a YAML file, got {value!r} (leave '
                             "it unset for the package's own file)")
    path = Path(value).expanduser()
    if not path.is_file():
        raise ParameterError(f'{name}: no such file {path}')
    return path


# Numbers are declared with dynamic typing (the spec's default), so that `-p damping:=40`
# (an integer) reaches the range checks.
PARAMETERS = (
    ParameterSpec('robot_file', _config_default('simulated_robot.yaml'),
                  "YAML of the simulated robot's TRUE parameters (default: the package's "
                  'config/simulated_robot.yaml).', _existing_file),
    ParameterSpec('plan_file', _config_default('demo_plan.yaml'),
                  "YAML plan of releases (default: the package's config/demo_plan.yaml).",
                  _existing_file),
    ParameterSpec('rate_hz', 1000.0, 'Encoder sample and publish rate, Hz (> 0).',
                  number(above=0.0, unit='Hz')),
    ParameterSpec('encoder_resolution', 1e-7, 'Encoder quantisation step, m (>= 0; 0 = none).',
                  number(0.0, unit='m')),
    ParameterSpec('encoder_noise_std', 1e-6, 'Encoder Gaussian noise standard deviation, m '
                  '(>= 0).', number(0.0, unit='m')),
    ParameterSpec('damping', ReleasePhysics.damping, 'Viscous damping of the released slider, '
                  'N s/m (0 to 1000).', number(0.0, MAX_DAMPING, unit='N s/m')),
    ParameterSpec('platform_mass', ReleasePhysics.platform_mass, 'Platform mass, kg (> 0).',
                  number(above=0.0, unit='kg')),
    ParameterSpec('slider_mass', ReleasePhysics.slider_mass, 'Released slider mass, kg (>= 0).',
                  number(0.0, unit='kg')),
    ParameterSpec('coulomb_friction', ReleasePhysics.coulomb_friction,
                  'Coulomb friction of the released slider, N (>= 0).', number(0.0, unit='N')),
    ParameterSpec('retract_margin', ReleasePhysics.retract_margin,
                  'Retraction past the fold before the joint locks again, m (> 0).',
                  number(above=0.0, unit='m')),
    ParameterSpec('hold_time', ReleasePhysics.hold_before,
                  'Rest before each release and after it locks again, s (>= 0).',
                  number(0.0, unit='s')),
    ParameterSpec('move_speed', 0.2, 'Peak joint speed of the commanded moves between '
                  'releases, m/s (> 0).', number(above=0.0, unit='m/s')),
    ParameterSpec('time_scale', 1.0, 'Simulated seconds per wall second during a plan (>= 0; '
                  '0 = as fast as max_publish_rate allows).',
                  number(0.0, unit='simulated s per s')),
    ParameterSpec('max_publish_rate', 3000.0, 'Most joint_states messages per wall second, '
                  'whatever time_scale asks (> 0; a slower reader makes the node wait).',
                  number(above=0.0, unit='messages/s')),
    ParameterSpec('auto_start', False, 'Run the plan once at start-up.', boolean()),
    ParameterSpec('start_delay', 1.0, 'Wall seconds before an auto_start plan begins (>= 0; '
                  'time for subscribers to connect).', number(0.0, unit='s')),
    ParameterSpec('min_subscribers', 0, 'Matched joint_states subscriptions an auto_start plan '
                  'waits for (integer >= 0), so that the detector hears the first release.',
                  integer(0)),
    ParameterSpec('joint_names', list(DEFAULT_JOINT_NAMES), 'JointState names of joints 0, 1, '
                  '2 (3 distinct non-empty names).', names(3, 'names (joints 0, 1, 2)')),
    ParameterSpec('seed', -1, 'Seed of the encoder noise (integer >= 0; -1 = a fresh seed each '
                  'start).', integer(-1, note=' (-1: a fresh seed)')),
    ParameterSpec('workers', 1, 'Processes that simulate the next releases while this one '
                  'publishes (0 to 4; 0 = simulate in the node process).', integer(0, 4)),
)


def read_settings(node):
    """Declare and check the node's parameters; return Settings or raise ParameterError."""
    values = declare_parameters(node, PARAMETERS)
    hold = values['hold_time']
    physics = ReleasePhysics(hold_before=hold, hold_after=hold,
                             **{name: values[name] for name in NODE_PHYSICS
                                if name not in ('hold_before', 'hold_after')})
    robot_file, plan_file = values['robot_file'], values['plan_file']
    try:
        robot = load_parameters(robot_file)
    except ValueError as error:
        raise ParameterError(f'robot_file: {error}') from None
    try:
        plan = Plan.from_yaml(plan_file)
    except ValueError as error:
        raise ParameterError(f'plan_file: {error}') from None
    if len(plan) == 0:
        raise ParameterError(f'plan_file: {plan_file} holds no releases')
    seed = values['seed']
    return Settings(
        robot=robot, robot_file=str(robot_file), plan=plan, plan_file=str(plan_file),
        rate_hz=values['rate_hz'], encoder_resolution=values['encoder_resolution'],
        encoder_noise_std=values['encoder_noise_std'], physics=physics,
        move_speed=values['move_speed'], time_scale=values['time_scale'],
        max_publish_rate=values['max_publish_rate'], auto_start=values['auto_start'],
        start_delay=values['start_delay'], min_subscribers=values['min_subscribers'],
        joint_names=values['joint_names'], seed=None if seed == -1 else seed,
        workers=values['workers'])


class DriverSimNode(Node):
    """Publish the simulated robot's joint states and run plans (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('driver_sim', **kwargs)
        self.settings = read_settings(self)
        s = self.settings
        self.seeds = np.random.SeedSequence(s.seed)
        self.rng = np.random.default_rng(self.seeds.spawn(1)[0])   # idle holding noise
        self.pool = None
        if s.workers:
            # spawn, not fork: a forked copy of a process running DDS threads is unsafe.
            self.pool = ProcessPoolExecutor(
                s.workers, mp_context=multiprocessing.get_context('spawn'),
                initializer=_watch_node, initargs=(os.getpid(),))
            self.pool.submit(_warm_up)    # start the worker now, not at the first release
        # The simulation clock starts at the node's start (ROS time) and advances by samples.
        self.schedule = SampleSchedule(s.rate_hz, self.get_clock().now().nanoseconds)
        self.pose = self._first_start()
        self.plan_run = None          # generator of Segments while a plan runs
        self.plan_summary = None
        self.auto_start_at = time.monotonic() + s.start_delay if s.auto_start else None
        self.joint_publisher = self.create_publisher(
            JointState, JOINT_STATES_TOPIC, joint_states_qos())
        # Transient local: a subscriber that connects late still gets the recent events.
        self.event_publisher = self.create_publisher(String, EVENTS_TOPIC, EVENTS_QOS)
        self.service = self.create_service(Trigger, RUN_PLAN_SERVICE, self._on_run_plan)
        self.message = JointState()
        self.message.name = list(s.joint_names)
        self.pace_scale = 1.0
        self.refusals = 0             # publishes refused by a full writer history (slow reader)
        self.refused_sec = 0.0        # wall seconds spent in refused publishes
        self._last_wait_log = -math.inf
        self._set_pacing(1.0)
        self.get_logger().info(
            f'simulating robot {s.robot_file} at {s.rate_hz:g} Hz on '
            f'{self.joint_publisher.topic_name} (joints {s.joint_names}); plan {s.plan_file} '
            f'({len(s.plan)} releases); damping {s.physics.damping:g} N s/m, platform '
            f'{s.physics.platform_mass:g} kg, encoder resolution {s.encoder_resolution:g} m, '
            f'noise {s.encoder_noise_std:g} m; time_scale {s.time_scale:g}'
            + ('; auto_start' if s.auto_start else f'; call {self.service.srv_name} to run'))

    def close(self):
        """Stop the worker processes at once (a release being simulated is abandoned)."""
        if self.pool is not None:
            # Terminated, not waited for: a release can take seconds to simulate. The pool
            # sees its workers gone and its shutdown returns at once.
            for process in multiprocessing.active_children():
                process.terminate()
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None

    def _first_start(self):
        released, locked = next(iter(self.settings.plan))
        pose = np.empty(3)
        pose[[j for j in range(3) if j != released]] = locked
        pose[released] = np.mean(locked)
        return pose

    # -- plan control -----------------------------------------------------------------------

    def _on_run_plan(self, request, response):
        if self.plan_run is not None:
            response.success = False
            response.message = 'a plan is already running'
        else:
            self._start_plan()
            response.success = True
            response.message = f'plan started: {len(self.settings.plan)} releases'
        return response

    def _start_plan(self):
        s = self.settings
        self.plan_run = simulate_plan(
            s.robot, s.plan, rate_hz=s.rate_hz, encoder_resolution=s.encoder_resolution,
            encoder_noise_std=s.encoder_noise_std, seed=self.seeds.spawn(1)[0],
            move_speed=s.move_speed, initial=self.pose, executor=self.pool,
            lookahead=s.workers + 1,
            # Paced, the robot holds still while a release is not ready; unpaced, the node
            # waits without publishing (holds would only take CPU from the worker).
            wait_hold=WAIT_HOLD_SEC if s.time_scale > 0.0 else 0.0,
            **{name: getattr(s.physics, name) for name in NODE_PHYSICS})
        self.plan_summary = {'outcomes': {}, 'first_sample': self.schedule.sample_count,
                             'wall_start': time.monotonic(), 'refusals': self.refusals,
                             'refused_sec': self.refused_sec}
        self.get_logger().info(f'plan started: {len(s.plan)} releases from {s.plan_file}')
        self._set_pacing(s.time_scale)

    def _set_pacing(self, scale):
        """Pace samples at `scale` simulated seconds per wall second (0: fastest allowed)."""
        self.pace_scale = scale
        per_second = samples_per_second(scale, self.settings.rate_hz,
                                        self.settings.max_publish_rate)
        self.schedule.set_pacing(per_second, time.monotonic())

    def _next_block(self):
        """Queue the next block of samples: a plan segment, or a short idle hold."""
        while self.plan_run is not None:
            try:
                segment = next(self.plan_run, None)
            except Exception as error:     # e.g. a worker process died: end the plan, go on
                self.get_logger().error(f'plan aborted: {type(error).__name__}: {error}')
                self._drop_workers()
                self._finish_plan(error=f'{type(error).__name__}: {error}')
                break
            if segment is None:
                self._finish_plan()
            elif segment.kind == 'hold' and len(segment.q) == 0:
                return               # the next release is not ready: wait (see step)
            elif self._queue_segment(segment):
                return
        count = max(1, int(round(IDLE_BLOCK_SEC * self.settings.rate_hz)))
        q = encoder_readings(np.tile(self.pose, (count, 1)), self.settings.encoder_resolution,
                             self.settings.encoder_noise_std, self.rng)
        self.schedule.append(Block(q, np.zeros_like(q)))

    def _queue_segment(self, segment):
        """Queue a plan segment's samples and events; return whether it holds samples."""
        base = {'index': segment.index, 'count': len(self.settings.plan),
                'released': segment.released, 'locked': [float(v) for v in segment.q_locked]}
        # Never publish NaN: a non-finite segment (a simulation fault) is not published.
        finite = np.all(np.isfinite(segment.q)) and np.all(np.isfinite(segment.velocity))
        if segment.kind in ('move', 'hold'):
            if not finite:
                self.get_logger().error(f'dropping a non-finite {segment.kind} (simulator fault)')
                return False
            self.schedule.append(Block(segment.q, segment.velocity))
            return True
        outcomes = self.plan_summary['outcomes']
        error = segment.error or ('' if finite else 'non-finite samples (simulator fault)')
        if error:
            outcomes['failed'] = outcomes.get('failed', 0) + 1
            self.schedule.append(Block.event_only(
                dict(base, event='release_finished', outcome='failed', reason=error)))
            return False
        result = segment.release
        first = self.schedule.queued_end()
        release_sample = int(math.ceil(result.release_time * self.settings.rate_hz - 1e-9))
        origin = self.schedule.seconds(first)
        started = dict(base, event='release_started', start=result.start,
                       stamp=self.schedule.seconds(first + release_sample))
        finished = dict(base, event='release_finished', outcome=result.outcome.value,
                        reason=result.reason, true_peak=result.true_peak,
                        peak_stamp=None if result.peak_time is None
                        else origin + result.peak_time, end_stamp=origin + result.end_time)
        self.schedule.append(Block(result.q, result.velocity,
                                   [(release_sample, started), (len(result.q), finished)]))
        self.pose = result.q_true[-1].copy()
        outcomes[result.outcome.value] = outcomes.get(result.outcome.value, 0) + 1
        return True

    def _finish_plan(self, error=''):
        """Queue the plan_complete announcement after the plan's last sample."""
        summary = self.plan_summary
        simulated = (self.schedule.queued_end() - summary['first_sample']) / self.settings.rate_hz
        event = {'event': 'plan_complete', 'count': len(self.settings.plan),
                 'outcomes': summary['outcomes'], 'simulated_sec': simulated}
        if error:
            event['error'] = error
        self.schedule.append(Block.event_only(event))
        self.plan_run = None

    def _drop_workers(self):
        """Simulate in this process from now on (after a worker failure)."""
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None

    # -- publishing -------------------------------------------------------------------------

    def _announce(self, event):
        kind = event['event']
        if kind == 'plan_complete':
            event['wall_sec'] = time.monotonic() - self.plan_summary['wall_start']
            # Waits for a slow reader during the plan (the stream slowed, nothing was lost).
            event['publish_waits'] = self.refusals - self.plan_summary['refusals']
            event['publish_wait_sec'] = self.refused_sec - self.plan_summary['refused_sec']
            # The plan's last sample.
            event['stamp'] = self.schedule.seconds(self.schedule.sample_count - 1)
            self._set_pacing(1.0)      # back to real time while idle
        self.event_publisher.publish(event_message(event))
        if kind == 'release_started':
            self.get_logger().info(
                f'release {event["index"] + 1}/{event["count"]}: joint {event["released"]} '
                f'released, locked {event["locked"]} m, start {event["start"]:.6f} m')
        elif kind == 'release_finished':
            peak = event.get('true_peak')
            self.get_logger().info(
                f'release {event["index"] + 1}/{event["count"]}: {event["outcome"]} '
                f'({event["reason"]})' + ('' if peak is None else f', true peak {peak:.9f} m'))
        else:
            ratio = event['simulated_sec'] / max(event['wall_sec'], 1e-9)
            aborted = f'; ABORTED: {event["error"]}' if 'error' in event else ''
            waited = (f'; waited {event["publish_waits"]} times ({event["publish_wait_sec"]:.1f}'
                      ' s) for a slow joint_states reader' if event['publish_waits'] else '')
            self.get_logger().info(
                f'plan complete: {event["count"]} releases, outcomes {event["outcomes"]}, '
                f'{event["simulated_sec"]:.2f} s simulated in {event["wall_sec"]:.2f} s wall '
                f'({ratio:.1f}x real time){waited}{aborted}')

    def publish_due(self):
        """Publish up to BURST due samples; return the wall seconds until more are due."""
        budget, wait = self.schedule.due(time.monotonic())
        for item in self.schedule.take(min(budget, BURST), self._next_block):
            if item[0] == 'event':
                self._announce(item[1])
                continue
            unpublished = self._publish_samples(*item[1:])
            if unpublished:
                # A reader is behind: hand these samples out again, and resume at the set
                # pace from now on (no burst to catch up with the wall clock).
                self.schedule.give_back(unpublished)
                self._set_pacing(self.pace_scale)
                return 0.0
        if self.schedule.starved:
            return MAX_SPIN_SEC / 2      # waiting for the worker
        return wait

    def _publish_samples(self, q, velocity, first):
        """
        Publish samples numbered from `first` (finite: checked when queued).

        Return how many were not published, from the first refused one on (0: all were).
        """
        msg = self.message
        stamp = msg.header.stamp
        publish = self.joint_publisher.publish
        stamp_ns = self.schedule.stamp_ns
        for count, (position, speed) in enumerate(zip(q.tolist(), velocity.tolist()), first):
            stamp.sec, stamp.nanosec = divmod(stamp_ns(count), 1_000_000_000)
            msg.position = position
            msg.velocity = speed
            started = time.monotonic()
            try:
                publish(msg)
            except PublishRefused as error:
                self._refused(error, time.monotonic() - started)
                return len(q) - (count - first)
        return 0

    def _refused(self, error, blocked_sec):
        """Count a publish the middleware refused (a full history), log it now and then."""
        self.refusals += 1
        self.refused_sec += blocked_sec
        now = time.monotonic()
        if now - self._last_wait_log >= WAIT_LOG_INTERVAL_SEC:
            self._last_wait_log = now
            detail = str(error).split(',')[0]
            self.get_logger().info(
                f'joint_states: a reader is behind (publish refused after {blocked_sec:.2f} s: '
                f'{detail}); waiting for it, nothing is lost ({self.refusals} waits so far)')

    def step(self, executor):
        """Publish what is due, serve callbacks, and sleep until the next sample is due."""
        if (self.auto_start_at is not None and time.monotonic() >= self.auto_start_at
                and self.joint_publisher.get_subscription_count()
                >= self.settings.min_subscribers):
            self.auto_start_at = None
            if self.plan_run is None:
                self._start_plan()
        wait = self.publish_due()
        executor.spin_once(timeout_sec=min(wait, MAX_SPIN_SEC))


def _warm_up():
    """Simulate a small release in a worker, so that the first real one starts at speed."""
    simulate_release(KinematicParameters.nominal(), 0, (0.25, 0.25), rate_hz=100.0)


def _watch_node(node_pid):
    """
    Set up a worker: ignore Ctrl-C, and exit when the node process `node_pid` is gone.

    Ctrl-C is the node's to handle (it terminates its workers when it closes). Every
    WORKER_WATCH_SEC a timer signal checks the worker's parent: once the node is gone (the
    worker re-parented, e.g. after a SIGKILL of the node) the worker exits, even mid-release.
    A signal, not a thread: the handler runs between the simulation's own bytecodes, where a
    watching thread was seen starved of the interpreter for the whole release.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def exit_if_orphaned(*_):
        if os.getppid() != node_pid:
            os._exit(0)
    signal.signal(signal.SIGALRM, exit_if_orphaned)
    signal.setitimer(signal.ITIMER_REAL, WORKER_WATCH_SEC, WORKER_WATCH_SEC)


def main(args=None):
    """Run the driver_sim node until SIGINT or SIGTERM; return the exit status."""
    return run_node('driver_sim', DriverSimNode, args=args)


if __name__ == '__main__':
    sys.exit(main())
