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
Help tests run ROS 2 nodes: isolated domain, node processes, waiting for topics and services.

Nothing here imports rclpy at module level, so pure-core tests can share ``conftest.py`` with
the node tests and run on an interpreter without ROS. The fixtures built on these helpers live
in ``conftest.py``: ``ros_domain_id``, ``ros_env``, ``ros_node``, ``ros_processes``.
"""

import contextlib
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time

# Fast DDS keeps discovery on this machine, and each test session gets a domain of its own.
LOCALHOST_ONLY = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
VENV_BIN = Path(sys.prefix) / 'bin'
STOP_TIMEOUT_SEC = 5.0


@contextlib.contextmanager
def reserved_domain_id():
    """
    Reserve a ROS_DOMAIN_ID (1-100) no other coordinated process uses, for the with block.

    Uses ros-domain-coordinator, which holds a TCP port per domain while the block runs. The
    search starts at a random domain so that uncoordinated runs rarely meet ours either.
    """
    import domain_coordinator

    start = random.SystemRandom().randrange(100)
    candidates = iter(range(start, start + 100))
    with domain_coordinator.domain_id(selector=lambda: next(candidates) % 100 + 1) as domain:
        yield domain


def ros_environment(domain_id, base=None):
    """
    Return a copy of ``base`` (default: os.environ) set up for node processes of a test.

    Adds ROS_DOMAIN_ID, localhost-only discovery and this venv as ament prefix. The venv's
    Python needs LD_LIBRARY_PATH to find the ROS libraries: the ros-wheels-bootstrapper of the
    test process has already set it and marked the environment, so both are passed on unchanged.
    """
    env = dict(os.environ if base is None else base)
    env.update(LOCALHOST_ONLY)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['AMENT_PREFIX_PATH'] = with_venv_prefix(env.get('AMENT_PREFIX_PATH', ''))
    env['PYTHONUNBUFFERED'] = '1'
    return env


def with_venv_prefix(ament_prefix_path):
    """
    Return ``ament_prefix_path`` with this venv first if the venv is a ROS prefix.

    With ROS 2 from PyPI wheels the venv holds the ament index; on a regular ROS 2 install
    (sourced setup.bash) the path is returned unchanged.
    """
    if not (Path(sys.prefix) / 'share' / 'ament_index').is_dir():
        return ament_prefix_path
    parts = [part for part in ament_prefix_path.split(os.pathsep) if part and part != sys.prefix]
    return os.pathsep.join([sys.prefix] + parts)


class NodeProcess:
    """One process started by :class:`NodeProcesses`, with its combined output in a log file."""

    def __init__(self, name, popen, log_path):
        self.name = name
        self.popen = popen
        self.log_path = log_path

    @property
    def pid(self):
        """Return the process id."""
        return self.popen.pid

    def poll(self):
        """Return the exit status, or None while the process runs."""
        return self.popen.poll()

    def wait(self, timeout_sec):
        """Wait up to ``timeout_sec`` seconds for the process to exit; return its status."""
        return self.popen.wait(timeout=timeout_sec)

    def output(self):
        """Return everything the process wrote to stdout and stderr so far."""
        return self.log_path.read_text(errors='replace')


class NodeProcesses:
    """
    Start node processes for a test and stop them all afterwards (TERM, wait, KILL).

    Each process runs in its own session (process group), so stopping it also stops anything
    it started, and a terminal's Ctrl-C does not reach it.
    """

    def __init__(self, env, log_dir):
        self.env = env
        self.log_dir = Path(log_dir)
        self.processes = []

    def start(self, executable, *arguments, name=None, env=None):
        """
        Start ``executable`` with ``arguments``; return its :class:`NodeProcess`.

        ``executable`` is a console script of this venv (``driver_sim``, ``detector``,
        ``calibrator``, ``prs3-calib``) or a path. ROS arguments go in ``arguments``, e.g.
        ``'--ros-args', '-p', 'rate_hz:=500.0'``. ``env`` entries override the test
        environment for this process only.
        """
        command = [str(resolve_executable(executable)), *map(str, arguments)]
        name = name or f'{Path(executable).name}-{len(self.processes)}'
        process_env = dict(self.env, **(env or {}))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f'{name}.log'
        with open(log_path, 'wb') as log:
            popen = subprocess.Popen(
                command, env=process_env, stdin=subprocess.DEVNULL, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True)
        process = NodeProcess(name, popen, log_path)
        self.processes.append(process)
        return process

    def stop(self, process, timeout_sec=STOP_TIMEOUT_SEC):
        """
        Stop one process: SIGTERM to its group, wait ``timeout_sec`` s, then SIGKILL.

        Return its exit status (negative: killed by that signal number).
        """
        # poll() is None only while the process is not reaped, so its group id is still ours.
        if process.poll() is None:
            _signal_group(process.popen, signal.SIGTERM)
            try:
                process.wait(timeout_sec)
            except subprocess.TimeoutExpired:
                _signal_group(process.popen, signal.SIGKILL)
                process.wait(timeout_sec)
        return process.poll()

    def stop_all(self, timeout_sec=STOP_TIMEOUT_SEC):
        """Stop every process started here (TERM all first, then wait, then KILL)."""
        for process in self.processes:
            if process.poll() is None:
                _signal_group(process.popen, signal.SIGTERM)
        for process in self.processes:
            self.stop(process, timeout_sec)

    def report(self, tail_lines=30):
        """Return the end of every process's output, for a failing test's log."""
        sections = []
        for process in self.processes:
            lines = process.output().splitlines()[-tail_lines:]
            sections.append(f'--- {process.name} (pid {process.pid}, exit {process.poll()})\n'
                            + '\n'.join(lines))
        return '\n'.join(sections)


def _signal_group(popen, signum):
    """Send ``signum`` to the process group of ``popen``; ignore a group that is gone."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(popen.pid, signum)


