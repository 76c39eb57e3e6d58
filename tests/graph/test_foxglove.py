"""The Foxglove view: a real lockstep graph served over the Foxglove WebSocket protocol.

A client speaking the Foxglove WebSocket protocol (the ``websockets`` library) connects to the
``foxglove_view`` that ``highway-run --foxglove PORT`` starts, subscribes to the channels the
layout (bringup/config/foxglove_layout.json) shows, and decodes what arrives the way Foxglove
does: the scene with the protobuf schema the server advertised, the graph's messages with
their advertised ``ros2msg`` schemas (mcap_ros2's CDR decoder, not rclpy).
"""

import base64
import json
import math
import os
import pathlib
import socket
import struct
import subprocess
import sys
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

ROOT = pathlib.Path(__file__).resolve().parents[2]
LAYOUT = ROOT / 'bringup' / 'config' / 'foxglove_layout.json'
SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
"""What the client offers: foxglove-sdk 0.30 speaks ``foxglove.sdk.v1``, the successor of
``foxglove.websocket.v1`` with the same operations (serverInfo, advertise, subscribe, binary
message data); it refuses a client that offers only the old name."""
EXPECTED = {
    '/scene': ('foxglove.SceneUpdate', 'protobuf'),
    '/tf': ('foxglove.FrameTransforms', 'protobuf'),
    '/ego/odometry': ('nav_msgs/msg/Odometry', 'cdr'),
    '/control/command': ('geometry_msgs/msg/AccelStamped', 'cdr'),
    '/planning/trajectory': ('nav_msgs/msg/Path', 'cdr'),
    '/sim/episode': ('diagnostic_msgs/msg/DiagnosticStatus', 'cdr'),
    '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', 'cdr'),
}
"""Topic -> (schema name, message encoding) that the layout's panels expect."""
WANTED = {'/scene': 5, '/ego/odometry': 20, '/control/command': 20, '/sim/episode': 20}
"""How many messages of each topic the test waits for."""
LATE_CLIENT_S = 4.0
"""The test's client connects this long after the server is up [s]."""


def free_port():
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


def wait_for_port(port, deadline, proc):
    """Wait until something listens on ``port`` (True), the process exits or the deadline."""
    while time.monotonic() < deadline and proc.poll() is None:
        with socket.socket() as sock:
            if sock.connect_ex(('127.0.0.1', port)) == 0:
                return True
        time.sleep(0.1)
    return False


def layout_topics(layout):
    """The topics that the layout's panels name (3D topics, plot and state paths)."""
    topics = set()
    for config in layout['configById'].values():
        topics.update(config.get('topics', {}))
        for path in config.get('paths', []):
            topics.add(path['value'].split('.', 1)[0])
        if 'topicPath' in config:
            topics.add(config['topicPath'].split('.', 1)[0])
        if 'topicToRender' in config:
            topics.add(config['topicToRender'])
    return topics


def protobuf_class(name, schema_b64):
    """The message class of ``name`` built from an advertised FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:                     # add each file after the files it depends on
        added = [f for f in pending
                 if all(_has_file(pool, dep) for dep in f.dependency)]
        assert added, f'unresolved dependencies in the schema of {name}'
        for f in added:
            pool.Add(f)
            pending.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _has_file(pool, name):
    try:
        pool.FindFileByName(name)
        return True
    except KeyError:
        return False


def decoder_of(channel):
    """A function bytes -> message for an advertised channel, as Foxglove decodes it."""
    if channel['encoding'] == 'protobuf':
        cls = protobuf_class(channel['schemaName'], channel['schema'])
        return cls.FromString
    assert channel['encoding'] == 'cdr' and channel['schemaEncoding'] == 'ros2msg', channel
    schema = Schema(id=channel['id'], name=channel['schemaName'], encoding='ros2msg',
                    data=channel['schema'].encode())
    return DecoderFactory().decoder_for('cdr', schema)


def receive(ws, deadline, proc):
    """Advertise -> subscribe -> message data: decoded messages by topic until enough came
    (or the server closed the connection)."""
    channels, decoders, by_sub, got = {}, {}, {}, {}
    next_id = 1
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            frame = ws.recv(timeout=1.0)
        except TimeoutError:
            continue
        except ConnectionClosed:
            break                 # the run ended: the test says what it did not get
        if isinstance(frame, str):
            op = json.loads(frame)
            if op['op'] == 'advertise':
                subs = []
                for ch in op['channels']:
                    channels[ch['topic']] = ch
                    if ch['topic'] in EXPECTED:
                        decoders[ch['topic']] = decoder_of(ch)
                        by_sub[next_id] = ch['topic']
                        subs.append({'id': next_id, 'channelId': ch['id']})
                        next_id += 1
                if subs:
                    ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
            continue
        assert frame[0] == 0x01, f'unexpected binary opcode {frame[0]}'
        sub_id, log_time = struct.unpack_from('<IQ', frame, 1)
        topic = by_sub[sub_id]
        got.setdefault(topic, []).append((log_time, decoders[topic](frame[13:])))
        if all(len(got.get(t, [])) >= n for t, n in WANTED.items()) and _has_path(got):
            break
    return channels, got


def _has_path(got):
    """Whether the last scene has the planned path: the view keeps it once one came, but the
    planner's first path can reach it after the counts above are met."""
    return any(e.id == 'path' for e in got['/scene'][-1][1].entities)


