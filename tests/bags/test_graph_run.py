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
