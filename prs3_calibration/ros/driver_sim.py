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
``max_publish_rate``, which caps every time_scale: reliable DDS acknowledgements only arrive
with heartbeats, seconds apart, so they cannot pace the stream, and a subscriber slower than
that rate would lose samples from its queue); while idle it runs in real time. Releases are
simulated ``workers`` processes ahead, so publishing never waits for the physics.

A plan (``plan_file``) runs at start-up when ``auto_start`` is true (after ``start_delay``
wall seconds, and once ``min_subscribers`` subscriptions to ``joint_states`` are matched) or on
the ``run_plan`` service (std_srvs/Trigger). Each release and its outcome
are logged and announced as JSON on ``driver_sim/events`` (std_msgs/String), when the stream
reaches them (transient local, so late subscribers get the last 1000: subscribe with
:data:`EVENTS_QOS`): ``release_started``, ``release_finished`` (outcome ``passed_fold``,
``stalled``, ``hit_limit`` or ``failed``; ``true_peak`` is the simulation's ground truth, for
tests and diagnostics only) and ``plan_complete``. All names are relative, so namespaces and
remapping apply. Invalid parameters end the node at start-up with exit status 2 and a message
naming the parameter.
"""

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
import json
import math
import multiprocessing
import os
from pathlib import Path
import signal
import sys
import time

import numpy as np
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.ros import startup
from prs3_calibration.simulation.plan_run import simulate_plan
from prs3_calibration.simulation.schedule import Block, samples_per_second, SampleSchedule
from prs3_calibration.simulation.simulator import (
    encoder_readings, ReleasePhysics, simulate_release)
from rcl_interfaces.msg import ParameterDescriptor
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

JOINT_STATES_TOPIC = 'joint_states'
EVENTS_TOPIC = 'driver_sim/events'
RUN_PLAN_SERVICE = 'run_plan'
DEFAULT_JOINT_NAMES = ['joint_0', 'joint_1', 'joint_2']
#: Samples published per burst before the node serves its service and events.
BURST = 100
#: Depth of the reliable joint_states history: 10 s of stream at 2 kHz (the demo's time scale 2)
#: so a subscriber starved of CPU for seconds still receives every sample.
QUEUE_DEPTH = 20000
#: Length of the blocks of still samples published while idle, seconds.
IDLE_BLOCK_SEC = 0.05
#: Longest sleep in one loop, seconds (keeps the service and SIGTERM responsive).
MAX_SPIN_SEC = 0.01
#: QoS of driver_sim/events: reliable, transient local, the last 1000 events kept.
EVENTS_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Holding still published while the next release is still being simulated, seconds.
WAIT_HOLD_SEC = 0.01
#: Largest damping the node accepts, N s/m: a release then simulates in ~10 s of CPU; the
#: integration's work grows with the damping (see MAX_INTEGRATION_EVALUATIONS).
MAX_DAMPING = 1000.0
#: How often a worker checks that its node is still there, seconds.
WORKER_WATCH_SEC = 0.2


#: The ReleasePhysics fields the node sets from its parameters (the rest keep their defaults).
NODE_PHYSICS = ('platform_mass', 'slider_mass', 'damping', 'coulomb_friction', 'retract_margin',
                'hold_before', 'hold_after')


class ParameterError(ValueError):
    """A node parameter has a value outside its accepted range."""


def _package_config(name):
    """Return the path of config/`name` in the installed package share (or None)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('prs3_calibration')) / 'config' / name
    except (ImportError, LookupError, OSError, ValueError):
        return None


def _number(name, value, low, low_open=False, unit='', high=math.inf):
    """Return `value` as a float if it is a finite number above `low` (and <= high)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f'{name} must be a finite number ({unit}), got {value!r}')
    if value < low or (low_open and value == low) or value > high:
        upper = f' and <= {high:g}' if math.isfinite(high) else ''
        raise ParameterError(f'{name} must be {">" if low_open else ">="} {low:g}{upper} '
                             f'{unit}, got {value!r}')
    return float(value)


@dataclass(frozen=True)
class Settings:
    """The node's validated parameters (metres, seconds, kilograms, hertz)."""

    robot: KinematicParameters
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


