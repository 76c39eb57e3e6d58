"""``highway-run --nodes`` and the discovery settings, without starting anything."""

import pytest

from highway_bringup import LOCKSTEP_WAITS, hosts
from highway_bringup.run import graph_environment, node_overrides, parse_args, run_files


def test_nodes_by_short_or_node_name_in_starting_order():
    assert hosts.parse_nodes('controller, sim') == ['highway_sim', 'longitudinal_controller']
    assert hosts.parse_nodes('dqn_policy,planner') == ['dqn_policy', 'trajectory_planner']
    assert hosts.parse_nodes('all') == list(hosts.NODE_NAMES)
    with pytest.raises(ValueError, match="--nodes: unknown node 'lidar'"):
        hosts.parse_nodes('sim,lidar')
    with pytest.raises(ValueError, match='no node'):
        hosts.parse_nodes(' , ')


def test_peers_and_servers_are_checked():
    assert hosts.parse_static_peers('10.0.0.2, host-b;') == '10.0.0.2;host-b'
    with pytest.raises(ValueError, match='--static-peers'):
        hosts.parse_static_peers('10.0.0.2:7410')
    assert hosts.parse_discovery_server(';10.0.0.1:11811') == ';10.0.0.1:11811'
    for bad in ('10.0.0.1', '10.0.0.1:0', 'a:b', ';'):
        with pytest.raises(ValueError, match='--discovery-server'):
            hosts.parse_discovery_server(bad)


def test_split_graph_discovers_beyond_this_host(monkeypatch):
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE', raising=False)
    monkeypatch.delenv('ROS_DISCOVERY_SERVER', raising=False)
    assert graph_environment(5)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    split = graph_environment(5, split=True)
    assert split['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET' and 'ROS_STATIC_PEERS' not in split
    given = graph_environment(5, split=True, discovery_range='localhost',
                              static_peers='10.0.0.2', discovery_server='10.0.0.1:11811')
    assert given['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert given['ROS_STATIC_PEERS'] == '10.0.0.2'
    assert given['ROS_DISCOVERY_SERVER'] == '10.0.0.1:11811'
    assert given['ROS_SUPER_CLIENT'] == 'TRUE'


def test_a_subset_needs_a_shared_domain(monkeypatch, capsys):
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    with pytest.raises(SystemExit):
        parse_args(['--nodes', 'sim,controller'])
    assert 'give every host the same --domain-id' in capsys.readouterr().err
    args = parse_args(['--nodes', 'decision,planner', '--domain-id', '7'])
    assert args.remote == ['highway_sim', 'longitudinal_controller']
    assert parse_args([]).remote == []
    for flag, value in (('--wait-timeout', '0'), ('--discovery-range', 'lan')):
        with pytest.raises(SystemExit):
            parse_args([flag, value])


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_lockstep_runs_give_each_node_its_longer_wait_for_a_path(tmp_path, mode):
    args = parse_args(['--out', str(tmp_path), '--clock-mode', mode, '--policy',
                       'oncoming-full'])
    overrides = node_overrides(args, run_files(tmp_path), record=False)
    strict = node_overrides(parse_args(['--out', str(tmp_path), '--clock-mode', mode,
                                        '--policy', 'oncoming-full', '--lockstep-wait', '7.5']),
                            run_files(tmp_path), record=False)
    for node, waits in LOCKSTEP_WAITS.items():
        for name, seconds in waits.items():
            assert overrides[node].get(name) == (seconds if mode == 'lockstep' else None)
            assert strict[node].get(name) == (7.5 if mode == 'lockstep' else None)
    for bad in ('0', '-1', 'inf', 'nan'):
        with pytest.raises(SystemExit):
            parse_args(['--lockstep-wait', bad])


def test_a_run_reports_only_its_own_filmstrip(tmp_path, capsys):
    # A PNG an earlier run left in the folder is kept by a --no-filmstrip run, and not
    # printed or written into its summary as this run's; a run that draws one removes it first.
    import json
    from types import SimpleNamespace

    from highway_bringup.run_summary import complete_summary, print_summary
    old = tmp_path / 'episode0.png'
    old.write_bytes(b'earlier run')
    files = run_files(tmp_path, filmstrip=False)
    assert old.exists()
    files['summary'].write_text(json.dumps({
        'episodes': 1, 'completion_pct': 100.0, 'collision_pct': 0.0, 'mean_speed_mps': 30.0,
        'sim_s': 10.0, 'wall_s': 1.0, 'results': [], 'realtime_factor': 10.0,
        'tick_latency_ms': {'p50': 1.0, 'p99': 2.0}}))
    graph = SimpleNamespace(cpu={}, cpu_percent=lambda start, end: {})
    summary = complete_summary(files, graph, 0, True, False, filmstrip=False)
    print_summary(summary, tmp_path)
    assert 'filmstrip' not in summary and 'filmstrip' not in capsys.readouterr().out
    assert 'filmstrip' not in json.loads(files['summary'].read_text())
    run_files(tmp_path, filmstrip=True)
    assert not old.exists()
