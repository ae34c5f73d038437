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
The ROS side of ``prs3-calib``: call ``calibrate``, echo ``calibration/progress``.

:class:`RosSession` is an rclpy context and node of its own (optionally on a given domain),
spun in the caller's thread; the command line and the demo use it without ros2cli.
"""

import time

from prs3_calibration.ros.interface import (  # noqa: F401 (*_vector: for callers)
    CALIBRATE_SERVICE, event_dict, EVENTS_QOS, EVENTS_TOPIC, EXTENDED_PARAMETERS_QOS,
    EXTENDED_PARAMETERS_TOPIC, extended_vector, FINISHED_STATES, PARAMETERS_QOS,
    PARAMETERS_TOPIC, parameters_vector, PROGRESS_QOS, PROGRESS_TOPIC, STATE_NAMES)
from prs3_calibration_msgs.msg import CalibrationProgress
from prs3_calibration_msgs.msg import ExtendedParameters as ExtendedParametersMsg
from prs3_calibration_msgs.msg import KinematicParameters as KinematicParametersMsg
from prs3_calibration_msgs.srv import Calibrate
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
from std_srvs.srv import Trigger


class ServiceUnavailable(RuntimeError):
    """A service did not appear, or did not answer, in time; the message says which."""


def format_progress(msg):
    """Return one line describing a CalibrationProgress message (um, m^2)."""
    line = f'[{STATE_NAMES.get(msg.state, msg.state)}] readings {msg.readings}'
    if msg.state in (CalibrationProgress.RUNNING, CalibrationProgress.SUCCEEDED):
        line += (f', iteration {msg.iteration}, cost {msg.cost:.6g} m^2, RMS residual '
                 f'{msg.rms_residual * 1e6:.4g} um')
    if msg.message:
        line += f': {msg.message}'
    return line


def spin_until(node, condition, timeout_sec, poll_sec=0.05):
    """
    Spin `node` alone until `condition()` is true; return whether it became true in time.

    For a node without a session (a test's or a bench's); `timeout_sec` in seconds.
    """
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


def matched_count(endpoint):
    """Return how many peers a publisher (subscriptions) or a subscription (publishers) has."""
    if hasattr(endpoint, 'get_subscription_count'):
        return endpoint.get_subscription_count()
    return endpoint.get_publisher_count()


class RosSession:
    """
    An rclpy context and node for a command-line client (use as a context manager).

    `ros_args`: extra ROS arguments (e.g. ['--ros-args', '-r', '__ns:=/robot']); `domain_id`
    overrides ROS_DOMAIN_ID. Signals are left to Python (Ctrl-C raises KeyboardInterrupt).
    """

    def __init__(self, name='prs3_calib', ros_args=None, domain_id=None):
        self.context = Context()
        options = {} if domain_id is None else {'domain_id': int(domain_id)}
        rclpy.init(args=['prs3-calib', *(ros_args or [])], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO, **options)
        self.node = rclpy.create_node(f'{name}_{time.monotonic_ns() % 1_000_000}',
                                      context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def spin_until(self, condition, timeout_sec=None, poll_sec=0.05):
        """Spin until `condition()` is true (return True) or `timeout_sec` s pass (False)."""
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        while not condition():
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return False
            self.executor.spin_once(timeout_sec=poll_sec if remaining is None
                                    else min(poll_sec, remaining))
        return True

    def spin_for(self, seconds):
        """Spin for `seconds` s."""
        self.spin_until(lambda: False, seconds)

    def subscribe_progress(self, callback):
        """Call `callback(msg)` for every CalibrationProgress on ``calibration/progress``."""
        return self.node.create_subscription(
            CalibrationProgress, PROGRESS_TOPIC, callback, PROGRESS_QOS)

    def subscribe_parameters(self, callback):
        """Call `callback(msg)` for published parameters (transient local: the last one too)."""
        return self.node.create_subscription(
            KinematicParametersMsg, PARAMETERS_TOPIC, callback, PARAMETERS_QOS)

    def subscribe_extended_parameters(self, callback):
        """Call `callback(msg)` for published extended parameters (transient local)."""
        return self.node.create_subscription(
            ExtendedParametersMsg, EXTENDED_PARAMETERS_TOPIC, callback, EXTENDED_PARAMETERS_QOS)

    def subscribe_events(self, callback, topic=EVENTS_TOPIC):
        """
        Call `callback(dict)` for every driver_sim event (JSON std_msgs/String) on `topic`.

        Transient local like the publisher: events published before this subscription matched
        (the first release of a plan that started at once) still arrive.
        """
        return self.node.create_subscription(
            String, topic, lambda msg: callback(event_dict(msg)), EVENTS_QOS)

    def wait_for_matches(self, endpoints, timeout_sec):
        """
        Spin until each (publisher or subscription, count) in `endpoints` has `count` matches.

        Return whether they all matched within `timeout_sec` s. A graph listing
        (count_subscribers) is not enough: it shows an endpoint before it has matched this
        one, and what is published until then to a volatile reader is lost.
        """
        return self.spin_until(lambda: all(matched_count(endpoint) >= count
                                           for endpoint, count in endpoints), timeout_sec)

    def client(self, srv_type, name, wait_sec):
        """Return a client of service `name` once it is available, else raise."""
        client = self.node.create_client(srv_type, name)
        if not self.spin_until(client.service_is_ready, wait_sec):
            self.node.destroy_client(client)
            raise ServiceUnavailable(
                f'service {self.node.resolve_service_name(name)!r} not available within '
                f'{wait_sec:g} s: is the node running on this ROS_DOMAIN_ID '
                f'({self.context.get_domain_id()})?')
        return client

    def call(self, client, request, timeout_sec=None):
        """Call a service and return its response; raise ServiceUnavailable on timeout."""
        future = client.call_async(request)
        if not self.spin_until(future.done, timeout_sec):
            client.remove_pending_request(future)
            raise ServiceUnavailable(
                f'no answer from {client.service_name!r} within {timeout_sec:g} s')
        return future.result()

    def calibrate(self, fixed=(), wait_sec=10.0, timeout_sec=None, model=''):
        """
        Call ``calibrate`` holding `fixed` (names; empty: the node's default).

        `model` '12', 'extended' or 'auto' ('': the node's model parameter).
        """
        client = self.client(Calibrate, CALIBRATE_SERVICE, wait_sec)
        request = Calibrate.Request(fixed_parameters=list(fixed), model=str(model))
        return self.call(client, request, timeout_sec)

    def trigger(self, name, wait_sec=10.0, timeout_sec=30.0):
        """Call a std_srvs/Trigger service `name`; return its response."""
        return self.call(self.client(Trigger, name, wait_sec), Trigger.Request(), timeout_sec)