# name -> (default, description); numbers are declared with dynamic typing so that
# `-p damping:=40` (an integer) reaches the range checks below.
PARAMETERS = {
    'robot_file': ('', "YAML of the simulated robot's TRUE parameters (empty: the package's "
                       'config/simulated_robot.yaml).'),
    'plan_file': ('', "YAML plan of releases (empty: the package's config/demo_plan.yaml)."),
    'rate_hz': (1000.0, 'Encoder sample and publish rate, Hz (> 0).'),
    'encoder_resolution': (1e-7, 'Encoder quantisation step, m (>= 0; 0 = none).'),
    'encoder_noise_std': (1e-6, 'Encoder Gaussian noise standard deviation, m (>= 0).'),
    'damping': (ReleasePhysics.damping,
                'Viscous damping of the released slider, N s/m (0 to 1000).'),
    'platform_mass': (ReleasePhysics.platform_mass, 'Platform mass, kg (> 0).'),
    'slider_mass': (ReleasePhysics.slider_mass, 'Released slider mass, kg (>= 0).'),
    'coulomb_friction': (ReleasePhysics.coulomb_friction,
                         'Coulomb friction of the released slider, N (>= 0).'),
    'retract_margin': (ReleasePhysics.retract_margin,
                       'Retraction past the fold before the joint locks again, m (> 0).'),
    'hold_time': (ReleasePhysics.hold_before,
                  'Rest before each release and after it locks again, s (>= 0).'),
    'move_speed': (0.2, 'Peak joint speed of the commanded moves between releases, m/s (> 0).'),
    'time_scale': (1.0, 'Simulated seconds per wall second during a plan (>= 0; 0 = as fast '
                        'as max_publish_rate allows).'),
    'max_publish_rate': (3000.0, 'Most joint_states messages per wall second, whatever '
                                 'time_scale asks (> 0; subscribers must keep up with it).'),
    'auto_start': (False, 'Run the plan once at start-up.'),
    'start_delay': (1.0, 'Wall seconds before an auto_start plan begins (>= 0; time for '
                         'subscribers to connect).'),
    'min_subscribers': (0, 'Matched joint_states subscriptions an auto_start plan waits for '
                           '(integer >= 0), so that the detector hears the first release.'),
    'joint_names': (DEFAULT_JOINT_NAMES, 'JointState names of joints 0, 1, 2.'),
    'seed': (-1, 'Seed of the encoder noise (integer >= 0; -1 = a fresh seed each start).'),
    'workers': (1, 'Processes that simulate the next releases while this one publishes '
                   '(0 to 4; 0 = simulate in the node process).'),
}


def read_settings(node):
    """Declare and validate the node's parameters; return Settings or raise ParameterError."""
    values = {}
    for name, (default, description) in PARAMETERS.items():
        descriptor = ParameterDescriptor(description=description, read_only=True,
                                         dynamic_typing=True)
        try:
            values[name] = node.declare_parameter(name, default, descriptor).value
        except Exception as error:   # rclpy's own exceptions for malformed overrides
            raise ParameterError(f'{name}: {error}') from None
    for name in ('robot_file', 'plan_file'):
        if not isinstance(values[name], str):
            raise ParameterError(f'{name} must be a file path (string), got {values[name]!r}')
    for name in ('auto_start',):
        if not isinstance(values[name], bool):
            raise ParameterError(f'{name} must be true or false, got {values[name]!r}')
    names = values['joint_names']
    if (not isinstance(names, (list, tuple)) or len(names) != 3
            or not all(isinstance(n, str) and n for n in names) or len(set(names)) != 3):
        raise ParameterError(f'joint_names must be 3 distinct non-empty names (joints 0, 1, 2),'
                             f' got {names!r}')
    seed = values['seed']
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < -1:
        raise ParameterError(f'seed must be an integer >= 0, or -1 for a fresh seed, got '
                             f'{seed!r}')
    min_subscribers = values['min_subscribers']
    if (isinstance(min_subscribers, bool) or not isinstance(min_subscribers, int)
            or min_subscribers < 0):
        raise ParameterError(f'min_subscribers must be an integer >= 0, got '
                             f'{min_subscribers!r}')
    workers = values['workers']
    if isinstance(workers, bool) or not isinstance(workers, int) or not 0 <= workers <= 4:
        raise ParameterError(f'workers must be an integer from 0 to 4, got {workers!r}')
    rate_hz = _number('rate_hz', values['rate_hz'], 0.0, True, 'Hz')
    physics_values = {
        'damping': _number('damping', values['damping'], 0.0, unit='N s/m', high=MAX_DAMPING),
        'platform_mass': _number('platform_mass', values['platform_mass'], 0.0, True, 'kg'),
        'slider_mass': _number('slider_mass', values['slider_mass'], 0.0, unit='kg'),
        'coulomb_friction': _number('coulomb_friction', values['coulomb_friction'], 0.0,
                                    unit='N'),
        'retract_margin': _number('retract_margin', values['retract_margin'], 0.0, True, 'm'),
    }
    hold = _number('hold_time', values['hold_time'], 0.0, unit='s')
    physics = ReleasePhysics(hold_before=hold, hold_after=hold, **physics_values)
    robot_file = _resolve_file('robot_file', values['robot_file'], 'simulated_robot.yaml')
    plan_file = _resolve_file('plan_file', values['plan_file'], 'demo_plan.yaml')
    try:
        robot = KinematicParameters.from_yaml(robot_file)
    except ValueError as error:
        raise ParameterError(f'robot_file: {error}') from None
    try:
        plan = Plan.from_yaml(plan_file)
    except ValueError as error:
        raise ParameterError(f'plan_file: {error}') from None
    if len(plan) == 0:
        raise ParameterError(f'plan_file: {plan_file} holds no releases')
    return Settings(
        robot=robot, robot_file=str(robot_file), plan=plan, plan_file=str(plan_file),
        rate_hz=rate_hz,
        encoder_resolution=_number('encoder_resolution', values['encoder_resolution'], 0.0,
                                   unit='m'),
        encoder_noise_std=_number('encoder_noise_std', values['encoder_noise_std'], 0.0,
                                  unit='m'),
        physics=physics,
        move_speed=_number('move_speed', values['move_speed'], 0.0, True, 'm/s'),
        time_scale=_number('time_scale', values['time_scale'], 0.0, unit='simulated s per s'),
        max_publish_rate=_number('max_publish_rate', values['max_publish_rate'], 0.0, True,
                                 'messages/s'),
        auto_start=values['auto_start'],
        start_delay=_number('start_delay', values['start_delay'], 0.0, unit='s'),
        min_subscribers=min_subscribers, joint_names=list(names),
        seed=None if seed == -1 else seed, workers=workers)