def resolve_executable(executable):
    """
    Return the path of a console script of prs3_calibration, or ``executable`` if it is a path.

    Looks in this venv's bin/ (pip or editable install), then where ``ros2 run`` looks
    (``<prefix>/lib/prs3_calibration/``, a colcon or apt install).
    """
    path = Path(executable)
    if path.parent != Path('.'):
        return path
    candidates = [VENV_BIN / executable]
    with contextlib.suppress(ImportError, LookupError, OSError):
        from ament_index_python.packages import get_package_prefix

        prefix = Path(get_package_prefix('prs3_calibration'))
        candidates.append(prefix / 'lib' / 'prs3_calibration' / executable)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f'no executable {executable!r} in {", ".join(map(str, candidates))}: set up with '
        f'bash scripts/bootstrap.sh and run the tests with .venv/bin/python -m pytest test')


def clean_fastdds_shared_memory():
    """Remove Fast DDS shared-memory segments that no live process holds (killed nodes)."""
    tool = Path(sys.prefix) / 'tools' / 'fastdds' / 'fastdds.py'
    if tool.exists():
        subprocess.run([sys.executable, str(tool), 'shm', 'clean'], check=False,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30)


def spin_until(node, condition, timeout_sec, poll_sec=0.05):
    """Spin ``node`` until ``condition()`` is true; return whether it became true in time."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + timeout_sec
        while not condition():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            executor.spin_once(timeout_sec=min(poll_sec, remaining))
        return True
    finally:
        executor.remove_node(node)
        executor.shutdown()


def wait_for_messages(node, msg_type, topic, timeout_sec, count=1, qos_profile=10,
                      predicate=None):
    """
    Subscribe ``node`` to ``topic`` and return the first ``count`` messages received.

    Only messages for which ``predicate(msg)`` is true count, if given. Raise TimeoutError
    naming the topic if fewer arrive within ``timeout_sec`` seconds. For a transient-local
    topic (e.g. ``calibration/parameters``) pass a matching ``qos_profile``.
    """
    received = []

    def on_message(msg):
        if predicate is None or predicate(msg):
            received.append(msg)

    subscription = node.create_subscription(msg_type, topic, on_message, qos_profile)
    try:
        if not spin_until(node, lambda: len(received) >= count, timeout_sec):
            raise TimeoutError(f'got {len(received)} of {count} message(s) on {topic!r} '
                               f'within {timeout_sec} s')
        return received[:count]
    finally:
        node.destroy_subscription(subscription)


def wait_for_message(node, msg_type, topic, timeout_sec, qos_profile=10, predicate=None):
    """Return the first message on ``topic`` (see :func:`wait_for_messages`)."""
    return wait_for_messages(node, msg_type, topic, timeout_sec, 1, qos_profile, predicate)[0]


def wait_for_service(node, srv_type, service_name, timeout_sec):
    """
    Return a client of ``service_name`` once the service is available.

    Raise TimeoutError naming the service if it does not appear within ``timeout_sec`` s.
    """
    client = node.create_client(srv_type, service_name)
    if not client.wait_for_service(timeout_sec=timeout_sec):
        node.destroy_client(client)
        raise TimeoutError(f'service {service_name!r} not available within {timeout_sec} s')
    return client


def call_service(node, client, request, timeout_sec):
    """
    Call ``client`` with ``request``, spinning ``node``; return the response.

    Raise TimeoutError naming the service if no response arrives within ``timeout_sec`` s.
    """
    future = client.call_async(request)
    if not spin_until(node, future.done, timeout_sec):
        client.remove_pending_request(future)
        raise TimeoutError(f'no response from {client.service_name!r} within {timeout_sec} s')
    return future.result()
