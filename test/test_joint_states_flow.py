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
No joint_states sample is lost to a reader that falls behind: the driver waits for it.

A reader starved for longer than its queue and the publisher's history hold (the old
KEEP_LAST QoS lost samples once a backlog passed ~25000: 5000 in the reader, the middleware's
resource limit, and 20000 in the writer) still gets every sample, exactly 1 / rate_hz apart,
because the KEEP_ALL driver_sim blocks instead of overwriting.
"""

import time

import numpy as np
from ros_harness import spin_until

RATE_HZ = 10000.0
#: The reader takes nothing for this long: far more samples than any queue on the way holds.
STARVED_SEC = 6.0
#: Samples received after the starvation before the stream is judged (more than the old
#: QoS could hold: a loss would be among them).
AFTER_STARVATION = 40000


class StampRecorder:
    """Record the header stamps (ns) of joint_states, draining each burst in one dispatch."""

    def __init__(self, node, topic):
        from prs3_calibration.ros.interface import joint_states_qos
        from sensor_msgs.msg import JointState

        self.stamps = []
        self._type = JointState
        self._subscription = node.create_subscription(JointState, topic, self._on_state,
                                                      joint_states_qos())

    def _on_state(self, msg):
        from prs3_calibration.ros.interface import take_pending

        self._record(msg)
        for taken, _ in take_pending(self._subscription, self._type):
            self._record(taken)

    def _record(self, msg):
        self.stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)


def test_a_reader_starved_beyond_every_queue_loses_no_sample(ros_node, ros_processes):
    recorder = StampRecorder(ros_node, '/flow/joint_states')
    # Idle holding is published in real time at rate_hz: 10 kHz of messages.
    driver = ros_processes.start('driver_sim', '--ros-args', '-r', '__ns:=/flow', '-p',
                                 f'rate_hz:={RATE_HZ}', '-p', 'workers:=0')
    assert spin_until(ros_node, lambda: len(recorder.stamps) >= 1000, 60.0), \
        ros_processes.report()
    time.sleep(STARVED_SEC)          # the reader's process takes nothing
    before = len(recorder.stamps)
    spin_until(ros_node, lambda: len(recorder.stamps) >= before + AFTER_STARVATION, 30.0)
    output = driver.output()
    stamps = np.array(recorder.stamps)
    steps = np.diff(stamps)
    lost = np.round(steps / (1e9 / RATE_HZ)).astype(int) - 1
    assert lost.max() == 0 and lost.min() == 0, (
        f'{lost[lost > 0].sum()} samples lost in {np.count_nonzero(lost)} gaps '
        f'({stamps.size} received)\n{output}')
    assert np.all(np.abs(steps - 1e9 / RATE_HZ) <= 1)      # ns rounding of the stamps
    assert stamps.size >= before + AFTER_STARVATION, (stamps.size, before, output)
    # The driver waited for this reader (its history full), and says so.
    assert 'a reader is behind' in output and 'Traceback' not in output, output
    assert ros_processes.stop(driver) == 0
