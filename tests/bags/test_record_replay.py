"""highway-record and highway-replay over real DDS, every party in its own process."""

import json
import signal
import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry, Path
import pytest
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2

from highway_bringup.rosbag import BagError, BagReader

TYPES = {'/clock': Clock, '/ego/odometry': Odometry, '/traffic/objects': PointCloud2,
         '/planning/trajectory': Path, '/control/command': AccelStamped,
         '/sim/episode': DiagnosticStatus}
COUNT = 25


def start(procs, cmd, env):
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    procs.append(proc)
    return proc


def record_and_publish(kit, tmp_path, procs, env, extra=()):
    """Start the recorder and the publisher; return (bag, recorder, published list)."""
    bag = tmp_path / 'rec'
    recorder = start(procs, [*kit.record, '-o', str(bag), *extra], env)
    kit.wait_line(recorder, 'recording to', 30)
    sent = tmp_path / 'sent.json'
    publisher = start(procs, [sys.executable, str(kit.here / 'scripts' / 'publisher.py'),
                              str(COUNT), str(sent)], env)
    out, _ = publisher.communicate(timeout=60)
    assert publisher.returncode == 0, out
    return bag, recorder, [(t, bytes.fromhex(h)) for t, h in json.loads(sent.read_text())]


def by_topic(pairs):
    """Dict topic -> decoded messages in order (the DDS payload may carry CDR end padding)."""
    out = {}
    for topic, data in pairs:
        out.setdefault(topic, []).append(deserialize_message(bytes(data), TYPES[topic]))
    return out


def test_sigint_gives_a_valid_bag_equal_to_what_was_published(kit, tmp_path, procs, ros_env):
    from rosbags.highlevel import AnyReader

    bag, recorder, sent = record_and_publish(kit, tmp_path, procs, ros_env)
    recorder.send_signal(signal.SIGINT)
    out, _ = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, out
    assert f'{len(sent)} messages on {len(TYPES)} topics' in out
    reader = BagReader(bag)
    assert {t: i.count for t, i in reader.topics.items()} == {t: COUNT for t in TYPES}
    recorded = [(m.topic, m.data) for m in reader.messages()]
    assert by_topic(recorded) == by_topic(sent)
    qos = reader.topics['/ego/odometry'].offered_qos_profiles
    assert qos and qos[0]['reliability'] == 'reliable' and qos[0]['durability'] == 'volatile'
    for path in (bag, bag / 'rec_0.mcap'):
        with AnyReader([path]) as any_reader:
            assert {c.topic: c.msgcount for c in any_reader.connections} == \
                {t: COUNT for t in TYPES}
            for c, _, raw in any_reader.messages():
                msg = any_reader.deserialize(raw, c.msgtype)
                if c.topic == '/ego/odometry':
                    ref = deserialize_message(bytes(raw), Odometry)
                    assert msg.pose.pose.position.x == ref.pose.pose.position.x
                    assert list(msg.pose.covariance) == list(ref.pose.covariance)
    # mcap_ros2's decoder (through the project's reader) against rclpy's own decoding.
    for message, msg in reader.read():
        ref = deserialize_message(message.data, TYPES[message.topic])
        if message.topic == '/traffic/objects':
            assert bytes(msg.data) == bytes(ref.data) and msg.width == ref.width
            assert [f.name for f in msg.fields] == [f.name for f in ref.fields]
        elif message.topic == '/planning/trajectory':
            assert [p.pose.position.x for p in msg.poses] == \
                [p.pose.position.x for p in ref.poses]
        elif message.topic == '/control/command':
            assert msg.accel.linear.x == ref.accel.linear.x
        elif message.topic == '/sim/episode':
            assert [(v.key, v.value) for v in msg.values] == \
                [(v.key, v.value) for v in ref.values]
        elif message.topic == '/clock':
            assert (msg.clock.sec, msg.clock.nanosec) == (ref.clock.sec, ref.clock.nanosec)


