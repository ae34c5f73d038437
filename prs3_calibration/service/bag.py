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
Recorded runs: ``sensor_msgs/JointState`` in rosbag2 MCAP bags, read and written without ROS.

Reading (:func:`detect_bag`): a bag folder (``metadata.yaml`` plus MCAP files, as ``ros2 bag
record`` writes them in Jazzy) or one ``.mcap`` file. Records are read in file order (the order
the recorder received them, as the detector node would have) with the ``mcap`` library and
decoded from CDR with ``mcap-ros2-support``, using the schema embedded in the file; every
message goes through :class:`~prs3_calibration.detection.stream.JointStateStream`, the node's
own joint selection and detector. A cut-short file, header stamps that go backwards, a missing
topic or a topic of another type end the run with a clear message; the readings found up to
there are kept in the result.

Writing (:class:`JointStateBagWriter`, :func:`record_simulated_plan`): the layout rosbag2 uses
(folder, ``<name>_0.mcap``, ``metadata.yaml`` version 9), ``ros2`` profile, ``ros2msg``
schema with its dependencies, CDR messages, the channel's offered QoS and type hash, so that
``ros2 bag play`` replays it on a ROS 2 Jazzy install.
"""

from dataclasses import dataclass, field
import os
from pathlib import Path
import struct

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from prs3_calibration.detection.stream import DEFAULT_JOINT_NAMES, JointStateStream
from prs3_calibration.service.dataset import checked_reading
import yaml
from zstandard import ZstdError

#: What the mcap reader raises where a record is cut short or damaged.
_DAMAGED_FILE_ERRORS = (McapError, EOFError, ValueError, struct.error, ZstdError)

JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
DEFAULT_TOPIC = '/joint_states'
#: The ros2msg definition rosbag2 embeds for JointState: the type, then each dependency.
JOINT_STATE_DEFINITION = """std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort

================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id

================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
#: RIHS01 type description hash of sensor_msgs/msg/JointState (ROS 2 Jazzy).
JOINT_STATE_TYPE_HASH = 'RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e'
#: rmw's "infinite" duration as rosbag2 writes it.
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}
#: The QoS the simulated driver offers on joint_states (reliable, volatile, keep all: the
#: driver waits for a slow reader; docs/design.md section 7).
OFFERED_QOS = [{
    'history': 'keep_all', 'depth': 0, 'reliability': 'reliable',
    'durability': 'volatile', 'deadline': dict(_INFINITE), 'lifespan': dict(_INFINITE),
    'liveliness': 'automatic', 'liveliness_lease_duration': dict(_INFINITE),
    'avoid_ros_namespace_conventions': False}]
METADATA_VERSION = 9
#: MCAP chunk size (bytes) of written bags: what the rosbag2 MCAP plugin uses by default.
CHUNK_SIZE = 768 * 1024
#: Bytes between progress reports when reading.
PROGRESS_STEP = 1 << 20


class BagError(ValueError):
    """A bag cannot be read or written as asked; the message says why and where."""


# -- reading --------------------------------------------------------------------------------


def bag_files(path):
    """
    Return the MCAP files of a bag, in recording order.

    `path`: a ``.mcap`` file, or a bag folder whose ``metadata.yaml`` lists its files
    (``relative_file_paths``); a folder without one gives its ``*.mcap`` files sorted by name.
    """
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f'bag {path} does not exist (expected a bag folder or an .mcap file)')
    metadata = path / 'metadata.yaml'
    if metadata.is_file():
        try:
            info = yaml.safe_load(metadata.read_text())['rosbag2_bagfile_information']
            names = [str(name) for name in info['relative_file_paths']]
            storage = info.get('storage_identifier', 'mcap')
        except (yaml.YAMLError, TypeError, KeyError) as error:
            raise BagError(f'{metadata}: not a rosbag2 metadata file ({error})') from None
        if storage != 'mcap':
            raise BagError(f'{path}: storage {storage!r}; only MCAP bags can be read (convert '
                           'it with `ros2 bag convert` to storage mcap)')
        files = [path / name for name in names]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f'{path}: files listed in metadata.yaml are missing: {missing}')
        return files
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagError(f'{path}: no metadata.yaml and no .mcap file in the folder')
    return files


