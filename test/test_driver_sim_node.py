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
Test the driver_sim node in its own process: the joint_states stream, a plan, bad parameters.

The node runs in a namespace (its names are relative); this test subscribes to its stream and
events, runs the plan through the run_plan service, and checks the stream against the pure
simulator's ground truth (the singular readings of the simulated robot).
"""

import json
import os
from pathlib import Path
import signal
import time

import numpy as np
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.readings import LOCKED_JOINTS
from prs3_calibration.core.singularity import singular_reading
from ros_harness import call_service, spin_until, STARTUP_TIMEOUT_SEC, wait_for_service

ROOT = Path(__file__).resolve().parents[1]
ROBOT_FILE = ROOT / 'config' / 'simulated_robot.yaml'
PLAN_FILE = ROOT / 'test' / 'data' / 'driver_sim_plan.yaml'
NAMESPACE = '/robot_b'
JOINT_NAMES = ['rail_a', 'rail_b', 'rail_c']
RATE_HZ = 1000.0
NOISE = 1e-6
RESOLUTION = 1e-7
STARTUP_SEC = 30.0
# 2 kHz of messages: half of what this test's rclpy subscriber (spin_once per message) takes.
TIME_SCALE = 2.0


class Recorder:
    """Collect joint_states samples and driver_sim events of a namespaced node."""

    def __init__(self, node, namespace):
        from prs3_calibration.ros.interface import EVENTS_QOS, joint_states_qos
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        self.names, self.stamps, self.positions, self.velocities = [], [], [], []
        self.arrival = []
        self.events = []
        self._joint_state = JointState
        self._states = node.create_subscription(
            JointState, f'{namespace}/joint_states', self._on_state, joint_states_qos())
        node.create_subscription(String, f'{namespace}/driver_sim/events', self._on_event,
                                 EVENTS_QOS)

    def _on_state(self, msg):
        from prs3_calibration.ros.interface import take_pending

        self._record(msg)
        # Drain the burst in one dispatch, as the detector node does: a test process spinning
        # one message per dispatch falls behind a 1-2 kHz stream on a loaded machine.
        for taken, _ in take_pending(self._states, self._joint_state):
            self._record(taken)

    def _record(self, msg):
        self.names.append(tuple(msg.name))
        self.stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        self.positions.append(tuple(msg.position))
        self.velocities.append(tuple(msg.velocity))
        self.arrival.append(time.monotonic())

    def _on_event(self, msg):
        self.events.append(json.loads(msg.data))

    def of_kind(self, kind):
        """Return the events of one kind, in order."""
        return [event for event in self.events if event['event'] == kind]


def driver_arguments(*parameters):
    """Return the ROS arguments of a driver_sim in NAMESPACE with the test's parameters."""
    names = '[' + ', '.join(JOINT_NAMES) + ']'
    base = [f'robot_file:={ROBOT_FILE}', f'plan_file:={PLAN_FILE}', f'rate_hz:={RATE_HZ}',
            f'encoder_noise_std:={NOISE}', f'encoder_resolution:={RESOLUTION}',
            f'joint_names:={names}', 'seed:=11', f'time_scale:={TIME_SCALE}']
    arguments = ['--ros-args', '-r', f'__ns:={NAMESPACE}']
    for parameter in base + list(parameters):
        arguments += ['-p', parameter]
    return arguments


