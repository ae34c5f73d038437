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
Measure the calibrator's sustained ingest rate (readings/s, nothing lost).

Store: the group commit of :class:`prs3_calibration.service.ingest.IngestQueue` (many readings,
one fsync) against the old path run in this process, one append and fsync per reading
(``ReadingDataset.add``), each on a fresh dataset in a temporary folder (the folder's file
system decides the fsync cost). Readings are offered at a paced rate and as fast as they come;
"sustained" is the readings stored (on disk) per second from the first submit to the last
commit, and every reading must be in the reloaded file.

Node: a ``calibrator`` process fed numbered SingularReading messages over DDS at a paced rate;
its shutdown summary gives received / stored / missing, compared with the count sent (target:
>= 1000 readings/s with none lost).

Run: ``python -m bench.ingest`` (``--quick`` for < 1 min, ``--no-node`` for the store only).
"""

import argparse
from pathlib import Path
import re
import sys
import tempfile
import time

from prs3_calibration.service.dataset import checked_reading, ReadingDataset
from prs3_calibration.service.ingest import IngestQueue

TARGET_RATE = 1000.0


def readings(count):
    """Return `count` distinct plausible StoredReadings (m), stamps 1 ms apart."""
    return [checked_reading(n % 3, [0.25 + 1e-7 * n, 0.26, 0.27], (1000 + n // 1000,
                                                                   1_000_000 * (n % 1000)),
                            1e-8, 25, peak_std=2e-7)
            for n in range(count)]


def one_fsync_each(folder, batch):
    """Return readings/s of the old path: append and fsync each reading on its own."""
    dataset = ReadingDataset(Path(folder) / 'old.jsonl')
    start = time.perf_counter()
    for reading in batch:
        dataset.add(reading)
    rate = len(batch) / (time.perf_counter() - start)
    assert len(ReadingDataset(dataset.path)) == len(batch)
    return rate


def group_commit(folder, batch, offered_rate=None):
    """Return (readings/s stored, commits) of the IngestQueue, offered at `offered_rate`/s."""
    path = Path(folder) / f'group-{offered_rate or "max"}.jsonl'
    commits = []
    queue = IngestQueue(ReadingDataset(path), on_stored=lambda first, done: commits.append(
        len(done)))
    start = time.perf_counter()
    for n, reading in enumerate(batch):
        if offered_rate:
            delay = start + n / offered_rate - time.perf_counter()
            if delay > 0.0:
                time.sleep(delay)
        assert queue.submit(reading)
    assert queue.flush(120.0)
    rate = len(batch) / (time.perf_counter() - start)
    queue.close()
    stored = ReadingDataset(path).readings
    assert stored == batch, 'a reading was lost or reordered'
    return rate, len(commits)


def bench_store(count, old_count):
    """Print the store rates: the old per-reading fsync path and the group commit."""
    with tempfile.TemporaryDirectory() as folder:
        old = one_fsync_each(folder, readings(old_count))
        batch = readings(count)
        fastest, commits = group_commit(folder, batch)
        paced, paced_commits = group_commit(folder, batch, offered_rate=2 * TARGET_RATE)
    print(f'dataset store ({count} readings; old path timed on {old_count}):')
    print(f'  old: one append + fsync per reading:  {old:10,.0f} readings/s')
    print(f'  group commit, offered at once:        {fastest:10,.0f} readings/s '
          f'({commits} fsyncs)')
    print(f'  group commit, offered at {2 * TARGET_RATE:.0f}/s:       {paced:10,.0f} readings/s '
          f'({paced_commits} fsyncs; keeps up: {paced >= 0.95 * 2 * TARGET_RATE})')
    print(f'  ratio group commit / old:             {fastest / old:10.1f}')
    print(f'  ratio group commit / {TARGET_RATE:.0f}/s target:    {fastest / TARGET_RATE:10.1f}'
          '   (target >= 1, nothing lost: checked)')


def feed_calibrator(processes, node, rate_hz, count, folder):
    """Start a calibrator, publish `count` numbered readings at `rate_hz`; return the counts."""
    from prs3_calibration_msgs.msg import SingularReading
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from ros_harness import spin_until

    dataset = Path(folder) / f'node-{rate_hz:.0f}.jsonl'
    calibrator = processes.start('calibrator', '--ros-args', '-p', f'dataset_file:={dataset}',
                                 '-p', f'output_file:={Path(folder) / "out.yaml"}',
                                 name=f'calibrator-{rate_hz:.0f}')
    publisher = node.create_publisher(SingularReading, 'singular_readings', QoSProfile(
        depth=count, reliability=ReliabilityPolicy.RELIABLE))
    if not spin_until(node, lambda: publisher.get_subscription_count() >= 1, 120.0):
        raise RuntimeError('calibrator did not subscribe:\n' + processes.report())
    batch = readings(count)
    cpu_before = cpu_seconds(calibrator.pid)
    start = time.perf_counter()
    for n, reading in enumerate(batch):
        delay = start + n / rate_hz - time.perf_counter()
        if delay > 0.0:
            time.sleep(delay)
        msg = SingularReading(released_joint=reading.released, position=list(reading.q),
                              fit_rms=reading.fit_rms, samples_used=reading.samples_used,
                              peak_std=reading.peak_std, sequence=n + 1)
        msg.header.stamp.sec, msg.header.stamp.nanosec = reading.stamp
        publisher.publish(msg)
    sent_rate = count / (time.perf_counter() - start)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and _lines(dataset) < count:
        time.sleep(0.1)
    stored_at = time.perf_counter() - start
    cpu = cpu_seconds(calibrator.pid) - cpu_before
    status = processes.stop(calibrator)
    node.destroy_publisher(publisher)
    summary = re.search(r'readings received: (\d+), stored: (\d+).*missing \(gaps in the '
                        r'reading numbers\): (\d+)', calibrator.output())
    if status != 0 or summary is None:
        raise RuntimeError(f'calibrator exited with {status}:\n' + processes.report())
    received, stored, missing = map(int, summary.groups())
    return sent_rate, received, stored, missing, _lines(dataset), count / stored_at, cpu / count


def cpu_seconds(pid):
    """Return user + system CPU time of process `pid` in seconds (Linux /proc)."""
    import os

    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _lines(path):
    try:
        return len(path.read_bytes().splitlines())
    except FileNotFoundError:
        return 0


def bench_node(count, rates):
    """Feed a calibrator process at each rate; print sent, received, stored, missing."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
    import rclpy
    from rclpy.context import Context
    import ros_harness

    with ros_harness.reserved_domain_id() as domain_id, tempfile.TemporaryDirectory() as logs:
        processes = ros_harness.NodeProcesses(ros_harness.ros_environment(domain_id), logs)
        context = Context()
        rclpy.init(context=context, domain_id=domain_id)
        node = rclpy.create_node('bench_ingest_feed', context=context)
        try:
            print(f'calibrator node: {count} numbered readings per run, reliable QoS')
            print('  offered    sent/s  received  stored  in file  missing  stored/s  CPU/reading'
                  '  1 core / CPU per reading')
            for rate in rates:
                sent_rate, received, stored, missing, lines, stored_rate, cpu = (
                    feed_calibrator(processes, node, rate, count, logs))
                print(f'  {rate:6.0f}/s  {sent_rate:7.0f}  {received:8d}  {stored:6d}  '
                      f'{lines:7d}  {missing:7d}  {stored_rate:8.0f}  {cpu * 1e3:8.3f} ms  '
                      f'{1.0 / cpu:10.0f} readings/s')
            print(f'  (target: >= {TARGET_RATE:.0f} readings/s with received = stored = '
                  'in file = sent, missing 0; stored/s is bounded by the CPU share this process '
                  'gets on a loaded machine, "1 core / CPU per reading" is the rate one free '
                  'core sustains)')
        finally:
            processes.stop_all()
            node.destroy_node()
            context.try_shutdown()
            ros_harness.clean_fastdds_shared_memory()


def main(argv=None):
    """Run the benchmarks and print their results."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true', help='small counts (< 1 min)')
    parser.add_argument('--no-node', action='store_true', help='skip the node benchmark')
    options = parser.parse_args(argv)
    count = 2000 if options.quick else 10000
    bench_store(count, 200 if options.quick else 1000)
    if not options.no_node:
        bench_node(count, (1000.0,) if options.quick else (1000.0, 2000.0))
    return 0


if __name__ == '__main__':
    sys.exit(main())
