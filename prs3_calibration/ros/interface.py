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
The package's ROS edge: topic and service names, QoS profiles, message <-> core conversions.

Every node, :mod:`prs3_calibration.ros.client`, the demo, the benches and the tests take their
names and QoS from here, so a publisher and its subscribers cannot disagree (a transient-local
topic read with a volatile subscription loses what was published before it matched). The
names themselves live in the rclpy-free :mod:`prs3_calibration.service.wiring`.
"""

import json

import numpy as np
from prs3_calibration.core.extended_model import BRANCH_FIELDS, ExtendedParameters
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.service.wiring import (  # noqa: F401 (re-exported: the ROS edge)
    CALIBRATE_SERVICE, CLEAR_READINGS_SERVICE, DEFAULT_JOINT_NAMES, EVENTS_TOPIC,
    EXTENDED_PARAMETERS_TOPIC, JOINT_STATES_TOPIC, PARAMETERS_TOPIC, PROGRESS_TOPIC,
    READINGS_TOPIC, RUN_PLAN_SERVICE)
from prs3_calibration_msgs.msg import CalibrationProgress
from prs3_calibration_msgs.msg import ExtendedParameters as ExtendedParametersMsg
from prs3_calibration_msgs.msg import KinematicParameters as KinematicParametersMsg
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String


def joint_states_qos():
    """
    Return the QoS of ``joint_states``: reliable and KEEP_ALL, publishers and subscribers.

    No sample is lost to a slow reader, and memory stays bounded: a reader's queue is bounded
    by the middleware's resource limits (Fast DDS: 5000 samples, 2.5 s of the demo's 2 kHz
    stream; a KEEP_LAST depth beyond that is not honoured). A full reader refuses new samples
    without acknowledging them; a KEEP_ALL writer (driver_sim) keeps what is unacknowledged
    (as many samples at most) and blocks in ``publish`` until the readers have room, so the
    stream slows to the slowest reader's pace. A KEEP_LAST writer (a real robot's driver,
    which must not wait) overwrites instead: the detector then sees a gap in the stamps and
    logs it.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


#: driver_sim/events: reliable and transient local, the last 1000 events kept, so a reader
#: that matches late still gets them. Every reader must use this profile: a volatile
#: subscription gets none of the events published before it matched.
EVENTS_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: calibration/parameters: late subscribers get the last published set.
PARAMETERS_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: calibration/extended_parameters: as calibration/parameters, for extended-model results.
EXTENDED_PARAMETERS_QOS = PARAMETERS_QOS
#: calibration/progress: one message per LM iteration, none lost by a slow reader.
PROGRESS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
#: The calibrator publishes its progress latched: a late subscriber (``ros2 topic echo --once``)
#: gets the latest report at once; PROGRESS_QOS readers match it.
PROGRESS_PUBLISHER_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: singular_readings: deep enough for a 10 s burst at 1000 readings/s while a group commit runs.
READINGS_QOS = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)

STATE_NAMES = {CalibrationProgress.IDLE: 'IDLE', CalibrationProgress.COLLECTING: 'COLLECTING',
               CalibrationProgress.RUNNING: 'RUNNING', CalibrationProgress.SUCCEEDED: 'SUCCEEDED',
               CalibrationProgress.FAILED: 'FAILED'}
FINISHED_STATES = (CalibrationProgress.SUCCEEDED, CalibrationProgress.FAILED)


#: Most messages one subscription callback takes from its queue beyond the one dispatched.
MAX_TAKEN_PER_DISPATCH = 1000


def take_pending(subscription, msg_type, limit=MAX_TAKEN_PER_DISPATCH):
    """
    Yield (message, info) already queued on `subscription`, at most `limit`, then stop.

    Called from the subscription's callback: an executor round trip costs far more CPU than a
    small message, so a burst (a 1 kHz joint-state stream on a loaded machine) is drained in
    one dispatch instead of one message per dispatch. Stops quietly when the subscription is
    being destroyed (shutting down).
    """
    for _ in range(limit):
        try:
            with subscription.handle:
                taken = subscription.handle.take_message(msg_type, False)
        except Exception:   # the subscription is being destroyed: shutting down
            return
        if taken is None:
            return
        yield taken


def parameters_message(params):
    """Return a KinematicParameters message for a 12-vector or core KinematicParameters."""
    v = params.as_vector() if isinstance(params, KinematicParameters) else params
    v = [float(x) for x in v]
    return KinematicParametersMsg(alpha=v[0], beta=v[1], r_p=v[2], l=v[3:6], gamma=v[6:9],
                                  d0=v[9:12])


def parameters_vector(msg):
    """Return the 12-vector (model order, SI units) of a KinematicParameters message."""
    return [msg.alpha, msg.beta, msg.r_p, *msg.l, *msg.gamma, *msg.d0]


def extended_message(params):
    """Return an ExtendedParameters message for a 36-vector or core ExtendedParameters."""
    v = params.as_vector() if isinstance(params, ExtendedParameters) else params
    rows = [[float(x) for x in row] for row in np.asarray(v, dtype=float).reshape(3, -1)]
    fields, start = {}, 0
    for name, size in BRANCH_FIELDS:
        fields[name] = [x for row in rows for x in row[start:start + size]]
        start += size
    return ExtendedParametersMsg(**fields)


def extended_vector(msg):
    """Return the 36-vector (EXTENDED_PARAMETER_NAMES order, SI) of an ExtendedParameters."""
    vector = []
    for i in range(3):
        for name, size in BRANCH_FIELDS:
            vector += list(getattr(msg, name)[i * size:(i + 1) * size])
    return vector


def event_message(event):
    """Return the std_msgs/String of a driver_sim event dict (JSON)."""
    return String(data=json.dumps(event))


def event_dict(msg):
    """Return the event dict of a driver_sim/events message."""
    return json.loads(msg.data)
