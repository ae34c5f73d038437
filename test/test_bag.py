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
Test recorded runs: rosbag2 MCAP bags written and read back, detection as the node does it.

One simulated plan run (four releases) is recorded once per module; the tests read real bag
files. The node comparison runs the detector node's own callback in-process on the messages
deserialised by rclpy, so the CDR written here is checked against ROS's own.
"""

import json
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer
import numpy as np
from prs3_calibration.apps.cli import main
from prs3_calibration.detection.stream import detector_settings_from_yaml, JointStateStream
from prs3_calibration.service.bag import (
    BagError, detect_bag, JOINT_STATE_DEFINITION, JOINT_STATE_TYPE, JOINT_STATE_TYPE_HASH,
    JointStateBagWriter, record_simulated_plan)
from prs3_calibration.service.dataset import load_readings
from prs3_calibration.simulation.plan_run import simulate_plan
import pytest
from synthetic_readings import true_robot
import yaml

CONFIG = Path(__file__).resolve().parents[1] / 'config'
PLAN = [(0, (0.25, 0.27)), (1, (0.23, 0.28)), (2, (0.27, 0.24)), (0, (0.29, 0.29))]
OPTIONS = {'encoder_resolution': 1e-7, 'encoder_noise_std': 1e-6, 'seed': 7}
START_NS = 1_767_225_600_123_456_789
RATE_HZ = 1000.0


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """Return (bag folder, record summary) of PLAN on the simulated robot."""
    folder = tmp_path_factory.mktemp('bags') / 'run'
    summary = record_simulated_plan(folder, true_robot(), PLAN, rate_hz=RATE_HZ,
                                    start_ns=START_NS, **OPTIONS)
    assert not summary['failed']
    return folder, summary


@pytest.fixture(scope='module')
def settings():
    """Return the detector node's (joint names, settings) from config/detector.yaml."""
    return detector_settings_from_yaml(CONFIG / 'detector.yaml')


def bag_messages(folder):
    """Return [(log_time, raw CDR bytes)] of the bag's MCAP file, in file order."""
    with open(folder / f'{folder.name}_0.mcap', 'rb') as stream:
        return [(message.log_time, message.data)
                for _, _, message in make_reader(stream).iter_messages(log_time_order=False)]


def test_bag_layout_is_rosbag2_jazzy_mcap(recorded):
    folder, summary = recorded
    info = yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['relative_file_paths'] == ['run_0.mcap']
    assert info['message_count'] == summary['messages'] > 0
    topic, = info['topics_with_message_count']
    assert topic['message_count'] == summary['messages']
    assert topic['topic_metadata']['name'] == '/joint_states'
    assert topic['topic_metadata']['type'] == JOINT_STATE_TYPE
    assert topic['topic_metadata']['serialization_format'] == 'cdr'
    assert topic['topic_metadata']['type_description_hash'] == JOINT_STATE_TYPE_HASH
    assert topic['topic_metadata']['offered_qos_profiles'][0]['reliability'] == 'reliable'
    assert info['starting_time']['nanoseconds_since_epoch'] == START_NS
    with open(folder / 'run_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        mcap_summary = reader.get_summary()
        schema, = mcap_summary.schemas.values()
        channel, = mcap_summary.channels.values()
        metadata = {record.name: record.metadata for record in reader.iter_metadata()}
    assert (schema.name, schema.encoding) == (JOINT_STATE_TYPE, 'ros2msg')
    assert channel.message_encoding == 'cdr' and channel.topic == '/joint_states'
    assert channel.metadata['topic_type_hash'] == JOINT_STATE_TYPE_HASH
    assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == \
        topic['topic_metadata']['offered_qos_profiles']
    assert metadata['rosbag2'] == {'ROS_DISTRO': 'jazzy'}
    assert mcap_summary.statistics.message_count == summary['messages']


def _definition_lines(text):
    return [line.split('#')[0].strip() for line in text.splitlines()
            if line.split('#')[0].strip()]


def test_embedded_definition_and_hash_are_the_installed_ros_ones():
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory('sensor_msgs')).parent
    expected = []
    for package, name in (('sensor_msgs', 'JointState'), ('std_msgs', 'Header'),
                          ('builtin_interfaces', 'Time')):
        if expected:
            expected += ['=' * 80, f'MSG: {package}/{name}']
        expected += _definition_lines((share / package / 'msg' / f'{name}.msg').read_text())
    assert _definition_lines(JOINT_STATE_DEFINITION) == expected
    hashes = json.loads((share / 'sensor_msgs' / 'msg' / 'JointState.json').read_text())
    assert {'type_name': JOINT_STATE_TYPE, 'hash_string': JOINT_STATE_TYPE_HASH} in \
        hashes['type_hashes']