def test_stream_and_a_plan_end_to_end(ros_node, ros_processes):
    from std_srvs.srv import Trigger

    recorder = Recorder(ros_node, NAMESPACE)
    driver = ros_processes.start('driver_sim', *driver_arguments())
    assert spin_until(ros_node, lambda: len(recorder.stamps) >= 1800, STARTUP_SEC), \
        ros_processes.report()
    idle_count = len(recorder.stamps)
    client = wait_for_service(ros_node, Trigger, f'{NAMESPACE}/run_plan', 10.0)
    started = call_service(ros_node, client, Trigger.Request(), 10.0)
    assert started.success, started.message
    again = call_service(ros_node, client, Trigger.Request(), 10.0)
    assert not again.success and 'already running' in again.message
    assert spin_until(ros_node, lambda: recorder.of_kind('plan_complete'), 60.0), \
        ros_processes.report()
    # Events may overtake the samples still queued for this subscriber: wait for the stream
    # to reach the plan's end and some idle holding after it, then stop the node (SIGTERM
    # ends it cleanly).
    end_ns = round(recorder.of_kind('plan_complete')[0]['stamp'] * 1e9) + 100_000_000
    assert spin_until(ros_node, lambda: recorder.stamps[-1] >= end_ns, STARTUP_SEC)
    assert ros_processes.stop(driver) == 0
    assert 'Traceback' not in driver.output()

    stamps = np.array(recorder.stamps)
    q = np.array(recorder.positions)
    velocity = np.array(recorder.velocities)
    assert set(recorder.names) == {tuple(JOINT_NAMES)}
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(velocity))
    assert q.shape == velocity.shape == (stamps.size, 3)
    # Every sample arrived (reliable, deep queue), exactly 1 / rate_hz apart (ns rounding).
    assert np.all(np.abs(np.diff(stamps) - 1e9 / RATE_HZ) <= 1)
    # Idle holding is paced in real time: over 1.5 s (after start-up) the stamps advance as
    # fast as the wall clock, to the lag of a loaded machine.
    idle_wall = recorder.arrival[idle_count - 1] - recorder.arrival[300]
    idle_stamps = (stamps[idle_count - 1] - stamps[300]) * 1e-9
    assert 0.5 < idle_stamps / idle_wall < 2.0

    robot = KinematicParameters.from_yaml(ROBOT_FILE)
    plan = Plan.from_yaml(PLAN_FILE)
    started_events = recorder.of_kind('release_started')
    finished = recorder.of_kind('release_finished')
    assert [event['index'] for event in started_events] == list(range(len(plan)))
    assert [event['outcome'] for event in finished] == ['passed_fold'] * len(plan)
    assert recorder.of_kind('plan_complete')[0]['outcomes'] == {'passed_fold': len(plan)}
    seconds = stamps * 1e-9
    for (released, locked), start, end in zip(plan, started_events, finished):
        assert end['released'] == released and end['locked'] == list(locked)
        expected = singular_reading(robot, released, locked)
        assert abs(end['true_peak'] - expected) <= 1e-9
        during = (seconds >= start['stamp'] - 1e-6) & (seconds <= end['end_stamp'] + 1e-6)
        # Released joint: its largest reading is the fold, give or take the encoder noise
        # (6 sigma, over a few hundred samples) and the sampling of the peak.
        assert abs(q[during, released].max() - expected) <= 6 * NOISE + 2 * RESOLUTION + 2e-6
        peak = np.argmin(np.abs(seconds - end['peak_stamp']))
        assert abs(q[peak, released] - expected) <= 6 * NOISE + 2 * RESOLUTION + 2e-6
        # Locked joints stay at their locked readings (noise only) during the release.
        locked_q = q[during][:, list(LOCKED_JOINTS[released])]
        assert np.max(np.abs(locked_q - np.asarray(locked))) <= 6 * NOISE + RESOLUTION
    # Between releases the commanded moves drive all joints at once (a detector must see a
    # move, not a release): find samples where every joint runs above 1 mm/s.
    moving_all = np.all(np.abs(velocity) > 1e-3, axis=1)
    for before, after in zip(finished[:-1], started_events[1:]):
        between = (seconds > before['end_stamp']) & (seconds < after['stamp'])
        assert np.any(moving_all[between])


def test_auto_start_runs_the_plan_once(ros_node, ros_processes, tmp_path):
    recorder = Recorder(ros_node, NAMESPACE)
    plan = tmp_path / 'one_release.yaml'
    Plan(np.array([2]), np.array([[0.26, 0.25]])).to_yaml(plan)
    ros_processes.start('driver_sim', *driver_arguments(
        'auto_start:=true', 'start_delay:=2.0', f'plan_file:={plan}', 'time_scale:=0.0',
        'workers:=0'))
    assert spin_until(ros_node, lambda: recorder.of_kind('plan_complete'), STARTUP_SEC), \
        ros_processes.report()
    finished = recorder.of_kind('release_finished')
    assert len(finished) == 1 and finished[0]['outcome'] == 'passed_fold'
    # The node goes on holding still after the plan.
    assert spin_until(ros_node, lambda: len(recorder.stamps) > 100, 10.0)
    assert np.all(np.diff(recorder.stamps) > 0)


