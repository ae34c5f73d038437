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
Measure the detector's throughput, pure and as a node, against the 1 kHz joint-state stream.

Pure detector: samples per second over a stream of one release per second (noise 1 um), against
the stream rate (target >= 50x of 1 kHz) and against a baseline run in this process: a loop that
only checks and buffers each sample, the floor of any streaming detector written in Python.

Node: a ``detector`` process fed sensor_msgs/JointState over DDS by this process, paced by the
wall clock at 1 kHz and then faster, with each executor the node offers. The node's shutdown
summary gives the count of messages it received, compared with the count sent (target: none
dropped at 1 kHz), and its CPU time gives the load per core.

Run: ``python -m bench.detector`` (``--no-node`` for the pure part only).
"""

import argparse
import collections
import math
from pathlib import Path
import re
import sys
import tempfile
import time

import numpy as np
from prs3_calibration.detection.detector import SingularityDetector

STREAM_RATE_HZ = 1000.0
JOINT_NAMES = ['joint_0', 'joint_1', 'joint_2']
LEVELS = np.array([0.25, 0.26, 0.27])


def release_stream(seconds, noise=1e-6, resolution=1e-7, seed=0):
    """
    Return stamps (s) and positions (N, 3) (m): one release per second, joints in turn.

    Each second: 0.3 s at rest, a release rising 4 mm to its peak at 0.08 s and retracting for
    0.32 s, then a 0.3 s move of the released joint back to its rest value.
    """
    t = np.arange(0.0, seconds, 1.0 / STREAM_RATE_HZ)
    q = np.broadcast_to(LEVELS, (t.size, 3)).copy()
    local = t % 1.0
    joint = (t // 1.0).astype(int) % 3
    x = np.clip(local - 0.3, 0.0, 0.4) / 0.08
    rise = 4e-3 * x * x * np.exp(2.0 * (1.0 - x))
    back = np.clip((local - 0.7) / 0.3, 0.0, 1.0)
    rise *= 0.5 * (1.0 + np.cos(np.pi * back))
    q[np.arange(t.size), joint] += rise
    rng = np.random.default_rng(seed)
    q += rng.normal(0.0, noise, q.shape)
    return t, np.round(q / resolution) * resolution


def baseline_loop(stamps, samples):
    """Check and buffer each sample as a streaming detector must, and nothing more."""
    buffer = collections.deque(maxlen=2048)
    last = -math.inf
    for stamp, positions in zip(stamps, samples):
        stamp = float(stamp)
        values = list(positions)
        if (len(values) == 3 and math.isfinite(stamp) and stamp > last
                and all(math.isfinite(value) for value in values)):
            last = stamp
            buffer.append((stamp, *values))
    return len(buffer)


def best_rate(function, repeats=3):
    """Return the best samples-per-second of ``function()`` (which returns its sample count)."""
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        count = function()
        best = max(best, count / (time.perf_counter() - start))
    return best


def bench_pure(seconds=120.0):
    """Time the pure detector against the baseline loop and the stream rate."""
    t, q = release_stream(seconds)
    stamps, samples = t.tolist(), q.tolist()
    releases = int(seconds)

    def detect():
        detector = SingularityDetector()
        found = sum(len(detector.update(s, p)) for s, p in zip(stamps, samples))
        assert found == releases, (found, detector.events)
        return len(stamps)

    baseline = best_rate(lambda: (baseline_loop(stamps, samples), len(stamps))[1])
    pure = best_rate(detect)
    print(f'pure detector: {seconds:.0f} s stream at {STREAM_RATE_HZ:.0f} Hz, {releases} releases '
          f'(all found)')
    print(f'  baseline loop (check + buffer only): {baseline:12,.0f} samples/s')
    print(f'  SingularityDetector.update:          {pure:12,.0f} samples/s')
    print(f'  ratio detector / baseline:           {pure / baseline:12.2f}')
    print(f'  ratio detector / 1 kHz stream:       {pure / STREAM_RATE_HZ:12.1f}   (target >= 50)')
    return pure


def cpu_seconds(pid):
    """Return user + system CPU time of process ``pid`` in seconds (Linux /proc)."""
    import os

    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def feed_node(processes, node, executor, rate_hz, seconds, t, q):
    """Start a detector, publish ``seconds`` of the stream at ``rate_hz``; return the counts."""
    from prs3_calibration.ros.client import spin_until
    from prs3_calibration.ros.interface import JOINT_STATES_TOPIC
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    detector = processes.start('detector', '--ros-args', '-p', f'executor:={executor}',
                               name=f'detector-{executor}-{rate_hz:.0f}Hz')
    publisher = node.create_publisher(
        JointState, JOINT_STATES_TOPIC,
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    if not spin_until(node, lambda: publisher.get_subscription_count() >= 1, 15.0):
        raise RuntimeError('detector did not subscribe:\n' + processes.report())
    count = int(seconds * STREAM_RATE_HZ)
    msg = JointState()
    msg.name = JOINT_NAMES
    cpu_before = cpu_seconds(detector.pid)
    start = time.perf_counter()
    for k in range(count):
        due = start + k / rate_hz
        delay = due - time.perf_counter()
        if delay > 0.0:
            time.sleep(delay)
        stamp = 1_700_000_000.0 + t[k]
        msg.header.stamp.sec = int(stamp)
        msg.header.stamp.nanosec = int(round((stamp - int(stamp)) * 1e9)) % 1_000_000_000
        msg.position = q[k]
        publisher.publish(msg)
    wall = time.perf_counter() - start
    time.sleep(1.0)                   # let the node drain its queue
    cpu = cpu_seconds(detector.pid) - cpu_before
    status = processes.stop(detector)
    node.destroy_publisher(publisher)
    summary = re.search(r'messages received: (\d+),.*readings published: (\d+)',
                        detector.output())
    if status != 0 or summary is None:
        raise RuntimeError(f'detector exited with {status}:\n' + processes.report())
    received, readings = map(int, summary.groups())
    return count, count / wall, received, readings, cpu / wall


def bench_node(seconds=10.0, rates=(1000.0, 3000.0, 10000.0),
               executors=('single_threaded', 'events')):
    """Feed a detector process at each publish rate; print messages sent and received."""
    from prs3_calibration.service.node_processes import (
        NodeProcesses, reserved_domain_id, ros_environment)
    import rclpy
    from rclpy.context import Context

    t, q = release_stream(seconds)
    q = q.tolist()
    with reserved_domain_id() as domain_id, tempfile.TemporaryDirectory() as logs:
        processes = NodeProcesses(ros_environment(domain_id), logs)
        context = Context()
        rclpy.init(context=context, domain_id=domain_id)
        node = rclpy.create_node('bench_detector_feed', context=context)
        try:
            print(f'detector node: {seconds:.0f} s of stream ({int(seconds)} releases) per run, '
                  f'reliable QoS depth 1000')
            print('  executor         publish rate  sent/s    sent  received  dropped  readings'
                  '  node CPU  rate / 1 kHz')
            for executor in executors:
                for rate in rates:
                    sent, sent_rate, received, readings, load = feed_node(
                        processes, node, executor, rate, seconds, t, q)
                    print(f'  {executor:15s}  {rate:8.0f} Hz  {sent_rate:6.0f}  {sent:6d}  '
                          f'{received:8d}  {sent - received:7d}  {readings:8d}  '
                          f'{100 * load:6.1f} %  {sent_rate / STREAM_RATE_HZ:8.1f}')
            print('  (node CPU: share of one core while fed; 1 kHz target: dropped = 0)')
        finally:
            processes.stop_all()      # cleans the shared memory of a node it had to kill
            node.destroy_node()
            context.try_shutdown()


def main(argv=None):
    """Run the benchmarks and print their results."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--no-node', action='store_true', help='skip the node benchmark')
    parser.add_argument('--seconds', type=float, default=10.0,
                        help='stream seconds per node run (default 10)')
    options = parser.parse_args(argv)
    bench_pure()
    if not options.no_node:
        bench_node(options.seconds)
    return 0


if __name__ == '__main__':
    sys.exit(main())
