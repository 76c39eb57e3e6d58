"""A foreign publisher on the running graph: nothing it sends stops or changes the episodes.

The injector (``scripts/injector.py``, rclpy and message packages only) publishes on
``ego/odometry`` and ``traffic/objects`` while ``highway-run`` drives the pinned lockstep run.
"""

import json
import os
import pathlib
import signal
import subprocess
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from test_graph import in_process  # noqa: E402

INJECTOR = pathlib.Path(__file__).resolve().parent / 'scripts' / 'injector.py'
SUBSCRIBERS = {'dqn_policy': ('ego/odometry', 'traffic/objects'),
               'longitudinal_controller': ('ego/odometry', 'traffic/objects'),
               'trajectory_planner': ('ego/odometry',)}
"""Which injected topics each node reads."""
FIELDS = {'future_stamp': ('outside the accepted window',),
          'many_future_stamps': ('outside the accepted window',),
          'past_stamp': ('outside the accepted window', 'is negative'),
          'nan': ('is not finite',), 'inf': ('twist.linear.x is not finite',),
          'huge': ('is implausible',), 'bad_row_step': ('row_step 7 does not equal',),
          # 5.6 MB take long enough on their way that the tick may have moved on.
          'too_many_points': ('100000 points, at most 4 vehicles',
                              'outside the accepted window'),
          'off_grid_unpaired': ('not on the tick grid',)}
"""What the log line of each kind of injected message names."""
SEED = 2_000_000_011
EPISODES = 6
"""Long enough that the whole injection lands within the run; each node's last /diagnostics,
sent as it exits, carries its complete counts."""


def run_with_injector(tmp_path, domain_id, mode, count):
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    out, run = tmp_path / 'injector.json', tmp_path / 'run'
    injector = subprocess.Popen([sys.executable, str(INJECTOR), str(out), mode, str(count)],
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        result = subprocess.run(
            [sys.executable, '-m', 'highway_bringup.run', '--out', str(run), '--domain-id',
             str(domain_id), '--no-record', '--no-filmstrip', '--episodes', str(EPISODES),
             '--seed', str(SEED), '--json', '--lockstep-wait', '10'], capture_output=True,
            text=True, timeout=300)
    finally:
        injector.send_signal(signal.SIGINT)
        log = injector.communicate(timeout=30)[0].decode()
    assert result.returncode == 0, result.stderr
    assert injector.returncode == 0, log
    summary = json.loads((run / 'summary.json').read_text())
    decisions = [json.loads(line) for line in (run / 'decisions.jsonl').read_text().splitlines()]
    return summary, decisions, json.loads(out.read_text()), run / 'logs'


def test_malformed_and_out_of_window_messages_are_rejected_and_change_nothing(tmp_path,
                                                                            domain_id):
    summary, decisions, report, logs = run_with_injector(tmp_path, domain_id, 'malformed', 2)
    # The same episodes as the clean run: same actions, same final states.
    clean = in_process('oncoming-full-shielded', 'oncoming',
                       [SEED + k for k in range(EPISODES)], shield=True)
    for k, (graph, local) in enumerate(zip(summary['results'], clean, strict=True)):
        assert [d['action'] for d in decisions if d['episode'] == k] == local['actions']
        np.testing.assert_allclose(graph['final_ego'], local['ego'], rtol=0, atol=1e-9)
        np.testing.assert_allclose(graph['final_vehicles'], local['vehicles'], rtol=0,
                                   atol=1e-9)
    sent = report['sent']
    assert set(sent) == set(FIELDS)
    for node, topics in SUBSCRIBERS.items():
        expected = sum(counts.get(t, 0) for counts in sent.values() for t in topics)
        status = report['diagnostics'][node]
        # Every injected message counted as rejected; no genuine one (the clean run has 0).
        assert int(status['rejected']) == expected, (node, status, sent)
        text = (logs / f'{node}.log').read_text()
        for kind, fields in FIELDS.items():
            if any(t in sent[kind] for t in topics):
                assert any(field in text for field in fields), (node, kind)
        assert 'Traceback' not in text


def test_a_competing_publisher_of_valid_looking_messages_is_counted_not_obeyed_blindly(
        tmp_path, domain_id):
    """Documented in docs/interfaces.md: the first message of a stamp wins; the graph goes on."""
    summary, decisions, report, logs = run_with_injector(tmp_path, domain_id, 'competing', 20)
    assert len(summary['results']) == EPISODES and decisions          # no stall
    assert all(r['status'] in ('completed', 'collision', 'timeout', 'off_road')
               for r in summary['results'])
    seen = {node: report['diagnostics'][node] for node in SUBSCRIBERS}
    # Each tick's second message of a topic (the genuine or the foreign one) is a duplicate.
    assert sum(int(s.get('duplicates', 0)) for s in seen.values()) > 0, seen
    for node in SUBSCRIBERS:
        assert 'Traceback' not in (logs / f'{node}.log').read_text()

