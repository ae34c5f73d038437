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

The processes, the domain and their environment are the package's own orchestration
(:mod:`prs3_calibration.service.node_processes`, also used by the demo and the benches);
this module adds the rclpy helpers a test needs. Nothing here imports rclpy at module level,
so pure-core tests can share ``conftest.py`` with the node tests and run on an interpreter
without ROS. The fixtures built on these helpers live in ``conftest.py``: ``ros_domain_id``,
``ros_env``, ``ros_node``, ``ros_processes``.
"""

from prs3_calibration.service.node_processes import (  # noqa: F401 (the harness's API)
    clean_fastdds_shared_memory, LOCALHOST_ONLY, NodeProcess, NodeProcessError, NodeProcesses,
    reserved_domain_id, resolve_executable, ros_environment, STOP_TIMEOUT_SEC)
from prs3_calibration.service.node_processes import with_prefix as with_venv_prefix  # noqa


#: Longest wait for a node process to come up (seconds). Starting one imports numpy, scipy and
#: rclpy, ~7 s of CPU; on a 2-core machine shared with other work that takes minutes of wall
#: time. A wait for start-up, not a tolerance: a node that is up is never waited for longer.
STARTUP_TIMEOUT_SEC = 180.0


def spin_until(node, condition, timeout_sec, poll_sec=0.05):
    """Spin ``node`` until ``condition()`` is true; return whether it became true in time."""
    from prs3_calibration.ros.client import spin_until as spin

    return spin(node, condition, timeout_sec, poll_sec)


def wait_for_matches(node, endpoints, timeout_sec):
    """
    Spin `node` until each (publisher or subscription, count) of `endpoints` has matched.

    Return whether all did within `timeout_sec` s. Wait on these, not on the graph
    (count_subscribers lists an endpoint before it has matched ours): what a publisher sends
    before a volatile subscription has matched is lost.
    """
    from prs3_calibration.ros.client import matched_count

    return spin_until(node, lambda: all(matched_count(endpoint) >= count
                                        for endpoint, count in endpoints), timeout_sec)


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
