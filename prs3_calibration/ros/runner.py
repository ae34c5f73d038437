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
How every node of the package runs and stops: one ``main()`` loop for all three.

:func:`run_node` initialises rclpy with the package's own SIGINT/SIGTERM handlers (so the
context stays valid while the node stops: a running job is cancelled and the node's summary
reaches the log), spins ``spin_once`` in a loop while ``rclpy.ok()`` and no signal came (rclpy's
``spin()`` sometimes misses a SIGTERM), then closes the node, shuts the executor down and
destroys the node. An invalid parameter ends it at start-up with exit status 2 and a message
naming the parameter.
"""

import signal
import sys
import threading

from prs3_calibration.ros.parameters import ParameterError
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

#: Longest wait in one spin_once, seconds: how long a signal may wait to be noticed.
SPIN_SEC = 0.2
#: Longest wait for the executor's callbacks (e.g. a cancelled calibration) at shutdown, s.
SHUTDOWN_TIMEOUT_SEC = 10.0


def run_node(name, make_node, make_executor=None, args=None):
    """
    Run the node `make_node()` returns until SIGINT or SIGTERM; return the exit status.

    `make_executor(node)` returns its executor (default: SingleThreadedExecutor). The node
    may define ``step(executor)`` (one loop iteration, spinning at most SPIN_SEC; default:
    ``executor.spin_once``), ``close()`` (called first when stopping: cancel work, stop
    workers) and ``summary()`` (a line logged at the end).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        node = make_node()
    except ParameterError as error:
        print(f'{name}: invalid parameter: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = (make_executor or (lambda _: SingleThreadedExecutor()))(node)
    executor.add_node(node)
    step = getattr(node, 'step', None) or (lambda e: e.spin_once(timeout_sec=SPIN_SEC))
    try:
        while rclpy.ok() and not stop.is_set():
            step(executor)
    except ExternalShutdownException:
        pass
    finally:
        close = getattr(node, 'close', None)
        if close is not None:
            close()
        summary = getattr(node, 'summary', None)
        if summary is not None:
            node.get_logger().info(summary())
        executor.shutdown(timeout_sec=SHUTDOWN_TIMEOUT_SEC)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