def test_sigkill_leaves_the_flushed_chunks_readable(kit, tmp_path, procs, ros_env):
    bag, recorder, sent = record_and_publish(kit, tmp_path, procs, ros_env,
                                             extra=('--flush-interval', '0.2'))

    def flushed():
        try:
            return BagReader(bag, recover=True).message_count == len(sent)
        except BagError:
            return False

    kit.wait_for(flushed, 20, 'the recorder to flush every message to the file')
    recorder.kill()
    recorder.wait(timeout=10)
    assert recorder.returncode == -signal.SIGKILL
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(BagError, match='unfinished bag'):
        BagReader(bag)
    result = subprocess.run([*kit.bag, 'info', str(bag)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2 and 'unfinished bag' in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not result.stdout
    recovered = BagReader(bag, recover=True)
    assert by_topic((m.topic, m.data) for m in recovered.messages()) == by_topic(sent)
    result = subprocess.run([*kit.bag, 'reindex', str(bag), '-o', str(tmp_path / 'fixed')],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert BagReader(tmp_path / 'fixed').message_count == len(sent)


def test_replay_delivers_the_same_messages_in_the_same_order(kit, tmp_path, procs, ros_env):
    bag = tmp_path / 'run'
    kit.simulate_run(bag, scenario='overtake', episodes=1, max_ticks=30)
    topics = {'/ego/odometry': 'nav_msgs/msg/Odometry',
              '/traffic/objects': 'sensor_msgs/msg/PointCloud2',
              '/sim/episode': 'diagnostic_msgs/msg/DiagnosticStatus',
              '/clock': 'rosgraph_msgs/msg/Clock'}
    reader = BagReader(bag)
    expected = [(m.topic, m.data, m.log_time_ns) for m in reader.messages(list(topics))]
    got_file = tmp_path / 'got.json'
    subscriber = start(procs, [sys.executable, str(kit.here / 'scripts' / 'subscriber.py'),
                               str(got_file), str(len(expected)),
                               *(f'{t}={ty}' for t, ty in topics.items())], ros_env)
    kit.wait_line(subscriber, 'ready', 30)
    rate = 10.0
    player = subprocess.run([*kit.replay, str(bag), '--rate', str(rate), '--topics',
                             'ego/odometry', 'traffic/objects', 'sim/episode',
                             '--wait-for-subscribers', '--wait-for-all-acked', '10'],
                            env=ros_env, capture_output=True, text=True, timeout=120)
    assert player.returncode == 0, player.stderr
    assert f'published {len(expected)} messages' in player.stderr   # /clock played too
    # What the subscriber received is the outcome; its DDS shutdown may be slow under load.
    kit.wait_for(got_file.exists, 60, 'the subscriber to write what it received')
    try:
        subscriber.wait(timeout=20)
    except subprocess.TimeoutExpired:
        subscriber.kill()
        subscriber.wait()
    got = json.loads(got_file.read_text())
    got.sort(key=lambda g: g[2])                   # publication order (source time stamps)
    assert [t for t, _, _ in got] == [t for t, _, _ in expected]
    assert [deserialize_message(bytes.fromhex(h), TYPES[t]) for t, h, _ in got] == \
        [deserialize_message(d, TYPES[t]) for t, d, _ in expected]
    # Timing, loosely: the span of the source stamps is the recorded span over the rate.
    recorded_s = (expected[-1][2] - expected[0][2]) * 1e-9 / rate
    played_s = (got[-1][2] - got[0][2]) * 1e-9
    assert recorded_s * 0.8 < played_s < recorded_s * 1.5 + 0.3


def test_replay_errors_are_one_line(kit, tmp_path, ros_env):
    bag = tmp_path / 'run'
    kit.simulate_run(bag, scenario='overtake', episodes=1, max_ticks=3)
    for args, text in (([str(tmp_path / 'missing')], 'no such bag'),
                       ([str(bag), '--topics', 'no/such'], 'unknown topic /no/such'),
                       ([str(bag), '--rate', '0'], 'positive number'),
                       ([str(bag), '--wait-for-subscribers', '--wait-timeout', '0.3'],
                        'no subscriber after 0.3 s')):
        result = subprocess.run([*kit.replay, *args], env=ros_env, capture_output=True,
                                text=True, timeout=60)
        assert result.returncode == 2, (args, result.stderr)
        assert text in result.stderr and len(result.stderr.strip().splitlines()) == 1


HUNG_TEARDOWN = """
import sys, time
from highway_bringup.ros_tool import ToolNode
from highway_bringup.rosbag import BagError
with ToolNode('tool', 'hung_tool', teardown_grace_s=1.0) as tool:
    tool.node.destroy_node = lambda: time.sleep(300)   # a deletion that never returns
    print('work done', flush=True)
    if sys.argv[1] == 'error':
        raise BagError('a bad bag')
sys.exit(tool.status)
"""


@pytest.mark.parametrize('how, status', [('ok', 0), ('error', 2)])
def test_a_hung_dds_teardown_ends_the_tool_with_its_status(ros_env, how, status):
    # Once its work is done a tool whose DDS teardown hangs exits after its grace, with the
    # status it had and one line saying so (after the error line, where there is one).
    result = subprocess.run([sys.executable, '-c', HUNG_TEARDOWN, how], env=ros_env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == status and result.stdout == 'work done\n'
    lines = result.stderr.strip().splitlines()
    assert lines[-1] == 'tool: the DDS teardown took more than 1 s; exiting without it'
    assert lines[:-1] == ([] if how == 'ok' else ['tool: a bad bag'])


def test_skip_repeats_compares_messages_not_their_padding(tmp_path):
    """Two copies of one message whose CDR alignment padding differs (rmw leaves padding
    unset, as seen in a repeated lockstep tick) are one message; a different one is kept."""
    import rclpy
    from rclpy.serialization import serialize_message

    from highway_bringup.record import Recorder
    from highway_bringup.rosbag import BagWriter
    from highway_ros.traffic import episode_msg
    from highway_common.world import EpisodeStatus

    def episode(step):
        return serialize_message(episode_msg(200_000_000 * step, 'oncoming',
                                             {'step': step, 'path_end_y_m': 5.25},
                                             EpisodeStatus.RUNNING))

    first = episode(3)
    at = first.index(b'5.25\x00') + 5                # the padding after the string '5.25'
    assert len(first) > at and (at + 1) % 4            # some bytes of padding follow it
    second = first[:at] + b'\x99' + first[at + 1:]
    assert second != first
    assert deserialize_message(second, DiagnosticStatus) == \
        deserialize_message(first, DiagnosticStatus)
    rclpy.init()
    try:
        node = rclpy.create_node('skip_repeats_test')
        with BagWriter(tmp_path / 'bag') as writer:
            recorder = Recorder(node, writer, topics=['sim/episode'], skip_repeats=True)
            for data in (first, second, episode(4)):
                recorder.on_message('/sim/episode', data, None)
        node.destroy_node()
    finally:
        rclpy.shutdown()
    assert recorder.repeats == 1
    steps = [dict((kv.key, kv.value) for kv in deserialize_message(m.data, DiagnosticStatus)
                  .values)['step'] for m in BagReader(tmp_path / 'bag').messages()]
    assert steps == ['3', '4']
