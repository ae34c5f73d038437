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
Detector node: sensor_msgs/JointState on ``joint_states`` in, SingularReading out.

A thin wrapper over :class:`prs3_calibration.detection.stream.JointStateStream` (which maps the
message's joint names onto the configured order, converts header stamps, never arrival time, to
seconds and feeds the :class:`~prs3_calibration.detection.detector.SingularityDetector`): it
publishes each reading on ``output_topic`` (default ``singular_readings``, relative so namespaces
and remapping apply). Bad messages are dropped, counted and logged once per kind; the node never
dies on input. The joint_states subscription is reliable and KEEP_ALL
(:func:`~prs3_calibration.ros.interface.joint_states_qos`): when the node falls behind, its full
queue makes a KEEP_ALL publisher (driver_sim) wait instead of losing samples; samples a
KEEP_LAST publisher overwrites show up as a gap in the stamps, which the detector logs.
"""

import sys

from builtin_interfaces.msg import Time
from prs3_calibration.detection.stream import checked_joint_names, JointStateStream
from prs3_calibration.detection.stream import MESSAGE_REJECTION_KINDS
from prs3_calibration.ros.interface import (
    DEFAULT_JOINT_NAMES, joint_states_qos, JOINT_STATES_TOPIC, READINGS_QOS, READINGS_TOPIC,
    take_pending)
from prs3_calibration.ros.parameters import (
    declare_parameters, integer, number, one_of, ParameterError, ParameterSpec)
from prs3_calibration.ros.runner import run_node
from prs3_calibration_msgs.msg import SingularReading
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.validate_topic_name import validate_topic_name
from sensor_msgs.msg import JointState

# Detector settings exposed as parameters (SingularityDetector checks how they relate).
DETECTOR_PARAMETERS = (
    ParameterSpec('lock_tolerance', 2e-5, 'Largest deviation of a locked joint from its rest '
                  'value, metres (> 0; well above the encoder noise).', number()),
    ParameterSpec('min_rise', 1e-3, 'Smallest rise of the released joint from rest to its peak, '
                  'metres (> lock_tolerance).', number()),
    ParameterSpec('fit_window', 0.2, 'Largest full width of the peak-fit window, seconds (> 0).',
                  number()),
    ParameterSpec('fit_drop', 2e-4, 'Height below the peak that bounds the fit window, metres '
                  '(> 0). A release must retract at least this far before it is reported.',
                  number()),
    ParameterSpec('max_fit_drop', 5e-4, 'Height below the peak the fit window never extends '
                  'beyond, metres (>= fit_drop; below the retraction the driver allows before '
                  'it stops the joint).', number()),
    ParameterSpec('fit_degree', 4, 'Degree of the polynomial fitted around the peak (2 to 4).',
                  integer()),
    ParameterSpec('min_fit_samples', 9, 'Fewest samples in the peak fit (>= fit_degree + 2).',
                  integer()),
    ParameterSpec('max_fit_rms', 5e-6, 'Largest accepted RMS of the fit residuals, metres (> 0).',
                  number()),
    ParameterSpec('rest_time', 0.02, 'Time all joints must stay within lock_tolerance / 2 of one '
                  'value before a release counts, seconds (> 0).', number()),
    ParameterSpec('stall_time', 0.25, 'A release with no new maximum and no retraction for this '
                  'long is abandoned (stall or limit), seconds (> 0).', number()),
    ParameterSpec('max_release_time', 20.0, 'Longest time from release start to a reported peak, '
                  'seconds (> 0; heavily damped releases take seconds).', number()),
    ParameterSpec('max_gap', 0.05, 'Largest interval between joint-state stamps; a longer gap '
                  'abandons a release, seconds (> 0).', number()),
    ParameterSpec('buffer_size', 2048, 'Samples kept for the peak fit (>= min_fit_samples).',
                  integer()),
    ParameterSpec('restart_interval', 1.0, 'A joint-state stamp earlier than the previous one by '
                  'more than this starts a new stream (a restarted driver): the detector resets, '
                  'seconds (> 0).', number()),
)
EXECUTOR_KINDS = ('single_threaded', 'events')

SAMPLE_REJECTION_TEXT = {
    'non_finite_stamp': 'non-finite stamp',
    'non_finite_position': 'NaN or infinite position',
    'not_numeric': 'non-numeric stamp or position',
    'wrong_length': 'wrong number of positions',
    'duplicate_stamp': 'duplicate stamp (same as the previous sample)',
    'out_of_order_stamp': 'stamp earlier than the previous sample',
}


def checked_joint_names_parameter(name, names):
    """Return `names` as a list of three distinct non-empty strings, else raise ParameterError."""
    try:
        return list(checked_joint_names(names, name))
    except ValueError as error:
        raise ParameterError(str(error)) from None


def checked_topic(name, value):
    """Return `value` if it is a valid ROS topic name, else raise naming `name`."""
    if not isinstance(value, str):
        raise ParameterError(f'{name} must be a topic name (string), got {value!r}')
    try:
        validate_topic_name(value)
    except Exception as error:     # rclpy raises its own InvalidTopicNameException
        raise ParameterError(f'{name} must be a valid topic name, got {value!r}: {error}')
    return value


NODE_PARAMETERS = (
    ParameterSpec('joint_names', list(DEFAULT_JOINT_NAMES), 'Names of joints 0, 1, 2 in '
                  'JointState messages (3 distinct names, any order in the message; other '
                  'joints are ignored).', checked_joint_names_parameter,
                  static_type=Parameter.Type.STRING_ARRAY),
    ParameterSpec('output_topic', READINGS_TOPIC, 'Topic for '
                  'prs3_calibration_msgs/SingularReading (relative by default).',
                  checked_topic, static_type=Parameter.Type.STRING),
    ParameterSpec('executor', 'single_threaded', "Executor: 'single_threaded' (rclpy's "
                  "default) or 'events' (rclpy's experimental events executor, ~4x less CPU "
                  'per message; for streams well above 1 kHz).', one_of(*EXECUTOR_KINDS),
                  static_type=Parameter.Type.STRING),
)
#: Every parameter of the node, in declaration order.
PARAMETERS = NODE_PARAMETERS + DETECTOR_PARAMETERS


class DetectorNode(Node):
    """Subscribe to joint states, publish singular readings (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('detector', **kwargs)
        values = declare_parameters(self, PARAMETERS)
        settings = {spec.name: values[spec.name] for spec in DETECTOR_PARAMETERS}
        self.joint_names = values['joint_names']
        output_topic = values['output_topic']
        self.executor_kind = values['executor']
        try:
            self.stream = JointStateStream(self.joint_names, on_reject=self._log_rejection,
                                           **settings)
        except ValueError as error:
            raise ParameterError(str(error)) from error
        self.detector = self.stream.detector
        self._logged_kinds = set()
        self._sample_rejections_seen = 0
        self._restarts_seen = 0
        self._abandoned_seen = 0
        self.readings_published = 0
        self._publisher = self.create_publisher(SingularReading, output_topic, READINGS_QOS)
        self._subscription = self.create_subscription(
            JointState, JOINT_STATES_TOPIC, self._on_joint_state, joint_states_qos())
        self.get_logger().info(
            f'detecting singular readings of joints {self.joint_names} on '
            f'{self._subscription.topic_name} -> {self._publisher.topic_name} '
            f'(lock tolerance {self.detector.lock_tolerance} m, minimum rise '
            f'{self.detector.min_rise} m, fit drop {self.detector.fit_drop} m, fit window '
            f'<= {self.detector.fit_window} s, degree {self.detector.fit_degree})')

    # -- input ------------------------------------------------------------------------------

    @property
    def messages_received(self):
        """Return how many joint_states messages arrived (count)."""
        return self.stream.messages

    @property
    def rejections(self):
        """Return {kind: count} of the messages dropped before the detector (all kinds)."""
        return self.stream.rejections

    def _log_rejection(self, kind, detail):
        self._log_once(kind, MESSAGE_REJECTION_KINDS[kind], detail)

    def _log_once(self, kind, text, detail=''):
        if kind in self._logged_kinds:
            return
        self._logged_kinds.add(kind)
        self.get_logger().warning(
            f'dropping bad joint_states input: {text}{detail} (logged once; further '
            f'occurrences are only counted)')

    def _on_joint_state(self, msg):
        self._on_sample(msg)
        # The rest of a burst in this dispatch: at 1 kHz the executor's round trip, not the
        # detector, is what a loaded machine cannot keep up with.
        for taken, _ in take_pending(self._subscription, JointState):
            self._on_sample(taken)

    def _on_sample(self, msg):
        stamp = msg.header.stamp
        readings = self.stream.feed(stamp.sec, stamp.nanosec, msg.name, msg.position)
        if self.stream.ignored_joints and 'extra_joints' not in self._logged_kinds:
            self._logged_kinds.add('extra_joints')
            self.get_logger().info(
                f'ignoring joints not configured: {list(self.stream.ignored_joints)}')
        rejected = sum(self.detector.diagnostics.values())
        if rejected != self._sample_rejections_seen:
            self._sample_rejections_seen = rejected
            for kind, count in self.detector.diagnostics.items():
                if count:
                    self._log_once(kind, SAMPLE_REJECTION_TEXT[kind])
        if self.detector.events['stream_restart'] != self._restarts_seen:
            self._restarts_seen = self.detector.events['stream_restart']
            self.get_logger().info(
                f'joint_states stamps jumped back by more than restart_interval '
                f'({self.detector.restart_interval:g} s): a new stream (driver restart?), '
                f'detector reset')
        if self.detector.abandoned_count != self._abandoned_seen:
            self._log_abandoned()
        for reading in readings:
            self._publish(reading, msg.header.frame_id)

    def _log_abandoned(self):
        new = self.detector.abandoned_count - self._abandoned_seen
        self._abandoned_seen = self.detector.abandoned_count
        for lost in list(self.detector.abandoned)[-new:]:
            # A release past its peak is certainly lost; before it, the same pattern is also
            # the start of a commanded move, which is normal. Two call sites: rclpy refuses
            # (ValueError) a call site whose severity changes between calls.
            if lost.peak_passed:
                self.get_logger().warning(lost.describe())
            else:
                self.get_logger().info(lost.describe())

    def summary(self):
        """Return a one-line account of the messages seen, rejected and readings published."""
        rejected = {kind: count for kind, count in
                    {**self.rejections, **self.detector.diagnostics}.items() if count}
        lost = {kind: count for kind, count in self.detector.events.items()
                if count and kind.startswith(('aborted_', 'rejected_'))}
        return (f'joint_states messages received: {self.messages_received}, rejected: '
                f'{rejected or "none"}, singular readings published: {self.readings_published}'
                f', releases without a reading: {lost or "none"}, stream restarts: '
                f'{self.detector.events["stream_restart"]}')

    def _publish(self, reading, frame_id):
        msg = SingularReading()
        msg.header.stamp = Time(sec=reading.stamp[0], nanosec=reading.stamp[1])
        msg.header.frame_id = frame_id
        msg.released_joint = reading.released
        msg.position = [float(value) for value in reading.q]
        msg.fit_rms = float(reading.fit_rms)
        msg.samples_used = int(reading.samples)
        msg.peak_std = float(reading.peak_std)
        # Numbered from 1 in publishing order, so that a consumer can see a lost reading.
        msg.sequence = self.readings_published + 1
        self._publisher.publish(msg)
        self.readings_published += 1
        self.get_logger().info(
            f'singular reading: joint {reading.released} ({self.joint_names[reading.released]}) '
            f'peak {reading.q[reading.released]:.9f} m, locked '
            f'{[round(float(v), 9) for i, v in enumerate(reading.q) if i != reading.released]} '
            f'm, fit RMS {reading.fit_rms * 1e6:.3f} um over {reading.samples} samples, peak '
            f'std {reading.peak_std * 1e6:.3f} um (reading {msg.sequence})')


def make_executor(node):
    """Return the executor the node's ``executor`` parameter names."""
    if node.executor_kind == 'events':
        # rclpy's C++ events executor: ~4x less CPU per message, but experimental in Jazzy
        # (fixes to it landed after the pinned rclpy), hence opt-in.
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def main(args=None):
    """Run the detector node until SIGINT or SIGTERM; return the exit status."""
    return run_node('detector', DetectorNode, make_executor, args)


if __name__ == '__main__':
    sys.exit(main())
