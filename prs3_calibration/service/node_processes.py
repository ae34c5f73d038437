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
A group of node processes on a reserved ROS domain: the demo's, the tests' and the benches'.

:func:`reserved_domain_id` reserves a ROS_DOMAIN_ID no other coordinated process uses;
:func:`ros_environment` sets up the environment of the nodes (that domain, localhost
discovery, this prefix on the ament path); :class:`NodeProcesses` starts console scripts in
their own process groups with their output in log files, starts a whole system of
:mod:`prs3_calibration.service.wiring` with each node's parameter file, and stops them all
(SIGTERM, wait, SIGKILL, then removes the shared memory a killed node leaves). Waiting for
topics to match needs an rclpy node (``RosSession.wait_for_matches`` in
:mod:`prs3_calibration.ros.client`); this module imports no rclpy.
"""

import contextlib
import os
from pathlib import Path
import random
import signal
import subprocess
import sys

from prs3_calibration.service.paths import config_file
from prs3_calibration.service.wiring import PACKAGE, ros_arguments

#: Fast DDS keeps discovery on this machine.
LOCALHOST_ONLY = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
STOP_TIMEOUT_SEC = 5.0


class NodeProcessError(RuntimeError):
    """A node process could not be started, or exited; the message says which and why."""


class ExecutableNotFound(NodeProcessError, FileNotFoundError):
    """No console script of that name is installed; the message says where it looked."""


@contextlib.contextmanager
def reserved_domain_id():
    """
    Reserve a ROS_DOMAIN_ID (1-100) no other coordinated process uses, for the with block.

    Uses ros-domain-coordinator, which holds a TCP port per domain while the block runs. The
    search starts at a random domain so that uncoordinated runs rarely meet ours either.
    """
    try:
        import domain_coordinator
    except ImportError:
        raise NodeProcessError('choosing a free ROS domain needs the ros-domain-coordinator '
                               'package (bash scripts/bootstrap.sh installs it)') from None
    start = random.SystemRandom().randrange(100)
    candidates = iter(range(start, start + 100))
    with domain_coordinator.domain_id(selector=lambda: next(candidates) % 100 + 1) as domain:
        yield domain


def with_prefix(ament_prefix_path, prefix=sys.prefix):
    """
    Return `ament_prefix_path` with `prefix` first if that prefix is a ROS prefix.

    With ROS 2 from PyPI wheels this interpreter's prefix holds the ament index; on a regular
    ROS 2 install (sourced setup.bash) the path is returned unchanged.
    """
    if not (Path(prefix) / 'share' / 'ament_index').is_dir():
        return ament_prefix_path
    parts = [part for part in ament_prefix_path.split(os.pathsep) if part and part != prefix]
    return os.pathsep.join([str(prefix)] + parts)


def ros_environment(domain_id, base=None):
    """
    Return a copy of `base` (default: os.environ) set up for node processes.

    Adds ROS_DOMAIN_ID, localhost-only discovery, this prefix as ament prefix and unbuffered
    output. This interpreter's LD_LIBRARY_PATH (set by the ROS wheels' bootstrapper, which
    marks the environment) is passed on unchanged.
    """
    env = dict(os.environ if base is None else base)
    env.update(LOCALHOST_ONLY)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['AMENT_PREFIX_PATH'] = with_prefix(env.get('AMENT_PREFIX_PATH', ''))
    env['PYTHONUNBUFFERED'] = '1'
    return env


def resolve_executable(executable):
    """
    Return the path of a console script of the package, or `executable` if it is a path.

    Looks beside this interpreter (pip or editable install), then where ``ros2 run`` looks
    (``<prefix>/lib/prs3_calibration/``, a colcon or apt install).
    """
    path = Path(executable)
    if path.parent != Path('.'):
        return path
    candidates = [Path(sys.executable).parent / executable]
    with contextlib.suppress(ImportError, LookupError, OSError, ValueError):
        from ament_index_python.packages import get_package_prefix

        candidates.append(Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / executable)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ExecutableNotFound(
        f'no executable {executable!r} in {", ".join(map(str, candidates))}: set up with '
        f'bash scripts/bootstrap.sh (or source the install of a colcon build)')


def clean_fastdds_shared_memory():
    """Remove Fast DDS shared-memory segments that no live process holds (killed nodes)."""
    tool = Path(sys.prefix) / 'tools' / 'fastdds' / 'fastdds.py'
    if tool.exists():
        subprocess.run([sys.executable, str(tool), 'shm', 'clean'], check=False,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30)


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
        """Wait up to `timeout_sec` seconds for the process to exit; return its status."""
        return self.popen.wait(timeout=timeout_sec)

    def output(self):
        """Return everything the process wrote to stdout and stderr so far."""
        return self.log_path.read_text(errors='replace')

    def tail(self, lines=15):
        """Return the last `lines` lines of the output."""
        return '\n'.join(self.output().splitlines()[-lines:])


class NodeProcesses:
    """
    Start node processes and stop them all afterwards (TERM, wait, KILL); a context manager.

    Each process runs in its own session (process group), so stopping it also stops anything
    it started, and a terminal's Ctrl-C does not reach it.
    """

    def __init__(self, env, log_dir):
        self.env = env
        self.log_dir = Path(log_dir)
        self.processes = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop_all()

    def start(self, executable, *arguments, name=None, env=None):
        """
        Start `executable` with `arguments`; return its :class:`NodeProcess`.

        `executable` is a console script of the package (``driver_sim``, ``detector``,
        ``calibrator``, ``prs3-calib``) or a path. ROS arguments go in `arguments`, e.g.
        ``'--ros-args', '-p', 'rate_hz:=500.0'``. `env` entries override the environment for
        this process only.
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

    def start_node(self, node, overrides=None):
        """
        Start a :class:`prs3_calibration.service.wiring.NodeLaunch` as a launch file would.

        With its installed parameter file, remappings and parameters, then `overrides`
        {name: value}; return its :class:`NodeProcess` (named after the node).
        """
        try:
            parameters_file = config_file(node.parameters_file)
        except FileNotFoundError as error:
            raise NodeProcessError(f'{node.name}: {error}') from None
        return self.start(node.executable, *ros_arguments(node, parameters_file, overrides),
                          name=node.name)

    def start_system(self, system, overrides=None):
        """Start every node of `system` in order; `overrides` {node name: {name: value}}."""
        return {node.name: self.start_node(node, (overrides or {}).get(node.name))
                for node in system}

    def raise_if_exited(self):
        """Raise NodeProcessError with its output's end if a process has exited."""
        for process in self.processes:
            if process.poll() is not None:
                raise NodeProcessError(f'{process.name} exited with status {process.poll()}:\n'
                                       + process.tail())

    def stop(self, process, timeout_sec=STOP_TIMEOUT_SEC):
        """
        Stop one process: SIGTERM to its group, wait `timeout_sec` s, then SIGKILL.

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
        """
        Stop every process started here (TERM all first, then wait, then KILL).

        Return whether one had to be killed (its shared memory is then cleaned up).
        """
        for process in self.processes:
            if process.poll() is None:
                _signal_group(process.popen, signal.SIGTERM)
        statuses = [self.stop(process, timeout_sec) for process in self.processes]
        killed = any(status == -signal.SIGKILL for status in statuses)
        if killed:
            clean_fastdds_shared_memory()
        return killed

    def report(self, tail_lines=30):
        """Return the end of every process's output, for a failing test's log."""
        return '\n'.join(
            f'--- {process.name} (pid {process.pid}, exit {process.poll()})\n'
            + process.tail(tail_lines) for process in self.processes)


def _signal_group(popen, signum):
    """Send `signum` to the process group of `popen`; ignore a group that is gone."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(popen.pid, signum)