@pytest.mark.timeout(240)
def test_live_view_of_a_lockstep_run(domain_id, tmp_path):
    layout = json.loads(LAYOUT.read_text())
    shown = layout_topics(layout)
    assert {'/scene', '/ego/odometry', '/control/command', '/sim/episode',
            '/diagnostics'} <= shown, shown
    port = free_port()
    out = tmp_path / 'run'
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    started = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, '-m', 'highway_bringup.run', '--foxglove', str(port), '--no-record',
         '--no-filmstrip', '--episodes', '1', '--domain-id', str(domain_id), '--out', str(out),
         '--timeout', '180', '--foxglove-wait', '100'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 120
        assert wait_for_port(port, deadline, proc), 'no Foxglove WebSocket server came up'
        # A lockstep episode lasts about 2 s of wall time: without --foxglove-wait a client
        # this late would see its end only, or nothing.
        time.sleep(LATE_CLIENT_S)
        with connect(f'ws://127.0.0.1:{port}', subprotocols=SUBPROTOCOLS, open_timeout=10,
                     max_size=None) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            channels, got = receive(ws, deadline, proc)
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log = output.decode(errors='replace')
    assert proc.returncode == 0, log
    print(f'run with the view: {time.monotonic() - started:.1f} s')
    # The channels the layout expects, with their schema names and encodings.
    for topic, (schema_name, encoding) in EXPECTED.items():
        assert topic in channels, (topic, sorted(channels))
        assert (channels[topic]['schemaName'], channels[topic]['encoding']) == (
            schema_name, encoding)
    for topic, n in WANTED.items():
        assert len(got.get(topic, [])) >= n, (topic, len(got.get(topic, [])), log)
    # The scene: the road, the ego, its planned path, the other cars, all in map.
    last = got['/scene'][-1][1]
    ids = {e.id for e in last.entities}
    assert {'road', 'ego', 'path'} <= ids, ids
    assert any(i.startswith('vehicle/') for i in ids), ids
    assert all(e.frame_id == 'map' for e in last.entities)
    assert [d.type for d in last.deletions] == [1]           # ALL, then every entity
    ego_x = [next(e for e in s.entities if e.id == 'ego').cubes[0].pose.position.x
             for _, s in got['/scene'] if any(e.id == 'ego' for e in s.entities)]
    assert ego_x[-1] > ego_x[0], ego_x                        # the ego drives on
    # The graph's own messages, as the nodes sent them.
    odom = [m for _, m in got['/ego/odometry']]
    assert all(m.header.frame_id == 'map' and m.child_frame_id == 'base_link' for m in odom)
    assert all(20.0 < m.twist.twist.linear.x < 40.0 for m in odom)     # ~120 km/h
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in odom]
    assert all(s % 200_000_000 == 0 for s in stamps)
    assert stamps[0] == 0, stamps[:3]                 # held until the client came: tick 0
    cmds = [m for _, m in got['/control/command']]
    assert all(m.header.frame_id == 'base_link' and math.isfinite(m.accel.linear.x)
               for m in cmds)
    statuses = {m.message for _, m in got['/sim/episode']}
    assert statuses <= {'running', 'completed', 'collision', 'off_road', 'timeout'}
    # The view is one process of the graph and was stopped with the others.
    pids_file = next(p for p in (out / 'logs' / 'pids.json', out / 'pids.json') if p.exists())
    pids = json.loads(pids_file.read_text())
    assert 'foxglove_view' in pids
    assert not pathlib.Path(f'/proc/{pids["foxglove_view"]}').exists()
    view_log = (out / 'logs' / 'foxglove_view.log').read_text()
    assert f'ws://127.0.0.1:{port}' in view_log, view_log
    assert 'a Foxglove client subscribed; joining the graph' in view_log, view_log
    assert 'rejected' not in view_log, view_log


@pytest.mark.timeout(180)
def test_without_a_client_the_run_starts_when_the_wait_is_over(domain_id, tmp_path):
    out = tmp_path / 'run'
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    started = time.monotonic()
    result = subprocess.run(
        [sys.executable, '-m', 'highway_bringup.run', '--foxglove', str(free_port()),
         '--foxglove-wait', '3', '--no-record', '--no-filmstrip', '--episodes', '1',
         '--domain-id', str(domain_id), '--out', str(out), '--timeout', '120', '--json'],
        capture_output=True, text=True, env=env, timeout=170)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary['episodes'] == 1 and summary['results'][0]['steps'] > 0
    assert time.monotonic() - started > 3.0
    view_log = (out / 'logs' / 'foxglove_view.log').read_text()
    assert 'no Foxglove client subscribed within wait_for_client_s' in view_log, view_log


@pytest.mark.parametrize('args, message', [
    (['--foxglove-wait', '5'], '--foxglove-wait needs --foxglove'),
    (['--foxglove', '--foxglove-wait', '-1'], '--foxglove-wait must be a number of seconds'),
    (['--foxglove', '--foxglove-wait', 'inf'], '--foxglove-wait must be a number of seconds'),
])
def test_bad_foxglove_wait_is_a_usage_error(args, message):
    result = subprocess.run([sys.executable, '-m', 'highway_bringup.run', *args],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and message in result.stderr, result.stderr


def test_port_in_use_is_an_error(domain_id, tmp_path):
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        sock.listen()
        port = sock.getsockname()[1]
        env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id),
               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        result = subprocess.run(
            [sys.executable, '-m', 'highway_bringup.foxglove_view_node', '--ros-args', '-p',
             f'port:={port}'], capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode == 2, result.stderr
    assert f'127.0.0.1:{port}' in result.stderr and 'in use' in result.stderr, result.stderr
