"""highway-bag as a user runs it: info, metrics against the simulator, render, compare, errors."""

import json
import shutil
import subprocess
import sys

from geometry_msgs.msg import PointStamped
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from highway_bringup.bag_tools.compare import compare_bags
from highway_bringup.rosbag import BagReader, BagWriter


def run_tool(kit, *args):
    return subprocess.run([*kit.bag, *map(str, args)], capture_output=True, text=True,
                          timeout=120)


def test_info_lists_topics_counts_and_compression(kit, graph_bag):
    bag, _ = graph_bag
    result = run_tool(kit, 'info', bag)
    assert result.returncode == 0, result.stderr
    assert 'Storage id:        mcap' in result.stdout
    assert 'Topic: /ego/odometry' in result.stdout and 'Type: nav_msgs/msg/Odometry' in \
        result.stdout
    assert 'compression: zstd' in result.stdout
    info = json.loads(run_tool(kit, 'info', bag, '--json').stdout)
    reader = BagReader(bag)
    assert info['messages'] == reader.message_count == sum(t['count'] for t in info['topics'])
    assert info['duration_ns'] == reader.duration_ns > 0
    assert {t['name'] for t in info['topics']} == set(reader.topics)


def test_metrics_equal_the_simulators_own_figures(kit, graph_bag):
    bag, reference = graph_bag
    result = run_tool(kit, 'metrics', bag, '--json')
    assert result.returncode == 0, result.stderr
    metrics = json.loads(result.stdout)
    assert len(metrics['episodes']) == len(reference)
    for got, ref in zip(metrics['episodes'], reference):
        assert got['episode'] == ref['episode'] and got['seed'] == 11
        assert got['seed_episode'] == ref['seed_episode']
        assert got['status'] == ref['status'] and got['steps'] == ref['steps']
        assert got['completed'] == (ref['status'] == 'completed')
        assert got['collision'] == (ref['status'] in ('collision', 'off_road'))
        for key in ('avg_speed_mps', 'min_gap_m', 'max_lateral_accel_mps2'):
            assert got[key] == pytest.approx(ref[key], rel=1e-9, abs=1e-9), key
        assert got['reported_mean_speed_mps'] == pytest.approx(ref['avg_speed_mps'], rel=1e-9)
    totals = metrics['totals']
    assert totals['episodes'] == totals['finished'] == len(reference)
    assert totals['min_gap_m'] == pytest.approx(min(r['min_gap_m'] for r in reference))
    text = run_tool(kit, 'metrics', bag).stdout
    assert f'episodes: {len(reference)} ({len(reference)} finished)' in text


def test_render_writes_png_frames_and_a_gif(kit, graph_bag, tmp_path):
    from PIL import Image

    bag, reference = graph_bag
    last = len(reference) - 1
    result = run_tool(kit, 'render', bag, '--episode', last, '-o', tmp_path / 'ep.gif')
    assert result.returncode == 0, result.stderr
    gif = Image.open(tmp_path / 'ep.gif')
    assert gif.n_frames == reference[last]['steps'] + 1
    result = run_tool(kit, 'render', bag, '--episode', 0, '--stride', 100, '-o',
                      tmp_path / 'frames')
    assert result.returncode == 0, result.stderr
    frames = sorted((tmp_path / 'frames').glob('frame_*.png'))
    assert len(frames) == len(range(0, reference[0]['steps'] + 1, 100))
    img = Image.open(frames[0])
    assert img.size[0] > 500 and img.mode == 'RGB'


def write_targets(path, values, stamps=None):
    with BagWriter(path, compression='none') as w:
        w.add_topic('decision/target', 'geometry_msgs/msg/PointStamped')
        for i, x in enumerate(values):
            m = PointStamped()
            stamp = (stamps[i] if stamps else i) * 200_000_000
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            m.point.x = float(x)
            w.write('decision/target', serialize_message(m), 10 + i)


def test_compare_counts_matching_and_differing_stamps(kit, tmp_path):
    write_targets(tmp_path / 'old', [1, 2, 3, 4, 5])
    write_targets(tmp_path / 'same', [1, 2, 3, 4, 5])
    write_targets(tmp_path / 'new', [1, 2, 30, 4, 5.001, 6], stamps=[0, 1, 2, 3, 4, 9])
    same = run_tool(kit, 'compare', tmp_path / 'old', tmp_path / 'same')
    assert same.returncode == 0 and 'matching: 5  differing: 0' in same.stdout
    diff = run_tool(kit, 'compare', tmp_path / 'old', tmp_path / 'new', '--json')
    assert diff.returncode == 1
    r = json.loads(diff.stdout)
    assert (r['matching'], r['differing'], r['only_old'], r['only_new']) == (3, 2, 0, 1)
    assert r['first_differing_stamps_ns'] == [400_000_000, 800_000_000]
    loose = compare_bags(BagReader(tmp_path / 'old'), BagReader(tmp_path / 'new'),
                                   'decision/target', tol=0.01)
    assert (loose['matching'], loose['differing']) == (4, 1)