def test_messages_deserialise_with_rclpy_as_driver_sim_stamps_them(recorded):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    folder, summary = recorded
    stream = np.concatenate([segment.q for segment in simulate_plan(
        true_robot(), PLAN, rate_hz=RATE_HZ, **OPTIONS)])
    messages = bag_messages(folder)
    assert len(messages) == len(stream) == summary['messages']
    for n in (0, 1, len(messages) // 2, len(messages) - 1):
        log_time, data = messages[n]
        msg = deserialize_message(data, JointState)
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert stamp_ns == log_time == START_NS + round(n * 1e9 / RATE_HZ)
        assert list(msg.name) == ['joint_0', 'joint_1', 'joint_2']
        assert list(msg.position) == stream[n].tolist()     # float64: bit for bit


class _Capture:
    """Stand-in for the node's SingularReading publisher: keeps what it is given."""

    topic_name = '/singular_readings'

    def __init__(self):
        self.messages = []

    def publish(self, msg):
        self.messages.append(msg)


def test_bag_readings_equal_the_detector_node_readings_of_the_same_stream(
        recorded, settings, ros_domain_id):
    import rclpy
    from rclpy.context import Context
    from rclpy.serialization import deserialize_message
    from prs3_calibration.ros.detector import DetectorNode
    from sensor_msgs.msg import JointState

    folder, summary = recorded
    result = detect_bag(folder, '/joint_states', *settings)
    assert result.complete and not result.notes, (result.problem, result.notes)
    assert len(result.readings) == len(PLAN)
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        node = DetectorNode(context=context)      # the node's default parameters
        capture = node._publisher = _Capture()
        for _, data in bag_messages(folder):
            node._on_joint_state(deserialize_message(data, JointState))
        node.destroy_node()
    finally:
        context.try_shutdown()
    assert len(capture.messages) == len(result.readings)
    for msg, reading in zip(capture.messages, result.readings):
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == reading.stamp
        assert msg.released_joint == reading.released
        assert tuple(msg.position) == reading.q
        assert (msg.fit_rms, msg.samples_used) == (reading.fit_rms, reading.samples_used)
    # And the readings are the simulated releases' peaks (1 um noise: within 3 um).
    peaks = np.array([reading.q[reading.released] for reading in result.readings])
    np.testing.assert_allclose(peaks, summary['true_peaks'], rtol=0, atol=3e-6)


def test_node_parameter_file_gives_the_node_defaults(settings):
    from prs3_calibration.ros.detector import DEFAULT_JOINT_NAMES, DETECTOR_PARAMETERS

    joint_names, values = settings
    assert list(joint_names) == DEFAULT_JOINT_NAMES
    assert values == {name: default for name, (default, _, _) in DETECTOR_PARAMETERS.items()}


@pytest.mark.parametrize('text, message', [
    ('/**/detector:\n  ros__parameters:\n    fit_dorp: 1.0e-4\n',
     "unknown detector parameter 'fit_dorp'"),
    ('/**/detector:\n  ros__parameters:\n    fit_degree: four\n', 'fit_degree must be a number'),
    ('/**/detector:\n  ros__parameters:\n    fit_degree: 7\n', 'fit_degree'),
    ('/**/detector:\n  ros__parameters:\n    joint_names: [a, a, b]\n', 'must be distinct'),
    ('detector: {}\n', 'expected one node entry with ros__parameters'),
])
def test_bad_detector_parameter_files_are_named(tmp_path, text, message):
    path = tmp_path / 'detector.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        detector_settings_from_yaml(path)


def test_single_mcap_file_and_other_joint_order_with_extra_joints(tmp_path, recorded, settings):
    """A bag as another driver records it: joints in another order, an extra joint."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    folder, _ = recorded
    order = ['gripper', 'joint_2', 'joint_0', 'joint_1']
    with JointStateBagWriter(tmp_path / 'other', order) as bag:
        for log_time, data in bag_messages(folder):
            msg = deserialize_message(data, JointState)
            q = list(msg.position)
            bag.write(log_time, [0.5, q[2], q[0], q[1]])
    expected = detect_bag(folder, '/joint_states', *settings).readings
    result = detect_bag(tmp_path / 'other' / 'other_0.mcap', 'joint_states', *settings)
    assert [r.key for r in result.readings] == [r.key for r in expected]
    assert result.notes == ["ignored joints not configured: ['gripper']"]


def write_bag(folder, samples, stamps_ns, **options):
    """Write positions `samples` (N, 3) stamped `stamps_ns` into a new bag; return it."""
    with JointStateBagWriter(folder, **options) as bag:
        for stamp, position in zip(stamps_ns, samples):
            bag.write(stamp, position)
    return folder


def plan_stream():
    """Return (stamps ns (N,), positions (N, 3)) of PLAN as recorded."""
    segments = simulate_plan(true_robot(), PLAN, rate_hz=RATE_HZ, **OPTIONS)
    q = np.concatenate([segment.q for segment in segments])
    return START_NS + np.round(np.arange(len(q)) * 1e9 / RATE_HZ).astype(np.int64), q


def test_stamps_going_back_stop_the_run_keeping_the_readings_before(
        tmp_path, settings, recorded):
    stamps, q = plan_stream()
    full = detect_bag(recorded[0], '/joint_states', *settings).readings
    # A clock reset half way through: the second half restamped from the first sample on.
    cut = len(q) // 2
    restamped = np.concatenate([stamps[:cut], stamps[:len(q) - cut] - 1_000_000])
    folder = write_bag(tmp_path / 'reset', q, restamped)
    result = detect_bag(folder, '/joint_states', *settings)
    assert not result.complete
    assert 'not monotonic' in result.problem and f'message {cut + 1} ' in result.problem
    before = [r for r in full if r.stamp[0] * 10 ** 9 + r.stamp[1] < stamps[cut]]
    assert 0 < len(before) < len(full)
    assert [r.key for r in result.readings] == [r.key for r in before]
    # Going on as the node does: the same readings as the node's stream fed directly (the
    # detector starts a new stream at the jump back, so the second half is detected again).
    going = detect_bag(folder, '/joint_states', *settings, keep_going=True)
    stream = JointStateStream(settings[0], **settings[1])
    direct = [reading for stamp, position in zip(restamped.tolist(), q.tolist())
              for reading in stream.feed(*divmod(stamp, 1_000_000_000), settings[0], position)]
    assert going.complete and len(going.readings) > len(before)
    assert [r.key for r in going.readings] == [(d.stamp, d.released, d.q) for d in direct]
    assert any('stamps not increasing' in note for note in going.notes)


def test_a_cut_short_file_keeps_the_readings_found_before_the_cut(tmp_path, recorded,
                                                                  settings):
    full = detect_bag(recorded[0], '/joint_states', *settings).readings
    # Small chunks (16 KiB, ~100 ms of messages): the cut loses only the chunk it falls in.
    stamps, q = plan_stream()
    folder = write_bag(tmp_path / 'chunked', q, stamps, chunk_size=16384)
    data = (folder / 'chunked_0.mcap').read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) // 2])
    result = detect_bag(cut, '/joint_states', *settings)
    assert not result.complete
    assert 'cut short or damaged' in result.problem and str(cut) in result.problem
    assert 0 < len(result.readings) < len(full)
    assert [r.key for r in result.readings] == [r.key for r in full[:len(result.readings)]]


def test_a_bag_without_the_topic_names_the_topics_it_has(tmp_path, recorded, settings):
    folder, _ = recorded
    with pytest.raises(BagError, match=r'no sensor_msgs/msg/JointState messages on /robot/js; '
                                       r'its topics: /joint_states \(sensor_msgs/msg/JointState'):
        detect_bag(folder, '/robot/js', *settings)


def test_a_topic_of_another_type_is_refused(tmp_path, settings):
    path = tmp_path / 'strings.mcap'
    with open(path, 'wb') as stream:
        writer = Writer(stream)
        writer.start(profile='ros2', library='test')
        schema = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data\n')
        channel = writer.register_channel('/joint_states', 'cdr', schema)
        writer.add_message(channel, log_time=1, publish_time=1,
                           data=b'\x00\x01\x00\x00\x03\x00\x00\x00hi\x00')
        writer.finish()
    with pytest.raises(BagError, match='topic /joint_states carries std_msgs/msg/String, not '
                                       'sensor_msgs/msg/JointState'):
        detect_bag(path, '/joint_states', *settings)


def test_missing_bag_and_listed_but_missing_files_are_named(tmp_path, recorded, settings):
    with pytest.raises(BagError, match='does not exist'):
        detect_bag(tmp_path / 'nowhere', '/joint_states', *settings)
    folder = tmp_path / 'broken'
    folder.mkdir()
    (folder / 'metadata.yaml').write_text((recorded[0] / 'metadata.yaml').read_text())
    with pytest.raises(BagError, match='files listed in metadata.yaml are missing'):
        detect_bag(folder, '/joint_states', *settings)


def test_stream_counts_messages_the_node_drops():
    stream = JointStateStream()
    assert stream.feed(0, 0, ['joint_0', 'joint_1', 'joint_2'], [0.2, 0.2, 0.2]) == []
    assert stream.feed(1, 0, ['joint_0', 'joint_1'], [0.2, 0.2]) == []
    assert stream.feed(1, 1, ['joint_0', 'joint_0', 'joint_2'], [0.2, 0.2, 0.2]) == []
    assert stream.feed(1, 2, ['joint_0', 'joint_1', 'joint_2'], [0.2, 0.2]) == []
    assert stream.rejected() == {'missing_stamp': 1, 'missing_joint': 1,
                                 'duplicate_joint_name': 1, 'name_position_mismatch': 1}


def test_cli_detect_writes_the_dataset_that_solve_reads(tmp_path, recorded, capsys):
    folder, _ = recorded
    out = tmp_path / 'readings.jsonl'
    assert main(['detect', str(folder), '--out', str(out), '--quiet']) == 0
    assert len(load_readings(out)) == len(PLAN)
    assert f'wrote {len(PLAN)} readings' in capsys.readouterr().out
    assert main(['detect', str(folder), '--out', str(out), '--quiet']) == 1
    assert 'exists: remove it or give --append' in capsys.readouterr().err
