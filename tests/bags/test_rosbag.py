"""The rosbag2 MCAP writer and reader: round trips through independent readers, errors."""

import json
import struct
import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField
import yaml

from highway_bringup import rosbag
from highway_bringup.record import GRAPH_TOPICS
from highway_bringup.rosbag import (BagError, BagReader, BagWriter, message_definition, msgdefs,
                                    type_description_hash)


def odometry(i):
    m = Odometry()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(i * 200_000_000, 1_000_000_000)
    m.header.frame_id = 'map'
    m.child_frame_id = 'base_link'
    m.pose.pose.position.x = 12.5 * i
    m.pose.pose.position.y = 1.75
    m.twist.twist.linear.x = 30.0 + 0.1 * i
    m.pose.covariance[0] = float(i)
    return m


def cloud(i):
    m = PointCloud2()
    m.header.frame_id = 'map'
    m.fields = [PointField(name='x', offset=0, datatype=PointField.FLOAT64, count=1)]
    m.height, m.width, m.point_step, m.row_step = 1, 2, 8, 16
    m.data = bytes(range(i % 200, i % 200 + 16))
    return m


def status(i):
    return DiagnosticStatus(name='highway_sim/episode', hardware_id='overtake', message='running',
                            values=[KeyValue(key='step', value=str(i))])


def target(i):
    m = PointStamped()
    m.point.x = 100.0 + i
    return m


MAKERS = {'/ego/odometry': ('nav_msgs/msg/Odometry', odometry, Odometry),
          '/traffic/objects': ('sensor_msgs/msg/PointCloud2', cloud, PointCloud2),
          '/sim/episode': ('diagnostic_msgs/msg/DiagnosticStatus', status, DiagnosticStatus),
          '/decision/target': ('geometry_msgs/msg/PointStamped', target, PointStamped)}


def write_bag(path, n=50, compression='zstd', chunk_size_bytes=rosbag.DEFAULT_CHUNK_SIZE_BYTES):
    """A bag of n ticks of four topics; returns the written (topic, log time, bytes) list."""
    written = []
    with BagWriter(path, compression=compression, chunk_size_bytes=chunk_size_bytes) as w:
        for topic, (type_name, _, _) in MAKERS.items():
            w.add_topic(topic.lstrip('/'), type_name)
        for i in range(n):
            for k, (topic, (_, make, _)) in enumerate(MAKERS.items()):
                data = serialize_message(make(i))
                t = 1_000_000_000 + i * 200_000_000 + k
                w.write(topic, data, t)
                written.append((topic, t, data))
    return written


@pytest.mark.parametrize('compression', ['none', 'zstd', 'lz4'])
def test_rosbags_reads_directory_and_bare_mcap(tmp_path, compression):
    from rosbags.highlevel import AnyReader

    bag = tmp_path / 'bag'
    written = write_bag(bag, compression=compression)
    mcap_file = bag / 'bag_0.mcap'
    for path in (bag, mcap_file):
        with AnyReader([path]) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
            assert counts == {t: 50 for t in MAKERS}
            got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
            assert got == written
            for c, t, raw in reader.messages():
                msg = reader.deserialize(raw, c.msgtype)
                if c.topic == '/ego/odometry':
                    i = round(msg.pose.pose.position.x / 12.5)
                    assert msg.twist.twist.linear.x == pytest.approx(30.0 + 0.1 * i, abs=0)
                    assert msg.child_frame_id == 'base_link'
                    assert msg.pose.covariance[0] == i
                if c.topic == '/sim/episode':
                    assert msg.values[0].key == 'step'