INVALID_PARAMETERS = [
    ('rate_hz:=-5.0', 'rate_hz'),
    ('joint_names:=[a, b]', 'joint_names'),
    ('robot_file:=/no/such/robot.yaml', 'robot_file'),
    ('damping:=heavy', 'damping'),
    ('damping:=1.0e5', 'damping'),
    ('workers:=9', 'workers'),
    ('min_subscribers:=-1', 'min_subscribers'),
]


def test_invalid_parameters_exit_naming_them(ros_processes):
    # All at once: each process only starts, validates and exits.
    processes = [ros_processes.start('driver_sim', *driver_arguments(parameter))
                 for parameter, _ in INVALID_PARAMETERS]
    for process, (parameter, name) in zip(processes, INVALID_PARAMETERS):
        # Six processes import numpy, scipy and rclpy at once: allow a loaded machine's start-up.
        assert process.wait(STARTUP_TIMEOUT_SEC) == 2, parameter
        output = process.output()
        assert f'invalid parameter: {name}' in output, output
        assert 'Traceback' not in output


def child_pids(pid):
    """Return the ids of the processes whose parent is `pid` (from /proc)."""
    children = []
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            children.append(int(stat.parent.name))
    return children


def alive(pid):
    """Return whether process `pid` exists and is not a zombie."""
    try:
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def slow_plan_driver(ros_node, ros_processes, tmp_path):
    """Start a driver whose worker is busy simulating a heavily damped release (~10 s)."""
    plan = tmp_path / 'slow.yaml'
    Plan(np.array([0, 1]), np.array([[0.25, 0.25], [0.24, 0.26]])).to_yaml(plan)
    driver = ros_processes.start('driver_sim', *driver_arguments(
        f'plan_file:={plan}', 'auto_start:=true', 'start_delay:=0.0', 'damping:=1000.0',
        'workers:=1'))
    assert spin_until(ros_node, lambda: 'plan started' in driver.output(), STARTUP_SEC), \
        ros_processes.report()
    # A spawned worker first imports the package (seconds under load), then installs its
    # watch on the node (a SIGALRM handler): wait for that, then it simulates the release.
    deadline = time.monotonic() + STARTUP_SEC
    while not any(watching(pid) for pid in child_pids(driver.pid)):
        assert time.monotonic() < deadline, ros_processes.report()
        time.sleep(0.1)
    time.sleep(0.5)
    assert 'release 1/2' not in driver.output(), 'the release was not slow enough to test'
    return driver, child_pids(driver.pid)


def watching(pid):
    """Return whether process `pid` catches SIGALRM (a driver worker after its set-up)."""
    try:
        status = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return False
    caught = int(status.split('SigCgt:')[1].split()[0], 16)
    return bool(caught & (1 << (signal.SIGALRM - 1)))


def test_sigint_stops_the_driver_within_a_second_while_a_release_is_simulated(
        ros_node, ros_processes, tmp_path):
    driver, workers = slow_plan_driver(ros_node, ros_processes, tmp_path)
    sent = time.monotonic()
    os.kill(driver.pid, signal.SIGINT)
    assert driver.wait(STARTUP_SEC) == 0, ros_processes.report()
    assert time.monotonic() - sent < 1.0
    # The worker is terminated; multiprocessing's resource tracker follows when its pipe closes.
    deadline = time.monotonic() + 2.0
    while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(pid) for pid in workers), [
        Path(f'/proc/{pid}/cmdline').read_bytes() for pid in workers if alive(pid)]


def test_no_worker_outlives_a_killed_driver(ros_node, ros_processes, tmp_path):
    driver, workers = slow_plan_driver(ros_node, ros_processes, tmp_path)
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait(STARTUP_SEC)
    deadline = time.monotonic() + 2.0
    while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(pid) for pid in workers), [
        Path(f'/proc/{pid}/cmdline').read_bytes() for pid in workers if alive(pid)]