def _summary_topics(file):
    """Return {topic: type} from a file's summary section, or None when it has none."""
    try:
        with open(file, 'rb') as stream:
            summary = SeekingReader(stream).get_summary()
    except (McapError, ValueError, OSError, EOFError):
        return None
    if summary is None:
        return None
    return {channel.topic: summary.schemas[channel.schema_id].name
            if channel.schema_id in summary.schemas else '(no schema)'
            for channel in summary.channels.values()}


def _describe_topics(topics):
    if not topics:
        return 'it has no topics'
    return 'its topics: ' + ', '.join(f'{name} ({kind})' for name, kind in sorted(topics.items()))


@dataclass
class BagDetection:
    """
    Result of :func:`detect_bag`.

    `readings` :class:`~prs3_calibration.service.dataset.StoredReading` items in the order
    found; `messages` joint-state messages read; `stream` the JointStateStream (rejection
    counts, detector events); `complete` False when reading stopped early, `problem` then says
    why; `notes` other remarks (messages dropped as the node drops them).
    """

    readings: list = field(default_factory=list)
    messages: int = 0
    stream: JointStateStream = None
    complete: bool = True
    problem: str = ''
    notes: list = field(default_factory=list)


def _stamp_text(stamp):
    return f'{stamp[0]}.{stamp[1]:09d} s'


def detect_bag(path, topic=DEFAULT_TOPIC, joint_names=DEFAULT_JOINT_NAMES, settings=None,
               progress=None, keep_going=False):
    """
    Detect the singular readings in a bag's joint states, as the detector node would.

    `topic` the JointState topic (a leading '/' is added when missing); `joint_names` and
    `settings` (SingularityDetector keywords) as the node's parameters; `progress(fraction)`
    is called as the files are read (0 to 1, by bytes). Header stamps that do not increase
    stop the run unless `keep_going`: then they go to the detector as in the node (a small
    step back is dropped, a jump back beyond its restart_interval starts a new stream).
    Returns :class:`BagDetection`; raises BagError when the bag cannot be read at all, has no
    such topic or the topic carries another type.
    """
    topic = topic if topic.startswith('/') else '/' + topic
    files = bag_files(path)
    stream = JointStateStream(joint_names, **(settings or {}))
    result = BagDetection(stream=stream)
    sizes = [os.path.getsize(f) for f in files]
    total = max(1, sum(sizes))
    done = 0
    seen_topics = {}
    previous = None
    for file, size in zip(files, sizes):
        summary_topics = _summary_topics(file)
        if summary_topics is not None:
            seen_topics.update(summary_topics)
            if topic not in summary_topics:
                continue
            if summary_topics[topic] != JOINT_STATE_TYPE:
                raise BagError(f'{file}: topic {topic} carries {summary_topics[topic]}, not '
                               f'{JOINT_STATE_TYPE}; {_describe_topics(summary_topics)}')
        factory = DecoderFactory()
        with open(file, 'rb') as handle:
            reader = NonSeekingReader(handle)
            next_report = PROGRESS_STEP
            try:
                for schema, channel, message in reader.iter_messages(log_time_order=False):
                    seen_topics.setdefault(channel.topic, schema.name if schema else '(none)')
                    if channel.topic != topic:
                        continue
                    if schema is None or schema.name != JOINT_STATE_TYPE:
                        raise BagError(f'{file}: topic {topic} carries '
                                       f'{schema.name if schema else "no schema"}, not '
                                       f'{JOINT_STATE_TYPE}')
                    decode = factory.decoder_for(channel.message_encoding, schema)
                    if decode is None:
                        raise BagError(f'{file}: topic {topic} is encoded as '
                                       f'{channel.message_encoding!r} with a '
                                       f'{schema.encoding!r} schema; expected '
                                       f'{MessageEncoding.CDR!r} and {SchemaEncoding.ROS2!r}')
                    msg = decode(message.data)
                    result.messages += 1
                    stamp = (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec))
                    if previous is not None and stamp <= previous and stamp != (0, 0):
                        text = (f'message {result.messages} on {topic} in {file.name} has header '
                                f'stamp {_stamp_text(stamp)}, not after the previous '
                                f'{_stamp_text(previous)}')
                        if not keep_going:
                            result.complete = False
                            result.problem = (
                                f'{text}: the stamps are not monotonic (two runs in one bag, a '
                                'clock reset, or several publishers?); stopped there. Use '
                                '--keep-going to handle them as the detector node does')
                            return _finish(result, progress)
                        if not any(note.startswith('stamps') for note in result.notes):
                            result.notes.append(f'stamps not increasing, handled as the '
                                                f'detector node does; first: {text}')
                    if stamp != (0, 0):
                        previous = stamp
                    for reading in stream.feed(stamp[0], stamp[1], msg.name, msg.position):
                        result.readings.append(checked_reading(
                            reading.released, reading.q, reading.stamp, reading.fit_rms,
                            reading.samples))
                    if progress is not None and handle.tell() >= next_report:
                        next_report = handle.tell() + PROGRESS_STEP
                        progress(min(1.0, (done + handle.tell()) / total))
            except _DAMAGED_FILE_ERRORS as error:
                if isinstance(error, BagError):
                    raise
                # Keep what was found before the damage.
                result.complete = False
                result.problem = (f'{file} is cut short or damaged after '
                                  f'{result.messages} {topic} messages ({type(error).__name__}: '
                                  f'{error}); readings found up to there are kept')
                return _finish(result, progress)
        done += size
    if result.messages == 0:
        raise BagError(f'bag {path} has no {JOINT_STATE_TYPE} messages on {topic}; '
                       f'{_describe_topics(seen_topics)}')
    return _finish(result, progress)


