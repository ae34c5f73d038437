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
Measure the simulator's speed, pure and as the driver_sim node, in simulated s per wall s.

Pure: the default plan (config/demo_plan.yaml) on the simulated robot at 1 kHz, releases and
the moves between them, as simulated seconds per wall second (target >= 20x real time), and
the cost of one release against a baseline run in this process: the fold solve
(``singular_reading``) of the same release, which any use of the model pays anyway.

Node: a ``driver_sim`` process runs the same plan as fast as it can (time_scale 0, publish
rate uncapped), with and without its worker process, and with no subscriber or with one in
this process (an rclpy subscriber spinning one callback per ``spin_once``). The ratio is the
plan's simulated duration over the node's wall time from plan start to plan_complete (target
>= 20x real time at 1 kHz, publishing included); the baseline is the bare cost of one
``publish`` measured here, which bounds what any rclpy node can reach. A last run uses the
default ``max_publish_rate`` to show that a subscriber then receives every sample.
Run: ``python -m bench.simulator`` (``--no-node`` for the pure part only).
"""

import argparse
from pathlib import Path
import sys
import tempfile
import time

import numpy as np
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.singularity import singular_reading
from prs3_calibration.simulation.plan_run import simulate_plan
from prs3_calibration.simulation.simulator import simulate_release

ROOT = Path(__file__).resolve().parents[1]
ROBOT_FILE = ROOT / 'config' / 'simulated_robot.yaml'
PLAN_FILE = ROOT / 'config' / 'demo_plan.yaml'
RATE_HZ = 1000.0
NOISE = 1e-6
RESOLUTION = 1e-7


def plan_duration(robot, plan):
    """Return (simulated seconds of a plan run at RATE_HZ, wall seconds to compute it)."""
    start = time.perf_counter()
    samples = sum(len(segment.q) for segment in simulate_plan(
        robot, plan, rate_hz=RATE_HZ, encoder_noise_std=NOISE, encoder_resolution=RESOLUTION,
        seed=0))
    return samples / RATE_HZ, time.perf_counter() - start


def bench_pure(robot, plan):
    """Print the pure simulation's speed against real time and against the fold solve."""
    simulate_release(robot, *next(iter(plan)))           # warm caches and lazy imports
    simulated, wall = min((plan_duration(robot, plan) for _ in range(2)), key=lambda r: r[1])
    print(f'pure simulation: {len(plan)} releases of {PLAN_FILE.name} at {RATE_HZ:g} Hz, '
          f'{simulated:.1f} s simulated (moves included) in {wall:.2f} s wall: '
          f'{simulated / wall:.1f}x real time (target >= 20x)')
    releases = list(plan)[:12]
    start = time.perf_counter()
    durations = [simulate_release(robot, r, q, rate_hz=RATE_HZ).t[-1] for r, q in releases]
    release_wall = (time.perf_counter() - start) / len(releases)
    start = time.perf_counter()
    for released, locked in releases:
        singular_reading(robot, released, locked)
    fold_wall = (time.perf_counter() - start) / len(releases)
    print(f'  one release: {1e3 * release_wall:.1f} ms for {np.mean(durations):.2f} s '
          f'simulated ({np.mean(durations) / release_wall:.1f}x real time); baseline fold '
          f'solve {1e3 * fold_wall:.1f} ms: a release costs {release_wall / fold_wall:.1f} '
          f'fold solves')
    return simulated


def publish_cost(node, count=20000):
    """Return the wall seconds of one bare JointState publish (no subscriber)."""
    from sensor_msgs.msg import JointState

    publisher = node.create_publisher(JointState, 'bench_publish_cost', 10)
    msg = JointState()
    msg.name = ['joint_0', 'joint_1', 'joint_2']
    msg.position = [0.25, 0.26, 0.27]
    start = time.perf_counter()
    for _ in range(count):
        publisher.publish(msg)
    cost = (time.perf_counter() - start) / count
    node.destroy_publisher(publisher)
    return cost


