"""The whole graph, as a user runs it (``highway-run``), against the in-process episode."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from decision_node.evaluation import observation_params_of
from decision_node.registry import load_policy
from highway_common.world import EpisodeStatus
from highway_gym.envs import HighwayEnv
from highway_gym.shield import ShieldParams

SEED = 2_000_000_003        # a collision (of the agent below), then a completion
COLLIDING_AGENT = str(pathlib.Path(__file__).parents[1] / 'data'
                      / 'oncoming-full-onestep.safetensors')
"""A real oncoming agent trained without the shield that crashes in episode SEED
(tests/data/README.md)."""


def in_process(policy_name, scenario, seeds, shield=False):
    """Actions and final states of the in-process episodes of ``seeds``."""
    policy, _, kind = load_policy(policy_name)
    env = HighwayEnv(scenario, kind, shield_params=ShieldParams() if shield else None,
                     observation_params=observation_params_of(policy, kind))
    episodes = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        actions = []
        while True:
            valid = env.action_mask()[None] if shield else None
            actions.append(int(policy.act(obs, valid=valid)[0]))
            obs, _, terminated, truncated, info = env.step(actions[-1])
            if terminated or truncated:
                break
        st = env.core.sim.state
        episodes.append({'actions': actions, 'status': EpisodeStatus(info['status']).name,
                         'ego': st.ego[0].copy(), 'vehicles': st.vehicles[0].copy()})
    return episodes


STRICT = ('--lockstep-wait', '10')
"""The runs that must equal the in-process episodes wait this long for a late path: on a
loaded machine the default waits (0.5-1 s) could let a stall pick the path the ego follows."""


def diagnosis(summary, decisions):
    """What a failed comparison prints: the ticks without a path, the shield's overrides."""
    missed = [r['missed_path_steps'] for r in summary['results']]
    overrides = [(d['episode'], d['step']) for d in decisions if d['action'] != d['greedy']]
    return f'missed path steps {missed}; shield overrides (episode, step) {overrides[:20]}'


def run_graph(tmp_path, domain_id, *args):
    out = tmp_path / 'run'
    result = subprocess.run([sys.executable, '-m', 'highway_bringup.run', '--out', str(out),
                             '--domain-id', str(domain_id), '--no-record', *args],
                            capture_output=True, text=True, timeout=300)
    return result, out


@pytest.mark.parametrize('shield', [False, True], ids=['paper_agent', 'shielded'])
def test_lockstep_graph_reproduces_the_in_process_episodes(tmp_path, domain_id, shield):
    flags = [] if shield else ['--no-shield']
    result, out = run_graph(tmp_path, domain_id, '--episodes', '2', '--seed', str(SEED),
                            '--policy', COLLIDING_AGENT, '--json', *STRICT, *flags)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / 'summary.json').read_text())
    decisions = [json.loads(line) for line in (out / 'decisions.jsonl').read_text().splitlines()]
    expected = in_process(COLLIDING_AGENT, 'oncoming', [SEED, SEED + 1], shield)
    assert [r['status'] for r in summary['results']] == [e['status'].lower() for e in expected]
    # Without the shield the first episode is a collision; the shield avoids it.
    assert (expected[0]['status'] == 'COLLISION') != shield
    if shield:
        assert any(d['action'] != d['greedy'] for d in decisions)   # the shield acted
    for k, (graph, local) in enumerate(zip(summary['results'], expected)):
        actions = [d['action'] for d in decisions if d['episode'] == k]
        assert actions == local['actions'], f'episode {k}: actions differ; ' + diagnosis(
            summary, decisions)
        assert graph['steps'] == len(local['actions'])
        np.testing.assert_allclose(graph['final_ego'], local['ego'], rtol=0, atol=1e-9)
        np.testing.assert_allclose(graph['final_vehicles'], local['vehicles'], rtol=0,
                                   atol=1e-9)
    assert (out / 'episode0.png').stat().st_size > 1000
    assert summary['realtime_factor'] > 1.0
    assert set(summary['cpu_s']) >= {'highway_sim', 'dqn_policy', 'trajectory_planner',
                                     'longitudinal_controller'}


