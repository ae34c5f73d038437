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
Singular readings from a stream of joint-state messages, the way the detector node finds them.

:class:`JointStateStream` takes what a ``sensor_msgs/JointState`` message carries (header stamp
as sec / nanosec, joint names, positions) and does what the detector node does with it: it
picks the configured joints by name (any order in the message, other joints ignored), converts
the header stamp to seconds from a whole-second origin (the first message's ``sec``), feeds a
:class:`~prs3_calibration.detection.detector.SingularityDetector` and turns each reading's
stamp back into (sec, nanosec). Messages the node drops are dropped and counted here too.

:func:`detector_settings_from_yaml` reads the node's parameter file (``config/detector.yaml``
layout), so an offline run uses the node's settings.
"""

from dataclasses import dataclass
import inspect
import math

from prs3_calibration.detection.detector import SingularityDetector
import yaml

DEFAULT_JOINT_NAMES = ('joint_0', 'joint_1', 'joint_2')

#: Messages dropped before the detector sees a sample (the detector node's kinds).
MESSAGE_REJECTION_KINDS = {
    'missing_stamp': 'header stamp is zero (unset)',
    'name_position_mismatch': 'name and position arrays differ in length',
    'missing_joint': 'a configured joint is missing from the message',
    'duplicate_joint_name': 'a joint name appears twice in the message',
}

#: Detector node parameters that do not concern detection (transport and threading).
NODE_ONLY_PARAMETERS = ('output_topic', 'executor')


def _detector_parameter_names():
    names = list(inspect.signature(SingularityDetector.__init__).parameters)
    return tuple(name for name in names if name not in ('self', 'joint_count'))


#: Keyword arguments of SingularityDetector that a parameter file may set.
DETECTOR_SETTING_NAMES = _detector_parameter_names()


def checked_joint_names(names, what='joint_names'):
    """
    Return `names` as a tuple of three distinct non-empty strings, else raise ValueError.

    `what` names the setting in the message.
    """
    try:
        names = tuple(names)
    except TypeError:
        raise ValueError(f'{what} must be 3 names (joints 0, 1, 2), got {names!r}') from None
    if len(names) != 3 or not all(isinstance(name, str) and name for name in names):
        raise ValueError(f'{what} must be 3 non-empty names (joints 0, 1, 2), got '
                         f'{list(names)!r}')
    if len(set(names)) != 3:
        raise ValueError(f'{what} must be distinct, got {list(names)!r}')
    return names


def split_stamp(origin_sec, seconds):
    """Return (sec, nanosec) of ``origin_sec + seconds`` (seconds), as the node stamps readings."""
    whole = math.floor(seconds)
    nanosec = int(round((seconds - whole) * 1e9))
    if nanosec >= 1_000_000_000:
        whole, nanosec = whole + 1, nanosec - 1_000_000_000
    return int(origin_sec + whole), nanosec


@dataclass(frozen=True, eq=False)
class StampedReading:
    """
    A detected singular reading with its peak stamp as in the node's SingularReading message.

    `released` joint index (0-2); `q` (3,) encoder readings at the peak (m); `stamp` (sec,
    nanosec) of the fitted peak; `fit_rms` (m) and `samples` of the peak fit; `peak_std` (m)
    the standard error of the fitted peak value (NaN if unknown).
    """

    released: int
    q: tuple
    stamp: tuple
    fit_rms: float
    samples: int
    peak_std: float = math.nan


class JointStateStream:
    """
    Feed joint-state messages to a singularity detector exactly as the detector node does.

    `joint_names` are the names of joints 0, 1, 2; `settings` are SingularityDetector keyword
    arguments (metres, seconds), e.g. from :func:`detector_settings_from_yaml`. Raises
    ValueError naming a bad setting. `on_reject(kind, detail)`, if given, is called for every
    dropped message (kind one of MESSAGE_REJECTION_KINDS), e.g. to log it.
    """

    def __init__(self, joint_names=DEFAULT_JOINT_NAMES, on_reject=None, **settings):
        self.joint_names = checked_joint_names(joint_names)
        self.on_reject = on_reject
        self.detector = SingularityDetector(joint_count=3, **settings)
        self.rejections = dict.fromkeys(MESSAGE_REJECTION_KINDS, 0)
        self.first_rejection = {}
        self.ignored_joints = ()
        self.messages = 0
        self.readings = 0
        self._name_order = None
        self._index = None
        self._origin_sec = None

    def _joint_index(self, names):
        """Return (message index of each configured joint, '') or (rejection kind, detail)."""
        if names != self._name_order:
            order = {}
            for position, name in enumerate(names):
                if name in order:
                    return 'duplicate_joint_name', f': {name!r}'
                order[name] = position
            missing = [name for name in self.joint_names if name not in order]
            if missing:
                return 'missing_joint', f': {missing} not in {list(names)}'
            extra = sorted(set(order) - set(self.joint_names))
            if extra and not self.ignored_joints:
                self.ignored_joints = tuple(extra)
            self._name_order = list(names)
            self._index = [order[name] for name in self.joint_names]
        return self._index, ''

    def _reject(self, kind, detail=''):
        self.rejections[kind] += 1
        self.first_rejection.setdefault(kind, (self.messages, detail))
        if self.on_reject is not None:
            self.on_reject(kind, detail)
        return []

    def feed(self, sec, nanosec, names, positions):
        """
        Take one message: header stamp `sec`, `nanosec`; `names`, `positions` (m) sequences.

        Return the :class:`StampedReading` items it completes (usually none).
        """
        self.messages += 1
        if sec == 0 and nanosec == 0:
            return self._reject('missing_stamp')
        names, positions = list(names), list(positions)
        if len(names) != len(positions):
            return self._reject('name_position_mismatch',
                                f': {len(names)} names, {len(positions)} positions')
        index, detail = self._joint_index(names)
        if isinstance(index, str):
            return self._reject(index, detail)
        if self._origin_sec is None:
            # Seconds relative to a whole-second origin keep sub-nanosecond float resolution.
            self._origin_sec = sec
        seconds = (sec - self._origin_sec) + nanosec * 1e-9
        found = self.detector.update(seconds, [positions[i] for i in index])
        self.readings += len(found)
        return [StampedReading(int(reading.released), tuple(float(v) for v in reading.q),
                               split_stamp(self._origin_sec, reading.stamp),
                               float(reading.fit_rms), int(reading.samples),
                               float(reading.peak_std))
                for reading in found]

    def rejected(self):
        """Return {kind: count} of every dropped message and sample kind seen (nonzero only)."""
        return {kind: count for kind, count in
                {**self.rejections, **self.detector.diagnostics}.items() if count}

    def summary(self):
        """Return a one-line account of the messages seen, rejected and readings found."""
        return (f'joint_states messages: {self.messages}, rejected: '
                f'{self.rejected() or "none"}, singular readings: {self.readings}')


def detector_settings_from_yaml(path):
    """
    Return (joint_names, settings) from a detector node parameter file (detector.yaml layout).

    The file holds one node entry (``/**/detector:`` or ``detector:``) with ``ros__parameters``;
    node-only parameters (output topic, executor) are ignored; an unknown parameter, a
    non-numeric value or a file that is not such YAML raises ValueError naming it.
    """
    try:
        with open(path) as stream:
            data = yaml.safe_load(stream)
    except OSError as error:
        raise ValueError(f'cannot read detector parameters {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ValueError(f'{path}: not valid YAML: {error}') from None
    entries = {key: value for key, value in (data or {}).items()
               if isinstance(value, dict) and 'ros__parameters' in value} \
        if isinstance(data, dict) else {}
    if len(entries) > 1:
        entries = {key: value for key, value in entries.items()
                   if str(key).rstrip('/').endswith('detector')}
    if len(entries) != 1:
        raise ValueError(f'{path}: expected one node entry with ros__parameters (e.g. '
                         f'"/**/detector:"), found {len(entries)}')
    (node, entry), = entries.items()
    parameters = entry['ros__parameters'] or {}
    if not isinstance(parameters, dict):
        raise ValueError(f'{path}: {node}.ros__parameters must be a mapping')
    joint_names = DEFAULT_JOINT_NAMES
    settings = {}
    for name, value in parameters.items():
        if name == 'joint_names':
            try:
                joint_names = checked_joint_names(value)
            except ValueError as error:
                raise ValueError(f'{path}: {error}') from None
        elif name in NODE_ONLY_PARAMETERS:
            continue
        elif name in DETECTOR_SETTING_NAMES:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f'{path}: {name} must be a number, got {value!r}')
            settings[name] = value
        else:
            raise ValueError(f'{path}: unknown detector parameter {name!r}; accepted: '
                             f'joint_names {" ".join(DETECTOR_SETTING_NAMES)} '
                             f'{" ".join(NODE_ONLY_PARAMETERS)}')
    # The node casts integer parameters; the detector validates every value and range.
    try:
        SingularityDetector(joint_count=3, **settings)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{path}: {error}') from None
    return joint_names, settings
