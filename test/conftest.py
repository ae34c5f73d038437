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
Shared pytest set-up: an isolated ROS 2 domain per session and fixtures for node tests.

Fixtures (rclpy is imported only by tests that use them, so core tests run without ROS):

- ``ros_domain_id``: the session's ROS_DOMAIN_ID (int), unique among coordinated runs.
- ``ros_env``: environment dict for node processes (domain, localhost discovery, libraries).
- ``ros_node``: an rclpy node in a fresh context on that domain, destroyed after the test.
- ``ros_processes``: a :class:`ros_harness.NodeProcesses`; ``ros_processes.start('detector')``
  starts a console script of the venv; every process is stopped (TERM, wait, KILL) after the
  test, and the end of their output is printed, which pytest shows for failing tests.
"""

import contextlib
import itertools
import os

import pytest

import ros_harness

_session = {'stack': contextlib.ExitStack(), 'domain_id': None, 'domain_error': None,
            'used_ros': False}
_node_names = itertools.count()


def pytest_configure(config):
    """
    Reserve this session's ROS domain and set the ROS environment before any test runs.

    rclpy reads ROS_DOMAIN_ID when a context is initialised, so in-process nodes see it too.
    """
    os.environ.update(ros_harness.LOCALHOST_ONLY)
    os.environ['AMENT_PREFIX_PATH'] = ros_harness.with_venv_prefix(
        os.environ.get('AMENT_PREFIX_PATH', ''))
    try:
        domain_id = _session['stack'].enter_context(ros_harness.reserved_domain_id())
    except ros_harness.NodeProcessError as error:   # no domain coordinator: ROS fixtures fail
        _session['domain_error'] = error
        return
    _session['domain_id'] = domain_id
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)


def pytest_report_header(config):
    """Show the session's ROS domain in pytest's header."""
    if _session['domain_id'] is None:
        return f'ROS: unavailable ({_session["domain_error"]})'
    return f'ROS_DOMAIN_ID={_session["domain_id"]} (reserved), discovery LOCALHOST'


def pytest_unconfigure(config):
    """Release the domain and remove shared memory left by killed nodes."""
    if _session['used_ros']:
        ros_harness.clean_fastdds_shared_memory()
    _session['stack'].close()


@pytest.fixture(scope='session')
def ros_domain_id():
    """Return the ROS_DOMAIN_ID reserved for this test session."""
    if _session['domain_id'] is None:
        raise RuntimeError(
            'no ROS 2 on this interpreter (%s): run node tests with the project venv, '
            'e.g. make test or .venv/bin/python -m pytest test' % _session['domain_error'])
    _session['used_ros'] = True
    return _session['domain_id']


@pytest.fixture(scope='session')
def ros_env(ros_domain_id):
    """Return the environment for node processes started by a test."""
    return ros_harness.ros_environment(ros_domain_id)


@pytest.fixture
def ros_node(ros_domain_id):
    """Yield an rclpy node in a context of its own on the session's domain."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = rclpy.create_node(f'test_node_{next(_node_names)}', context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        context.try_shutdown()


@pytest.fixture
def ros_processes(ros_env, tmp_path):
    """Yield a NodeProcesses starter; stop every process it started after the test."""
    processes = ros_harness.NodeProcesses(ros_env, tmp_path / 'node_logs')
    try:
        yield processes
    finally:
        processes.stop_all()
        if processes.processes:
            print(processes.report())