def run_node(processes, node, namespace, simulated, workers, subscribe, max_rate):
    """Run the plan in a driver_sim process; return (ratio, received, expected, wall)."""
    from prs3_calibration.ros.client import spin_until
    from prs3_calibration.ros.interface import (
        event_dict, EVENTS_QOS, EVENTS_TOPIC, joint_states_qos, JOINT_STATES_TOPIC)
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    events, stamps = [], []
    subscriptions = [node.create_subscription(
        String, f'{namespace}/{EVENTS_TOPIC}', lambda m: events.append(event_dict(m)),
        EVENTS_QOS)]
    if subscribe:
        subscriptions.append(node.create_subscription(
            JointState, f'{namespace}/{JOINT_STATES_TOPIC}',
            lambda m: stamps.append(m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec),
            joint_states_qos()))
    process = processes.start(
        'driver_sim', '--ros-args', '-r', f'__ns:={namespace}',
        '-p', f'robot_file:={ROBOT_FILE}', '-p', f'plan_file:={PLAN_FILE}',
        '-p', f'encoder_noise_std:={NOISE}', '-p', f'encoder_resolution:={RESOLUTION}',
        '-p', 'auto_start:=true', '-p', 'start_delay:=4.0', '-p', 'time_scale:=0.0',
        '-p', f'max_publish_rate:={max_rate}', '-p', f'workers:={workers}', '-p', 'seed:=0')
    try:
        def complete():
            return any(event['event'] == 'plan_complete' for event in events)
        if not spin_until(node, complete, 300.0):
            raise RuntimeError('driver_sim did not complete the plan:\n' + processes.report())
        summary = next(event for event in events if event['event'] == 'plan_complete')
        started = next(event for event in events if event['event'] == 'release_started')
        expected = received = 0
        if subscribe:
            # Let the samples still queued for this subscriber arrive, then count the plan's.
            end = round(summary['stamp'] * 1e9)
            spin_until(node, lambda: stamps and stamps[-1] >= end, 30.0)
            # Event stamps are float seconds (~0.2 us resolution): match to half a period.
            first = round(started['stamp'] * 1e9)
            period = 1e9 / RATE_HZ
            expected = round((end - first) / period) + 1
            received = sum(1 for stamp in stamps
                           if first - period / 2 <= stamp <= end + period / 2)
        return simulated / summary['wall_sec'], received, expected, summary['wall_sec']
    finally:
        processes.stop(process)
        for subscription in subscriptions:
            node.destroy_subscription(subscription)


def bench_node(simulated):
    """Print the node's speed in several set-ups."""
    from prs3_calibration.service.node_processes import (
        NodeProcesses, reserved_domain_id, ros_environment)
    import rclpy
    from rclpy.context import Context

    with reserved_domain_id() as domain_id, tempfile.TemporaryDirectory() as logs:
        processes = NodeProcesses(ros_environment(domain_id), logs)
        context = Context()
        rclpy.init(context=context, domain_id=domain_id)
        node = rclpy.create_node('bench_driver_sim', context=context)
        try:
            cost = publish_cost(node)
            print(f'driver_sim node: the plan above ({simulated:.1f} s simulated) as fast as '
                  f'possible; baseline: one bare publish costs {1e6 * cost:.1f} us here, so no '
                  f'rclpy node exceeds {1 / (cost * RATE_HZ):.0f}x real time at {RATE_HZ:g} Hz')
            print('  workers  subscriber        max rate/s   wall s   x real time   received'
                  '  dropped')
            runs = [(1, False, 1e9), (0, False, 1e9), (1, True, 1e9), (1, True, 3000.0)]
            for n, (workers, subscribe, max_rate) in enumerate(runs):
                ratio, received, expected, wall = run_node(
                    processes, node, f'/bench_{n}', simulated, workers, subscribe, max_rate)
                who = 'rclpy, this proc' if subscribe else 'none'
                counts = (f'{received:8d}  {expected - received:7d}' if subscribe
                          else f'{"-":>8s}  {"-":>7s}')
                print(f'  {workers:7d}  {who:16s}  {max_rate:10.0f}  {wall:7.2f}  '
                      f'{ratio:11.1f}  {counts}')
            print('  (target: >= 20x real time with publishing; a subscriber that cannot keep '
                  'up loses samples, hence the default max_publish_rate 3000/s)')
        finally:
            processes.stop_all()      # cleans the shared memory of a node it had to kill
            node.destroy_node()
            context.try_shutdown()


def main(argv=None):
    """Run the benchmarks and print their results."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--no-node', action='store_true', help='skip the node benchmark')
    options = parser.parse_args(argv)
    robot = KinematicParameters.from_yaml(ROBOT_FILE)
    plan = Plan.from_yaml(PLAN_FILE)
    simulated = bench_pure(robot, plan)
    if not options.no_node:
        bench_node(simulated)
    return 0


if __name__ == '__main__':
    sys.exit(main())