def test_mcap_ros2_decoder_reads_the_bag(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / 'bag'
    written = write_bag(bag, n=10)
    with open(bag / 'bag_0.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        decoded = list(reader.iter_decoded_messages())
    assert len(decoded) == len(written)
    for (schema, channel, message, msg), (topic, t, data) in zip(decoded, written):
        assert channel.topic == topic and message.log_time == t
        assert channel.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
        original = deserialize_message(data, MAKERS[topic][2])
        if topic == '/ego/odometry':
            assert msg.pose.pose.position.x == original.pose.pose.position.x
            assert msg.header.frame_id == 'map'
        elif topic == '/traffic/objects':
            assert bytes(msg.data) == bytes(original.data)
            assert msg.fields[0].name == 'x'
        elif topic == '/decision/target':
            assert msg.point.x == original.point.x


def test_metadata_yaml_counts_qos_and_channel_metadata(tmp_path):
    from mcap.reader import make_reader

    bag = tmp_path / 'bag'
    write_bag(bag, n=7)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['bag_0.mcap']
    assert info['message_count'] == 28 and info['files'][0]['message_count'] == 28
    assert info['starting_time']['nanoseconds_since_epoch'] == 1_000_000_000
    assert info['duration']['nanoseconds'] == 6 * 200_000_000 + 3
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {n: t['message_count'] for n, t in topics.items()} == {t: 7 for t in MAKERS}
    odom = topics['/ego/odometry']['topic_metadata']
    assert odom['type'] == 'nav_msgs/msg/Odometry' and odom['serialization_format'] == 'cdr'
    assert odom['type_description_hash'].startswith('RIHS01_')
    qos = odom['offered_qos_profiles']
    assert qos[0]['reliability'] == 'reliable' and qos[0]['history'] == 'keep_last'
    assert qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    with open(bag / 'bag_0.mcap', 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 28
        assert summary.chunk_indexes and all(c.compression == 'zstd'
                                             for c in summary.chunk_indexes)
        channel = next(c for c in summary.channels.values() if c.topic == '/ego/odometry')
        assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == qos
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert yaml.safe_load(meta['rosbag2']['serialized_metadata'])['message_count'] == 28


def test_schema_is_the_typestore_definition_with_each_dependency_once():
    from rosbags.typesys import Stores, get_typestore

    text = message_definition('nav_msgs/msg/Odometry')
    store = get_typestore(Stores.ROS2_JAZZY)
    assert text == store.generate_msgdef('nav_msgs/msg/Odometry', ros_version=2)[0]
    parts = text.split('=' * 80 + '\n')
    assert 'geometry_msgs/PoseWithCovariance pose' in parts[0]
    names = [p.splitlines()[0] for p in parts[1:]]
    assert sorted(names) == sorted(f'MSG: {dep}' for dep in (
        'std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/PoseWithCovariance',
        'geometry_msgs/Pose', 'geometry_msgs/Point', 'geometry_msgs/Quaternion',
        'geometry_msgs/TwistWithCovariance', 'geometry_msgs/Twist', 'geometry_msgs/Vector3'))
    with pytest.raises(BagError, match='no .msg definition'):
        message_definition('nav_msgs/msg/NoSuchType')


@pytest.mark.parametrize('type_name', sorted(set(GRAPH_TOPICS.values())))
def test_schemas_and_hashes_of_the_graph_types(type_name):
    """What readers need: mcap_ros2 decodes rclpy's bytes with the schema, rosbags parses it
    to the hash of metadata.yaml, and that hash is the one rosidl installed."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from highway_bringup.ros_tool import message_class

    text = message_definition(type_name)
    schema = Schema(id=1, name=type_name, encoding='ros2msg', data=text.encode())
    decoder = DecoderFactory().decoder_for('cdr', schema)
    msg = message_class(type_name)()
    assert decoder(serialize_message(msg)) is not None
    types = {}
    for k, part in enumerate(text.split('=' * 80 + '\n')):
        name = type_name if k == 0 else part.splitlines()[0][len('MSG: '):]
        types.update(get_types_from_msg(part if k == 0 else part.split('\n', 1)[1], name))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    assert store.hash_rihs01(type_name) == type_description_hash(type_name) \
        == msgdefs.installed_hash(type_name) != ''


@pytest.fixture
def interface_prefix(tmp_path, monkeypatch):
    """An install prefix with .msg files of its own, first on AMENT_PREFIX_PATH."""
    def add(type_name, text, type_hash=None):
        pkg, _, name = type_name.split('/')
        folder = tmp_path / 'prefix' / 'share' / pkg / 'msg'
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f'{name}.msg').write_text(text)
        if type_hash:
            (folder / f'{name}.json').write_text(json.dumps(
                {'type_hashes': [{'type_name': type_name, 'hash_string': type_hash}]}))

    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path / 'prefix'))
    msgdefs._installed_store.cache_clear()
    yield add
    msgdefs._installed_store.cache_clear()


def test_a_type_outside_the_typestore_comes_from_its_msg_files(tmp_path, interface_prefix):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    interface_prefix('highway_test_msgs/msg/Pair', 'std_msgs/Header header  # the stamp\n'
                     'Point first\ngeometry_msgs/Point[2] ends\nuint8 KIND=3\n')
    interface_prefix('highway_test_msgs/msg/Point', 'float64 x\nfloat64 y 1.5\n')
    text = message_definition('highway_test_msgs/msg/Pair')
    assert text.startswith('uint8 KIND=3\nstd_msgs/Header header\nhighway_test_msgs/Point first\n')
    assert 'MSG: highway_test_msgs/Point\nfloat64 x\nfloat64 y\n' in text
    assert type_description_hash('highway_test_msgs/msg/Pair').startswith('RIHS01_')
    data = (b'\x00\x01\x00\x00' + bytes(8) + b'\x04\x00\x00\x00map\x00' + bytes(range(16))
            + bytes(48))
    with BagWriter(tmp_path / 'bag', compression='none') as w:
        w.add_topic('pairs', 'highway_test_msgs/msg/Pair')
        w.write('pairs', data, 5)
    with AnyReader([tmp_path / 'bag']) as reader:
        (c, _, raw), = reader.messages()
        assert reader.deserialize(raw, c.msgtype).header.frame_id == 'map'
    with open(tmp_path / 'bag' / 'bag_0.mcap', 'rb') as f:
        (*_, msg), = make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
    assert (msg.first.x, len(msg.ends)) == (struct.unpack('<d', bytes(range(8)))[0], 2)


def test_an_installed_definition_that_is_not_the_typestores_wins(interface_prefix):
    interface_prefix('std_msgs/msg/String', 'string data\nint32 extra\n', 'RIHS01_' + 64 * 'a')
    assert message_definition('std_msgs/msg/String') == 'string data\nint32 extra\n'
    assert type_description_hash('std_msgs/msg/String') == 'RIHS01_' + 64 * 'a'


def test_reader_iterates_and_decodes(tmp_path):
    bag = tmp_path / 'bag'
    written = write_bag(bag, n=20, compression='lz4', chunk_size_bytes=2048)
    reader = BagReader(bag)
    assert reader.message_count == 80 and reader.chunk_count > 1
    assert reader.compression == ['lz4']
    assert reader.duration_ns == 19 * 200_000_000 + 3
    got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
    assert got == written
    odoms = [msg for m, msg in reader.read(['ego/odometry'])]
    assert [o.pose.pose.position.x for o in odoms] == [12.5 * i for i in range(20)]
    with pytest.raises(BagError, match='unknown topic /nope'):
        list(reader.messages(['/nope']))


def test_truncated_file_error_and_recovery(tmp_path):
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    bag = tmp_path / 'bag'
    written = write_bag(bag, n=60, compression='zstd', chunk_size_bytes=4096)
    path = bag / 'bag_0.mcap'
    with open(path, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 4
    data = path.read_bytes()
    for k in (0, 2, len(chunks) - 1):
        cut = chunks[k].chunk_start_offset + chunks[k].chunk_length // 2
        path.write_bytes(data[:cut])
        with pytest.raises(BagError, match='truncated MCAP file') as err:
            BagReader(bag)
        assert '\n' not in str(err.value)
        recovered = BagReader(bag, recover=True)
        assert recovered.recovered
        # Every message of the chunks before the cut, none of the cut chunk.
        complete_end = chunks[k - 1].message_end_time if k else -1
        expected = [(t, lt, d) for t, lt, d in written if lt <= complete_end]
        assert [(m.topic, m.log_time_ns, m.data) for m in recovered.messages()] == expected
        assert recovered.message_count == len(expected)
        with pytest.raises(Exception):
            with AnyReader([bag]) as reader:
                list(reader.messages())
    path.write_bytes(data)
    assert BagReader(bag).message_count == len(written)


def test_corrupt_chunk_is_an_error_while_reading(tmp_path):
    from mcap.reader import make_reader

    bag = tmp_path / 'bag'
    write_bag(bag, n=60, compression='none', chunk_size_bytes=4096)
    path = bag / 'bag_0.mcap'
    with open(path, 'rb') as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(path.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle:middle + 16] = bytes(16 - i for i in range(16))
    path.write_bytes(bytes(data))
    reader = BagReader(bag)          # the summary is intact
    with pytest.raises(BagError, match='corrupt chunk') as err:
        list(reader.messages())
    assert '\n' not in str(err.value)


@pytest.mark.parametrize('content, match', [
    (None, 'no such bag'), (b'', 'empty file'), (b'not an mcap file at all' * 10,
                                                   'not an MCAP file'),
])
def test_missing_empty_and_garbage_files(tmp_path, content, match):
    path = tmp_path / 'x.mcap'
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(BagError, match=match):
        BagReader(path)


def test_foreign_bags(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / 'json.mcap'
    with open(path, 'wb') as f:
        w = Writer(f)
        w.start(profile='', library='test')
        schema = w.register_schema('T', 'jsonschema', b'{}')
        channel = w.register_channel('/a', 'json', schema)
        w.add_message(channel, log_time=1, data=b'{}', publish_time=1)
        w.finish()
    with pytest.raises(BagError, match='foreign bag: MCAP profile'):
        BagReader(path)
    sqlite_bag = tmp_path / 'sq'
    sqlite_bag.mkdir()
    (sqlite_bag / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
        'version': 5, 'storage_identifier': 'sqlite3', 'relative_file_paths': ['sq_0.db3']}}))
    with pytest.raises(BagError, match="storage 'sqlite3' is not supported"):
        BagReader(sqlite_bag)
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError, match='not a bag'):
        BagReader(tmp_path / 'empty_dir')


def test_writer_refuses_an_existing_bag_and_a_type_change(tmp_path):
    bag = tmp_path / 'bag'
    write_bag(bag, n=1)
    with pytest.raises(BagError, match='already exists'):
        BagWriter(bag)
    with BagWriter(tmp_path / 'b2', compression='none') as w:
        w.add_topic('a', 'nav_msgs/msg/Odometry')
        with pytest.raises(BagError, match='already recorded as nav_msgs/msg/Odometry'):
            w.add_topic('/a', 'nav_msgs/msg/Path')
        with pytest.raises(BagError, match='was not added'):
            w.write('/b', b'', 0)
    with pytest.raises(BagError, match='unknown compression'):
        BagWriter(tmp_path / 'b3', compression='gzip')


def test_reindex_turns_a_cut_bag_into_a_complete_one(tmp_path):
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    bag = tmp_path / 'bag'
    written = write_bag(bag, n=40, chunk_size_bytes=2048)
    path = bag / 'bag_0.mcap'
    with open(path, 'rb') as f:
        last = make_reader(f).get_summary().chunk_indexes[-1]
    path.write_bytes(path.read_bytes()[:last.chunk_start_offset + last.chunk_length // 2])
    (bag / 'metadata.yaml').unlink()
    result = subprocess.run([sys.executable, '-m', 'highway_bringup.bag_tools', 'reindex',
                             str(bag), '-o', str(tmp_path / 'fixed')],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    fixed = BagReader(tmp_path / 'fixed')
    got = [(m.topic, m.log_time_ns, m.data) for m in fixed.messages()]
    assert 0 < len(got) < len(written) and got == written[:len(got)]
    with AnyReader([tmp_path / 'fixed']) as reader:
        assert sum(c.msgcount for c in reader.connections) == len(got)
