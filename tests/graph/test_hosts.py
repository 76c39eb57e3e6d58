"""The graph over two hosts: ``highway-run --nodes`` on each side of a veth link."""

import contextlib
import json
import os
import pathlib
import signal
import subprocess
import sys

import numpy as np
import pytest

from decision_node.evaluation import observation_params_of
from decision_node.registry import load_policy
from highway_bringup import netns
from highway_gym.envs import HighwayEnv

SEED = 2_000_000_003        # 144 ticks, ending in a collision of the agent below
AGENT = str(pathlib.Path(__file__).parents[1] / 'data' / 'oncoming-full-onestep.safetensors')
SERVER_PORT = 11811


def in_process(seed):
    """Actions and final state of the in-process episode of ``seed`` (no shield)."""
    policy, _, kind = load_policy(AGENT)
    env = HighwayEnv('oncoming', kind, observation_params=observation_params_of(policy, kind))
    obs, _ = env.reset(seed=seed)
    actions, done = [], False
    while not done:
        actions.append(int(policy.act(obs)[0]))
        obs, _, terminated, truncated, _ = env.step(actions[-1])
        done = terminated or truncated
    state = env.core.sim.state
    return actions, state.ego[0].copy(), state.vehicles[0].copy()


def runner(out, domain_id, nodes, *flags):
    """The ``highway-run`` command line of one host's part of the graph."""
    return [sys.executable, '-m', 'highway_bringup.run', '--out', str(out), '--nodes', nodes,
            '--domain-id', str(domain_id), '--episodes', '2', '--seed', str(SEED),
            '--policy', AGENT, '--no-shield', '--no-record', '--no-filmstrip', '--json',
            '--timeout', '200', '--lockstep-wait', '10', *flags]


@pytest.fixture
def two_hosts():
    """Two network namespaces joined by a veth pair, removed at the end (also on failure)."""
    reason = netns.unavailable_reason()
    if reason:
        pytest.skip(reason)
    with contextlib.ExitStack() as stack:
        try:
            pair = stack.enter_context(netns.host_pair())
        except RuntimeError as error:          # e.g. a container without CAP_SYS_ADMIN
            pytest.skip(f'no network namespaces here: {error}')
        yield pair


def discovery_flags(discovery, pair, host):
    """The runner's discovery options of ``host``: multicast off (range localhost), and the
    other host as a static peer, or the discovery server on host 0."""
    flags = ['--discovery-range', 'localhost']
    if discovery == 'static_peers':
        return flags + ['--static-peers', pair.addresses[1 - host]]
    return flags + ['--discovery-server', f'{pair.addresses[0]}:{SERVER_PORT}']


@pytest.mark.flaky(reruns=2, reruns_delay=5)  # races on 2 busy cores: 3 fails in a row = a bug
@pytest.mark.slow
@pytest.mark.parametrize('discovery', ['static_peers', 'discovery_server'])
def test_graph_split_over_two_hosts_reproduces_the_in_process_episode(two_hosts, tmp_path,
                                                                      domain_id, discovery):
    # UDP only: no shared-memory shortcut between the namespaces, every sample crosses the
    # link. Without multicast the hosts find each other only as configured.
    env = {**os.environ, 'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    before = two_hosts.link_bytes(0) + two_hosts.link_bytes(1)
    started = []
    if discovery == 'discovery_server':
        started.append(subprocess.Popen(two_hosts.command(0, [
            sys.executable, '-m', 'highway_bringup.discovery_server_node', '--address',
            two_hosts.addresses[0], '--port', str(SERVER_PORT)]), env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    policy_host = subprocess.Popen(
        two_hosts.command(1, runner(tmp_path / 'b', domain_id, 'decision,planner',
                                    *discovery_flags(discovery, two_hosts, 1))),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    started.append(policy_host)
    try:
        sim_host = subprocess.run(
            two_hosts.command(0, runner(tmp_path / 'a', domain_id, 'sim,controller',
                                        *discovery_flags(discovery, two_hosts, 0))),
            capture_output=True, text=True, env=env, timeout=240)
        policy_out, policy_err = policy_host.communicate(timeout=60)
        # The server served the whole run.
        assert all(proc.poll() is None for proc in started[:-1])
    finally:
        for proc in started:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)       # a runner stops its nodes, then exits
                proc.communicate(timeout=30)
    assert sim_host.returncode == 0, sim_host.stderr
    assert policy_host.returncode == 0, policy_err
    assert 'elsewhere: dqn_policy, trajectory_planner' in sim_host.stderr
    assert json.loads(policy_out)['nodes'] == ['dqn_policy', 'trajectory_planner']
    summary = json.loads((tmp_path / 'a' / 'summary.json').read_text())
    # Two episodes, so that the run outlasts the policy host's discovery of the remote nodes
    # on a loaded machine; the first is compared.
    decisions = [json.loads(line)
                 for line in (tmp_path / 'b' / 'decisions.jsonl').read_text().splitlines()
                 if json.loads(line)['episode'] == 0]
    actions, ego, vehicles = in_process(SEED)
    result = summary['results'][0]
    assert result['status'] == 'collision'
    assert [d['action'] for d in decisions] == actions
    assert result['steps'] == len(actions)
    np.testing.assert_allclose(result['final_ego'], ego, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result['final_vehicles'], vehicles, rtol=0, atol=1e-9)
    # The run's messages went over the link (the ticks alone: 144 x 5 topics of ~100 B+).
    crossed = two_hosts.link_bytes(0) + two_hosts.link_bytes(1) - before
    assert crossed > 100_000
    lat = summary['tick_latency_ms']
    print(f"\nsplit graph over a veth link ({discovery}): {result['steps']} ticks, tick "
          f"latency p50 "
          f"{lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms, {crossed / 1e6:.2f} MB over the link")


def test_runner_names_the_nodes_that_do_not_come(tmp_path, domain_id):
    result = subprocess.run(
        [sys.executable, '-m', 'highway_bringup.run', '--out', str(tmp_path / 'a'),
         '--nodes', 'sim,controller', '--domain-id', str(domain_id), '--no-record',
         '--discovery-range', 'localhost', '--wait-timeout', '3'],
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert 'node(s) dqn_policy, trajectory_planner not on the graph after 3 s' in result.stderr
    assert 'highway-run --nodes decision,planner' in result.stderr
    assert 'Traceback' not in result.stderr