def _finish(result, progress):
    rejected = result.stream.rejected()
    if rejected:
        details = ', '.join(
            f'{kind} {count}' + (f' (first: message {result.stream.first_rejection[kind][0]}'
                                 f'{result.stream.first_rejection[kind][1]})'
                                 if kind in result.stream.first_rejection else '')
            for kind, count in rejected.items())
        result.notes.append(f'dropped as the detector node drops them: {details}')
    if result.stream.ignored_joints:
        result.notes.append(f'ignored joints not configured: {list(result.stream.ignored_joints)}')
    if progress is not None:
        progress(1.0)
    return result


# -- writing --------------------------------------------------------------------------------


class JointStateBagWriter:
    """
    Write JointState messages into a new rosbag2 bag folder (MCAP storage, Jazzy layout).

    Use as a context manager: ``with JointStateBagWriter(folder) as bag: bag.write(...)``;
    the MCAP summary and ``metadata.yaml`` are written on close. The folder must not exist
    (as with ``ros2 bag record``). `joint_names` are the message's names; `topic` the topic;
    `chunk_size` (bytes) of the MCAP chunks (a file cut short keeps its complete chunks).
    """

    def __init__(self, folder, joint_names=DEFAULT_JOINT_NAMES, topic=DEFAULT_TOPIC,
                 frame_id='', chunk_size=CHUNK_SIZE):
        self.folder = Path(folder)
        if self.folder.exists():
            raise BagError(f'{self.folder} already exists: give a new bag folder')
        self.topic = topic if topic.startswith('/') else '/' + topic
        self.joint_names = [str(name) for name in joint_names]
        self.frame_id = frame_id
        self.file = self.folder / f'{self.folder.name}_0.mcap'
        self.count = 0
        self.first_ns = None
        self.last_ns = None
        self.folder.mkdir(parents=True)
        self._handle = open(self.file, 'wb')
        # As the rosbag2 MCAP plugin writes by default: chunked, uncompressed.
        self._writer = Writer(self._handle, chunk_size=chunk_size,
                              compression=CompressionType.NONE)
        self._writer.start(profile='ros2', library='prs3_calibration')
        schema = self._writer.register_schema(JOINT_STATE_TYPE, SchemaEncoding.ROS2,
                                              JOINT_STATE_DEFINITION.encode())
        self._channel = self._writer.register_channel(
            self.topic, MessageEncoding.CDR, schema,
            metadata={'offered_qos_profiles': yaml.safe_dump(OFFERED_QOS, sort_keys=False),
                      'topic_type_hash': JOINT_STATE_TYPE_HASH})
        self._encode = _joint_state_encoder()

    def write(self, stamp_ns, position, velocity=()):
        """Append one message stamped `stamp_ns` (ns since the epoch; also its receive time)."""
        stamp_ns = int(stamp_ns)
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        data = self._encode({
            'header': {'stamp': {'sec': sec, 'nanosec': nanosec}, 'frame_id': self.frame_id},
            'name': self.joint_names, 'position': [float(v) for v in position],
            'velocity': [float(v) for v in velocity], 'effort': []})
        self._writer.add_message(self._channel, log_time=stamp_ns, data=data,
                                 publish_time=stamp_ns, sequence=0)
        self.count += 1
        self.first_ns = stamp_ns if self.first_ns is None else self.first_ns
        self.last_ns = stamp_ns

    def close(self):
        """Finish the MCAP file and write metadata.yaml."""
        if self._handle.closed:
            return
        self._writer.add_metadata('rosbag2', {'ROS_DISTRO': 'jazzy'})
        self._writer.finish()
        self._handle.close()
        start = self.first_ns or 0
        duration = (self.last_ns - self.first_ns) if self.count else 0
        info = {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.count,
            'topics_with_message_count': [{
                'topic_metadata': {
                    'name': self.topic, 'type': JOINT_STATE_TYPE,
                    'serialization_format': 'cdr', 'offered_qos_profiles': OFFERED_QOS,
                    'type_description_hash': JOINT_STATE_TYPE_HASH},
                'message_count': self.count}],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.file.name],
            'files': [{'path': self.file.name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': self.count}],
            'custom_data': None,
            'ros_distro': 'jazzy',
        }
        (self.folder / 'metadata.yaml').write_text(
            yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _joint_state_encoder():
    """Return the CDR encoder of JointState built from its ros2msg definition."""
    # mcap-ros2-support builds its encoders from the definition text (as it decodes).
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(JOINT_STATE_TYPE, JOINT_STATE_DEFINITION)[JOINT_STATE_TYPE]


#: Stamp of a recording's first sample when none is given (2026-01-01T00:00:00Z), ns.
DEFAULT_START_NS = 1_767_225_600_000_000_000


def record_simulated_plan(folder, robot, plan, rate_hz=1000.0, start_ns=DEFAULT_START_NS,
                          joint_names=DEFAULT_JOINT_NAMES, topic=DEFAULT_TOPIC, progress=None,
                          **options):
    """
    Record a simulated plan run's joint-state stream into a new bag folder; return a summary.

    The stream is :func:`~prs3_calibration.simulation.plan_run.simulate_plan`'s (`options`:
    encoder_resolution, encoder_noise_std, seed, physics), stamped as driver_sim stamps it:
    sample n at ``start_ns + round(n * 1e9 / rate_hz)``. `progress(done, total)` is called
    after each release. Returns {'messages', 'releases', 'failed', 'true_peaks', 'file'}: the
    simulated true peaks (m) of the releases that passed their fold, in order.
    """
    from prs3_calibration.simulation.plan_run import simulate_plan

    period_ns = 1e9 / float(rate_hz)
    releases = list(plan)
    sample = 0
    peaks, failed = [], []
    with JointStateBagWriter(folder, joint_names, topic) as bag:
        for segment in simulate_plan(robot, releases, rate_hz=rate_hz, **options):
            for position, velocity in zip(segment.q.tolist(), segment.velocity.tolist()):
                bag.write(start_ns + round(sample * period_ns), position, velocity)
                sample += 1
            if segment.kind == 'release':
                if segment.error or segment.release.true_peak is None:
                    failed.append((segment.index, segment.error or segment.release.reason))
                else:
                    peaks.append(float(segment.release.true_peak))
                if progress is not None:
                    progress(segment.index + 1, len(releases))
    return {'messages': sample, 'releases': len(releases), 'failed': failed,
            'true_peaks': np.array(peaks), 'file': bag.file}
