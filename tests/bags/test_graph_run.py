"""A bag recorded by highway-run from the real node graph: readable by rosbags and mcap_ros2,
and its recomputed metrics equal the runner's summary of the same run."""

import json
import pathlib
import shutil
import subprocess
import sys

import pytest

from highway_bringup.bag_tools.metrics import bag_metrics
from highway_bringup.rosbag import BagReader


def test_graph_run_bag_matches_the_runner_summary(kit, tmp_path, ros_env):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    run = shutil.which('highway-run', path=str(pathlib.Path(sys.executable).parent))
    cmd = [run] if run else [sys.executable, '-m', 'highway_bringup.run']
    out = tmp_path / 'run'
    result = subprocess.run([*cmd, '--scenario', 'oncoming', '--episodes', '2', '--out',
                             str(out), '--no-filmstrip'], env=ros_env, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((out / 'summary.json').read_text())
    bag = out / 'bag'
    reader = BagReader(bag)
    ticks = reader.topics['/sim/episode'].count
    for topic in ('/clock', '/ego/odometry', '/traffic/objects', '/viz/markers'):
        assert reader.topics[topic].count == ticks
    for path in (bag, next(bag.glob('*.mcap'))):
        with AnyReader([path]) as any_reader:
            counts = {c.topic: c.msgcount for c in any_reader.connections}
            assert counts == {t: i.count for t, i in reader.topics.items()}
            for c, _, raw in any_reader.messages():
                any_reader.deserialize(raw, c.msgtype)
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        decoded = sum(1 for _ in make_reader(
            f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert decoded == reader.message_count
    metrics = bag_metrics(reader)
    assert len(metrics['episodes']) == len(summary['results']) == 2
    for got, ref in zip(metrics['episodes'], summary['results']):
        assert (got['episode'], got['seed'], got['status'], got['steps']) == \
            (ref['episode'], ref['seed'], ref['status'], ref['steps'])
        assert got['avg_speed_mps'] == pytest.approx(ref['mean_speed_mps'], rel=1e-9)
    totals = metrics['totals']
    for key in ('completion_pct', 'collision_pct', 'timeout_pct', 'mean_speed_mps'):
        assert totals[key] == pytest.approx(summary[key], rel=1e-9, abs=1e-9), key


SIM_TOPICS = ('/clock', '/ego/odometry', '/traffic/objects', '/sim/episode', '/viz/markers')
ANSWER_TOPICS = ('/decision/target', '/planning/trajectory', '/control/command')


def tick_stamps(bag):
    """{topic: [stamp ns, in bag order]} and the running ticks, read with rosbags."""
    from rosbags.highlevel import AnyReader

    stamps, running = {}, set()
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == '/clock':
                t = msg.clock
            elif connection.topic == '/viz/markers':
                t = msg.markers[0].header.stamp
            elif connection.topic == '/sim/episode':
                values = {kv.key: kv.value for kv in msg.values}
                ns = int(values['stamp_ns'])
                stamps.setdefault(connection.topic, []).append(ns)
                if values['status'] == 'running':
                    running.add(ns)
                continue
            elif hasattr(msg, 'header'):
                t = msg.header.stamp
            else:
                continue
            stamps.setdefault(connection.topic, []).append(t.sec * 10**9 + t.nanosec)
    return stamps, running


@pytest.mark.slow
def test_twenty_recorded_runs_are_complete_from_tick_0(tmp_path, ros_env):
    """Every bag has every per-tick topic at every tick from tick 0, each tick once."""
    for run in range(20):
        out = tmp_path / f'run{run}'
        result = subprocess.run(
            [sys.executable, '-m', 'highway_bringup.run', '--episodes', '1', '--seed',
             '2000000017', '--out', str(out), '--no-filmstrip'], env=ros_env,
            capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stdout + result.stderr
        stamps, running = tick_stamps(out / 'bag')
        ticks = sorted(stamps['/sim/episode'])
        assert ticks[0] == 0 and ticks == [k * 200_000_000 for k in range(len(ticks))], run
        for topic in SIM_TOPICS:
            assert stamps[topic] == ticks, (run, topic)                 # strictly increasing
        for topic in ANSWER_TOPICS:
            assert stamps[topic] == sorted(running), (run, topic)