def foreign_bag(path):
    with BagWriter(path, compression='none') as w:
        w.add_topic('/chatter', 'std_msgs/msg/String')
        w.write('/chatter', serialize_message(String(data='hi')), 1)


def test_errors_are_one_line_and_exit_2(kit, graph_bag, tmp_path):
    bag, _ = graph_bag
    foreign_bag(tmp_path / 'foreign')
    (tmp_path / 'empty.mcap').write_bytes(b'')
    corrupt = tmp_path / 'corrupt'
    shutil.copytree(bag, corrupt)
    mcap_file = next(corrupt.glob('*.mcap'))
    data = bytearray(mcap_file.read_bytes())
    data[len(data) // 3:len(data) // 3 + 64] = bytes(64)
    mcap_file.write_bytes(bytes(data))
    truncated = tmp_path / 'truncated'
    shutil.copytree(bag, truncated)
    mcap_file = next(truncated.glob('*.mcap'))
    mcap_file.write_bytes(mcap_file.read_bytes()[:len(data) // 2])
    cases = [
        (('info', tmp_path / 'missing'), 'no such bag'),
        (('info', tmp_path / 'empty.mcap'), 'empty file'),
        (('metrics', tmp_path / 'foreign'), 'foreign bag: no /sim/episode topic'),
        (('metrics', corrupt), 'corrupt chunk'),
        (('metrics', truncated), 'truncated MCAP file'),
        (('render', bag, '--episode', 99, '-o', tmp_path / 'x.gif'), 'no episode 99'),
        (('compare', bag, tmp_path / 'foreign', '--topic', 'decision/target'),
         'no /decision/target topic'),
    ]
    for args, text in cases:
        result = run_tool(kit, *args)
        assert result.returncode == 2, (args, result.stdout, result.stderr)
        assert text in result.stderr, (args, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr
        assert 'Traceback' not in result.stderr


def test_tools_import_no_rclpy():
    code = ('import importlib, pkgutil, sys\n'
            'import highway_bringup.bag_tools, highway_bringup.rosbag\n'
            'import highway_bringup.record, highway_bringup.replay\n'
            'for pkg in (highway_bringup.bag_tools, highway_bringup.rosbag):\n'
            '    for m in pkgutil.iter_modules(pkg.__path__):\n'
            "        importlib.import_module(f'{pkg.__name__}.{m.name}')\n"
            "assert not [m for m in sys.modules if m.startswith('rclpy')]\n")
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)


def test_commands_read_bags_without_rclpy(graph_bag):
    bag, reference = graph_bag
    code = ('import sys\n'
            'from highway_bringup.bag_tools.metrics import bag_metrics\n'
            'from highway_bringup.bag_tools.render import render_episode\n'
            'from highway_bringup.rosbag import BagReader\n'
            f'reader = BagReader({str(bag)!r})\n'
            f'assert len(bag_metrics(reader)["episodes"]) == {len(reference)}\n'
            f'render_episode(reader, 0, {str(bag.parent / "frames")!r}, stride=1000)\n'
            "assert 'highway_ros' in sys.modules\n"
            "assert not [m for m in sys.modules if m.startswith('rclpy')]\n")
    subprocess.run([sys.executable, '-c', code], check=True, timeout=120)


def test_json_is_the_same_flag_in_every_tool():
    """--json: a switch that prints JSON on stdout (highway-bag, highway-run, highway-evaluate)."""
    from decision_node.evaluate import _parser as evaluate_parser
    from highway_bringup.bag_tools.cli import build_parser, JSON_HELP
    from highway_bringup.run import parse_args
    for command in ('info', 'metrics', 'compare'):
        args = [command, 'a', 'b'] if command == 'compare' else [command, 'a']
        assert build_parser().parse_args([*args, '--json']).json is True
    sub = build_parser()._subparsers._group_actions[0].choices
    assert {a.help for name in ('info', 'metrics', 'compare')
            for a in sub[name]._actions if '--json' in a.option_strings} == {JSON_HELP}
    assert parse_args(['--json']).json is True
    assert evaluate_parser().parse_args(['p', '--json']).json is True
    assert str(evaluate_parser().parse_args(['p', '--json-file', 'r.json']).json_file) == 'r.json'
