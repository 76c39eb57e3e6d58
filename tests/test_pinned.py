"""Pinned episodes: behaviour that a refactoring must leave bit for bit as it was.

``tests/data/pinned_episodes.json`` holds a fingerprint (SHA-256 of every observation,
action, reward and the final world arrays, float64 bytes) of one fixed-seed in-process
episode per scenario and observation (the shipped policy of each, the shield on and off),
and of a lockstep run of the node graph (its decisions bit for bit, its end states within
GRAPH_TOLERANCE_M, see graph_fingerprint). They were written before the packages were
reorganised; a change of behaviour, however small, changes a digest. After a deliberate
change of behaviour, rewrite the file with ``python tests/test_pinned.py --write`` and say
why in the commit.
"""

import hashlib
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

DATA = pathlib.Path(__file__).resolve().parent / 'data' / 'pinned_episodes.json'
SEED = 2_000_000_017
GRAPH_TOLERANCE_M = 1e-9
"""How far the graph run's end states may move between processors [m, m/s]."""
CASES = [(scenario, kind, shield) for scenario in ('overtake', 'oncoming')
         for kind in ('full', 'limited', 'grid') for shield in (False, True)]


def case_id(scenario, kind, shield):
    """Key of a pinned in-process episode."""
    return f'{scenario}-{kind}-{"shield" if shield else "noshield"}'


def in_process_fingerprint(scenario, kind, shield, seed=SEED):
    """Digest and summary of one greedy in-process episode of the shipped policy."""
    from decision_node.evaluation import observation_params_of
    from decision_node.registry import load_policy
    from highway_gym.envs import HighwayEnv
    from highway_gym.shield import ShieldParams
    policy, _, _ = load_policy(f'{scenario}-{kind}')
    env = HighwayEnv(scenario, kind, shield_params=ShieldParams() if shield else None,
                     observation_params=observation_params_of(policy, kind))
    digest = hashlib.sha256()
    obs, _ = env.reset(seed=seed)
    actions = []
    while True:
        digest.update(np.ascontiguousarray(obs, dtype=np.float64).tobytes())
        valid = env.action_mask()[None] if shield else None
        action = int(policy.act(obs, valid=valid)[0])
        actions.append(action)
        obs, reward, terminated, truncated, info = env.step(action)
        digest.update(np.float64(reward).tobytes() + bytes([action]))
        if terminated or truncated:
            break
    state = env.core.sim.state
    # The vehicle columns that existed when the episodes were pinned (x .. width); the two
    # added later (lateral speed, target lane centre) are zero and the car's y there.
    for array in (state.ego[0], state.vehicles[0][:, :6]):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    return {'digest': digest.hexdigest(), 'steps': len(actions), 'status': int(info['status']),
            'final_ego': [float(v) for v in state.ego[0]]}


def graph_fingerprint(out, domain_id):
    """Decisions and end states of a lockstep ``highway-run`` of two oncoming episodes.

    The decisions (episode, action, greedy action) are digested, to be compared bit for bit;
    the episodes' final ego and car states (the vehicle columns of the pin's time, x ..
    width; see in_process_fingerprint) are kept as numbers, to be compared within
    GRAPH_TOLERANCE_M: the planner node's BLAS calls take other kernels on other processors
    (numpy's OpenBLAS picks them by CPU), which moves the states in their last bits.
    """
    result = subprocess.run(
        [sys.executable, '-m', 'highway_bringup.run', '--out', str(out), '--domain-id',
         str(domain_id), '--no-record', '--no-filmstrip', '--episodes', '2', '--seed',
         str(SEED), '--json'], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / 'summary.json').read_text())
    decisions = [json.loads(line) for line in (out / 'decisions.jsonl').read_text().splitlines()]
    digest = hashlib.sha256(json.dumps([[d['episode'], d['action'], d['greedy']]
                                        for d in decisions]).encode())
    return {'decisions': digest.hexdigest(), 'steps': len(decisions),
            'statuses': [e['status'] for e in summary['results']],
            'final_states': [[float(v) for v in episode['final_ego']]
                             + [float(v) for row in episode['final_vehicles'] for v in row[:6]]
                             for episode in summary['results']]}


def pinned():
    return json.loads(DATA.read_text())


@pytest.mark.parametrize('scenario, kind, shield', CASES,
                         ids=[case_id(*c) for c in CASES])
def test_in_process_episode_is_bit_identical_to_the_pinned_one(scenario, kind, shield):
    expected = pinned()['in_process'][case_id(scenario, kind, shield)]
    assert in_process_fingerprint(scenario, kind, shield) == expected


@pytest.mark.dds
def test_lockstep_graph_run_makes_the_pinned_decisions(tmp_path, domain_id):
    got = graph_fingerprint(tmp_path / 'run', domain_id)
    want = pinned()['graph']
    states = got.pop('final_states'), want.pop('final_states')
    assert got == want
    np.testing.assert_allclose(*states, rtol=0.0, atol=GRAPH_TOLERANCE_M)


def write():
    """Rewrite the pinned fingerprints from the code as it is now."""
    import tempfile
    data = {'seed': SEED, 'in_process': {case_id(*c): in_process_fingerprint(*c)
                                         for c in CASES}}
    with tempfile.TemporaryDirectory() as tmp:
        data['graph'] = graph_fingerprint(pathlib.Path(tmp) / 'run', 97)
    DATA.write_text(json.dumps(data, indent=1) + '\n')
    print(f'wrote {DATA}')


if __name__ == '__main__':
    if sys.argv[1:] != ['--write']:
        sys.exit('usage: python tests/test_pinned.py --write')
    write()