def test_the_graph_drives_a_q_ensemble_as_the_evaluator_does(tmp_path, domain_id):
    # Two shipped full-view generalists of the same observation and different networks (the
    # per-car encoder, the plain MLP) as one Q-ensemble: the dqn_policy node loads the file
    # and acts on the mean Q, action for action as in-process, on lane-changing traffic.
    from decision_node.ensemble import write_ensemble
    from decision_node.registry import resolve_policy
    ensemble = tmp_path / 'ensemble.safetensors'
    write_ensemble(ensemble, [resolve_policy('mixed-full-cars-shielded'),
                              resolve_policy('mixed-full')])
    seed = 2_000_000_001
    result, out = run_graph(tmp_path, domain_id, '--scenario', 'highway', '--episodes', '1',
                            '--seed', str(seed), '--policy', str(ensemble), '--json', *STRICT)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / 'summary.json').read_text())
    decisions = [json.loads(line) for line in (out / 'decisions.jsonl').read_text().splitlines()]
    expected = in_process(str(ensemble), 'highway', [seed], shield=True)[0]
    assert [d['action'] for d in decisions] == expected['actions'], diagnosis(summary, decisions)
    # ... which are not the first member's alone (the node would not pass on one member).
    assert expected['actions'] != in_process('mixed-full-cars-shielded', 'highway', [seed],
                                             shield=True)[0]['actions']
    assert summary['results'][0]['status'] == expected['status'].lower()
    np.testing.assert_allclose(summary['results'][0]['final_ego'], expected['ego'], rtol=0,
                               atol=1e-9)


@pytest.mark.parametrize('scenario, seed', [('highway', 2_000_000_001),
                                            ('oncoming', 2_000_000_569)])
def test_the_graph_gives_a_policy_its_time_block_as_in_process(tmp_path, domain_id, scenario,
                                                               seed):
    # The shipped full-view generalist reads the time and distance left (its config's
    # time_features): the dqn_policy node builds them from the simulator's messages, action
    # for action as in-process, with a distance goal (highway) and without one (oncoming;
    # an episode where the time left decides: without the block the policy times out).
    name = 'mixed-full-shielded'
    assert load_policy(name)[0].metadata['config']['time_features']
    result, out = run_graph(tmp_path, domain_id, '--scenario', scenario, '--episodes', '1',
                            '--seed', str(seed), '--policy', name, '--json', *STRICT)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / 'summary.json').read_text())
    decisions = [json.loads(line) for line in (out / 'decisions.jsonl').read_text().splitlines()]
    expected = in_process(name, scenario, [seed], shield=True)[0]
    assert [d['action'] for d in decisions] == expected['actions'], diagnosis(summary, decisions)
    assert summary['results'][0]['status'] == expected['status'].lower() == 'completed'
    np.testing.assert_allclose(summary['results'][0]['final_ego'], expected['ego'], rtol=0,
                               atol=1e-9)


def test_runner_exits_non_zero_and_names_the_node_that_died(tmp_path, domain_id):
    result, _ = run_graph(tmp_path, domain_id, '--episodes', '1', '--policy',
                          str(tmp_path / 'missing.safetensors'), '--timeout', '120')
    assert result.returncode == 1
    assert 'node dqn_policy exited with status 2' in result.stderr
    assert 'missing.safetensors' in result.stderr
    assert 'Traceback' not in result.stderr


def test_runner_rejects_bad_arguments_with_usage(tmp_path, domain_id):
    result, _ = run_graph(tmp_path, domain_id, '--episodes', '0')
    assert result.returncode == 2 and '--episodes must be >= 1' in result.stderr