def _resolve_file(name, value, default_name):
    if value:
        path = Path(value).expanduser()
    else:
        path = _package_config(default_name)
        if path is None:
            raise ParameterError(f'{name} is empty and the package share (config/'
                                 f'{default_name}) cannot be found: give a path')
    if not path.is_file():
        raise ParameterError(f'{name}: no such file {path}')
    return path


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
        qos = QoSProfile(depth=QUEUE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)
        self.joint_publisher = self.create_publisher(JointState, JOINT_STATES_TOPIC, qos)
        # Transient local: a subscriber that connects late still gets the recent events.
        self.event_publisher = self.create_publisher(String, EVENTS_TOPIC, EVENTS_QOS)
        self.service = self.create_service(Trigger, RUN_PLAN_SERVICE, self._on_run_plan)
        self.message = JointState()
        self.message.name = list(s.joint_names)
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
                             'wall_start': time.monotonic()}
        self.get_logger().info(f'plan started: {len(s.plan)} releases from {s.plan_file}')
        self._set_pacing(s.time_scale)

    def _set_pacing(self, scale):
        """Pace samples at `scale` simulated seconds per wall second (0: fastest allowed)."""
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
            # The plan's last sample.
            event['stamp'] = self.schedule.seconds(self.schedule.sample_count - 1)
            self._set_pacing(1.0)      # back to real time while idle
        self.event_publisher.publish(String(data=json.dumps(event)))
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
            self.get_logger().info(
                f'plan complete: {event["count"]} releases, outcomes {event["outcomes"]}, '
                f'{event["simulated_sec"]:.2f} s simulated in {event["wall_sec"]:.2f} s wall '
                f'({ratio:.1f}x real time){aborted}')

    def publish_due(self):
        """Publish up to BURST due samples; return the wall seconds until more are due."""
        budget, wait = self.schedule.due(time.monotonic())
        for item in self.schedule.take(min(budget, BURST), self._next_block):
            if item[0] == 'event':
                self._announce(item[1])
            else:
                self._publish_samples(*item[1:])
        if self.schedule.starved:
            return MAX_SPIN_SEC / 2      # waiting for the worker
        return wait

    def _publish_samples(self, q, velocity, first):
        """Publish samples numbered from `first` (finite: checked when queued)."""
        msg = self.message
        stamp = msg.header.stamp
        publish = self.joint_publisher.publish
        stamp_ns = self.schedule.stamp_ns
        for count, (position, speed) in enumerate(zip(q.tolist(), velocity.tolist()), first):
            stamp.sec, stamp.nanosec = divmod(stamp_ns(count), 1_000_000_000)
            msg.position = position
            msg.velocity = speed
            publish(msg)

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

    def check(*_):
        if os.getppid() != node_pid:
            os._exit(0)
    signal.signal(signal.SIGALRM, check)
    signal.setitimer(signal.ITIMER_REAL, WORKER_WATCH_SEC, WORKER_WATCH_SEC)


def main(args=None):
    """Run the driver_sim node until shutdown (SIGINT or SIGTERM); return the exit status."""
    if not startup.init('driver_sim', args):
        return startup.USAGE_EXIT
    try:
        node = DriverSimNode()
    except (ParameterError, *startup.PARAMETER_ERRORS) as error:
        rclpy.try_shutdown()
        return startup.parameter_failure('driver_sim', error)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok():
            try:
                node.step(executor)
            except Exception:
                if rclpy.ok():
                    raise
                # SIGTERM / SIGINT shut the context down in the middle of a burst.
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
