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
Test the detector node in its own process, fed JointState over DDS by this test.

The stream is a simulated plan run (commanded moves and releases, with the simulator's true
peaks); the node's readings must equal what the pure detector finds in the same samples (the
node only translates messages) and match the true peaks.
"""

import math
from pathlib import Path
import time

import numpy as np
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.detection.detector import SingularityDetector
from prs3_calibration.simulation.plan_run import simulate_plan
from prs3_calibration.simulation.simulator import ReleaseOutcome
import pytest
from ros_harness import spin_until, STARTUP_TIMEOUT_SEC, wait_for_matches

TIMEOUT_SEC = 15.0
DRIVER_PLAN = Path(__file__).resolve().parent / 'data' / 'driver_sim_plan.yaml'
EPOCH_SEC = 1_700_000_000
NAMESPACE = '/robot_a'
JOINT_NAMES = ['slider_a', 'slider_b', 'slider_c']
# Message order differs from the configured order, and carries a joint the detector ignores.
MESSAGE_NAMES = ['gripper', 'slider_c', 'slider_a', 'slider_b']
PLAN = [(2, (0.25, 0.27)), (0, (0.27, 0.24)), (1, (0.23, 0.28))]


def simulated_stream():
    """Return stamps (s, from 0), positions (N, 3) and releases of a simulated plan run."""
    segments = list(simulate_plan(KinematicParameters.nominal(), PLAN, rate_hz=1000.0,
                                  encoder_resolution=1e-7, encoder_noise_std=1e-7, seed=21,
                                  damping=30.0))
    q = np.concatenate([segment.q for segment in segments])
    releases = [segment.release for segment in segments if segment.kind == 'release']
    assert all(release.outcome == ReleaseOutcome.PASSED_FOLD for release in releases)
    return np.arange(len(q)) / 1000.0, q, releases


def stamp_parts(seconds):
    """Return (sec, nanosec) of EPOCH_SEC + seconds."""
    whole = math.floor(seconds)
    nanosec = int(round((seconds - whole) * 1e9))
    if nanosec >= 1_000_000_000:
        whole, nanosec = whole + 1, nanosec - 1_000_000_000
    return EPOCH_SEC + whole, nanosec


def joint_state(sec, nanosec, positions, names=MESSAGE_NAMES):
    """Return a JointState in MESSAGE_NAMES order from positions in the configured order."""
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp.sec = sec
    msg.header.stamp.nanosec = nanosec
    by_name = dict(zip(JOINT_NAMES, positions))
    msg.name = list(names)
    msg.position = [float(by_name.get(name, 0.5)) for name in names]
    return msg


def test_node_finds_each_release_and_matches_the_pure_detector(ros_node, ros_processes):
    from prs3_calibration_msgs.msg import SingularReading
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    detector = ros_processes.start(
        'detector', '--ros-args', '-r', f'__ns:={NAMESPACE}',
        '-p', f'joint_names:={JOINT_NAMES}'.replace("'", ''), '-p', 'output_topic:=readings')
    publisher = ros_node.create_publisher(
        JointState, f'{NAMESPACE}/joint_states',
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    received = []
    subscription = ros_node.create_subscription(
        SingularReading, f'{NAMESPACE}/readings', received.append, 100)
    assert wait_for_matches(ros_node, [(publisher, 1), (subscription, 1)], STARTUP_TIMEOUT_SEC), \
        ros_processes.report()

    t, q, releases = simulated_stream()
    parts = [stamp_parts(value) for value in t]

    def mismatched(k):
        msg = joint_state(*stamp_parts(t[k] + 1e-4), q[k])
        msg.position = msg.position[:3]
        return msg

    # Bad messages, each sent after good message k (at two k per kind: logged once).
    bad_message = {
        'nan': lambda k: joint_state(*stamp_parts(t[k] + 1e-4), [math.nan, 0.25, 0.25]),
        'unset stamp': lambda k: joint_state(0, 0, q[k]),
        'missing joint': lambda k: joint_state(*stamp_parts(t[k] + 1e-4), q[k],
                                               names=MESSAGE_NAMES[:2]),
        'duplicate stamp': lambda k: joint_state(*parts[k], q[k]),
        'out of order': lambda k: joint_state(*parts[k - 1], q[k]),
        'mismatched lengths': mismatched,
    }
    bad_after = {}
    for index, kind in enumerate(bad_message):
        bad_after[100 * (index + 1)] = bad_after[1000 + 100 * (index + 1)] = kind
    sent = 0
    for k in range(t.size):
        publisher.publish(joint_state(*parts[k], q[k]))
        sent += 1
        if k in bad_after:
            publisher.publish(bad_message[bad_after[k]](k))
            sent += 1
        if k % 50 == 49:
            # Pace at ~2 kHz so that the reliable queue never overflows.
            spin_until(ros_node, lambda: False, 0.02)
    assert spin_until(ros_node, lambda: len(received) >= len(releases), TIMEOUT_SEC), \
        ros_processes.report()
    spin_until(ros_node, lambda: False, 0.5)        # nothing more may come
    ros_node.destroy_subscription(subscription)

    # The pure detector on the same samples, with the node's stamp conversion.
    seconds = [(sec - parts[0][0]) + nanosec * 1e-9 for sec, nanosec in parts]
    pure = []
    reference = SingularityDetector()
    for stamp, positions in zip(seconds, q.tolist()):
        pure.extend(reference.update(stamp, positions))
    assert len(pure) == len(releases) == len(received)
    for number, (msg, expected, release) in enumerate(zip(received, pure, releases), 1):
        joint = release.released
        assert msg.sequence == number
        assert msg.peak_std == pytest.approx(expected.peak_std, rel=1e-9)
        # 0.1 um noise and resolution over >= 9 samples: a standard error of 0.02-0.1 um.
        assert 0.02e-6 < msg.peak_std < 0.1e-6
        assert msg.released_joint == expected.released == joint
        np.testing.assert_allclose(msg.position, expected.q, rtol=0, atol=1e-12)
        # 0.1 um noise: the vertex is good to ~0.06 um; 0.3 um is a 5 sigma bound.
        assert abs(msg.position[joint] - release.true_peak) < 0.3e-6
        stamp = (msg.header.stamp.sec - parts[0][0]) + msg.header.stamp.nanosec * 1e-9
        assert abs(stamp - expected.stamp) < 2e-9
        assert msg.fit_rms == pytest.approx(expected.fit_rms, rel=1e-9)
        assert msg.samples_used == expected.samples

    assert detector.poll() is None, 'the detector died on bad input'
    assert ros_processes.stop(detector) == 0, ros_processes.report()
    log = detector.output()
    for text in ('NaN or infinite position', 'header stamp is zero', 'a configured joint is '
                 'missing', 'duplicate stamp', 'stamp earlier than the previous',
                 'name and position arrays differ'):
        assert log.count(text) == 1, (text, log)
    assert log.count('ignoring joints not configured') == 1
    assert log.count('singular reading: joint') == len(releases)
    assert f'joint_states messages received: {sent},' in log      # none dropped


@pytest.mark.parametrize('arguments, named', [
    (['-p', 'lock_tolerance:=-1.0'], 'lock_tolerance'),
    (['-p', 'joint_names:=[a, b]'], 'joint_names'),
    (['-p', 'output_topic:=not a topic'], 'output_topic'),
    (['-p', 'fit_degree:=7'], 'fit_degree'),
])
def test_invalid_parameters_stop_the_node_with_the_parameter_named(ros_processes, arguments,
                                                                   named):
    process = ros_processes.start('detector', '--ros-args', *arguments)
    deadline = time.monotonic() + STARTUP_TIMEOUT_SEC
    while process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.poll() == 2, ros_processes.report()
    assert f'invalid parameter: {named}' in process.output()


def test_driver_sim_to_detector_across_processes(ros_node, ros_processes):
    """The simulated driver and the detector in their own processes: one reading per release."""
    from prs3_calibration.ros.interface import event_dict, EVENTS_QOS, READINGS_QOS
    from prs3_calibration_msgs.msg import SingularReading
    from std_msgs.msg import String

    readings, events = [], []
    reading_subscription = ros_node.create_subscription(
        SingularReading, 'singular_readings', readings.append, READINGS_QOS)
    # Transient local like the driver's publisher: events sent before this subscription has
    # matched (the first release starts as soon as the detector is heard) still arrive.
    ros_node.create_subscription(
        String, 'driver_sim/events', lambda msg: events.append(event_dict(msg)), EVENTS_QOS)
    ros_processes.start('detector')
    # The detector must listen before the plan starts, or it misses the first release.
    assert spin_until(ros_node, lambda: ros_node.count_subscribers('joint_states') >= 1
                      and reading_subscription.get_publisher_count() >= 1, STARTUP_TIMEOUT_SEC), \
        ros_processes.report()
    ros_processes.start(
        'driver_sim', '--ros-args', '-p', f'plan_file:={DRIVER_PLAN}', '-p', 'auto_start:=true',
        '-p', 'start_delay:=0.5', '-p', 'min_subscribers:=1', '-p', 'encoder_noise_std:=1e-7',
        '-p', 'seed:=3',
        '-p', 'damping:=30.0')

    def plan_done():
        return any(event['event'] == 'plan_complete' for event in events)
    # The driver itself waits until its joint_states are matched (min_subscribers) before the
    # plan starts; its start-up and its simulation worker's take most of this wait.
    assert spin_until(ros_node, plan_done, 60.0 + STARTUP_TIMEOUT_SEC), ros_processes.report()
    finished = [event for event in events if event['event'] == 'release_finished']
    completed = [event for event in finished if event['outcome'] == 'passed_fold']
    assert len(completed) == len(finished) >= 3, finished
    # Under load the detector can lag the stream by seconds (its reliable KEEP_ALL queue holds
    # up to 5000 samples, 5 s at 1 kHz): wait for it to work through the backlog; this
    # bounds time, not behaviour.
    assert spin_until(ros_node, lambda: len(readings) >= len(completed), STARTUP_TIMEOUT_SEC), \
        ros_processes.report()
    spin_until(ros_node, lambda: False, 0.5)        # nothing more may come
    assert len(readings) == len(completed)
    for msg, event in zip(readings, completed):
        assert msg.released_joint == event['released']
        # 0.1 um noise: the vertex is good to ~0.06 um; 0.3 um is a 5 sigma bound.
        assert abs(msg.position[event['released']] - event['true_peak']) < 0.3e-6
        locked = [j for j in range(3) if j != event['released']]
        np.testing.assert_allclose(msg.position[locked], event['locked'], rtol=0, atol=0.3e-6)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert abs(stamp - event['peak_stamp']) < 1e-3


def test_a_driver_restart_with_earlier_stamps_starts_a_new_stream(ros_node, ros_processes):
    """The same releases again with stamps 10 s + earlier (a new driver): read, said once."""
    from prs3_calibration_msgs.msg import SingularReading
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    detector = ros_processes.start('detector', '--ros-args',
                                   '-p', f'joint_names:={JOINT_NAMES}'.replace("'", ''))
    publisher = ros_node.create_publisher(
        JointState, 'joint_states', QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    received = []
    subscription = ros_node.create_subscription(
        SingularReading, 'singular_readings', received.append, 100)
    assert spin_until(ros_node, lambda: publisher.get_subscription_count() >= 1
                      and subscription.get_publisher_count() >= 1, TIMEOUT_SEC), \
        ros_processes.report()
    t, q, releases = simulated_stream()
    for offset in (10.0, 0.0):       # the second stream starts 10 s + its length earlier
        for k in range(t.size):
            publisher.publish(joint_state(*stamp_parts(t[k] + offset), q[k]))
            if k % 50 == 49:
                spin_until(ros_node, lambda: False, 0.02)
    assert spin_until(ros_node, lambda: len(received) >= 2 * len(releases), TIMEOUT_SEC), \
        ros_processes.report()
    assert [msg.sequence for msg in received] == list(range(1, 2 * len(releases) + 1))
    assert ros_processes.stop(detector) == 0, ros_processes.report()
    log = detector.output()
    assert log.count('a new stream') == 1, log
    assert 'stamp earlier than the previous' not in log
    assert 'stream restarts: 1' in log


def test_lost_releases_of_both_kinds_are_logged_without_killing_the_node(ros_node):
    """A release lost before its peak (info) then one lost past it (warning): both logged."""
    from prs3_calibration.detection.detector import AbandonedRelease
    from prs3_calibration.ros.detector import DetectorNode

    node = DetectorNode(context=ros_node.context)
    try:
        detector = node.detector
        for peak_passed in (False, True, False, True):
            detector.abandoned.append(AbandonedRelease(0, 'stream_gap', 1.0, 0.02, peak_passed))
            detector.abandoned_count += 1
            node._log_abandoned()       # rclpy raises if one call site changes severity
        assert node._abandoned_seen == 4
    finally:
        node.destroy_node()
