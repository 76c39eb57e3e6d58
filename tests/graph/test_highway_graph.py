"""The node graph drives the highway scenario (lane-changing traffic, a road drawn per episode)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from decision_node.evaluation import observation_params_of
from decision_node.registry import load_policy
from highway_common.world import EpisodeStatus
from highway_gym.envs import HighwayEnv

SEED = 2_000_000_001
POLICY = 'oncoming-limited'
"""A paper policy (4 list slots, 2 lanes): it drives the 3-4 lane road with its own view."""


# Two timing races made this run leave the in-process episode on a busy machine: the first
# tick's fallback command (fixed in 0fe103c) and a command that reached the simulator before
# its tick's path (now asked for again; 0 of 16 runs under 8 busy loops left it, 1 of 14
# before). What was left needed a path to reach the controller 0.5 s after the simulator; the
# run now waits 10 s for a late path (--lockstep-wait). It still needed its rerun once in a
# fresh CI since (2026-12-25; the first attempt's traceback was not kept, which pytest.ini's
# --rerun-show-tracebacks now does), so the project's rerun marker for races on 2 busy cores
# stays; 3 failures in a row are a bug.
@pytest.mark.flaky(reruns=2, reruns_delay=5)
def test_lockstep_highway_graph_reproduces_the_in_process_episode(tmp_path, domain_id):
    out = tmp_path / 'run'
    result = subprocess.run([sys.executable, '-m', 'highway_bringup.run', '--out', str(out),
                             '--domain-id', str(domain_id), '--no-record', '--no-filmstrip',
                             '--scenario', 'highway', '--episodes', '1', '--seed', str(SEED),
                             '--policy', POLICY, '--no-shield', '--json',
                             '--lockstep-wait', '10'],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / 'summary.json').read_text())
    decisions = [json.loads(line) for line in (out / 'decisions.jsonl').read_text().splitlines()]
    policy, _, kind = load_policy(POLICY)
    env = HighwayEnv('highway', kind, observation_params=observation_params_of(policy, kind),
                     fewer_lanes_ok=True)
    obs, _ = env.reset(seed=SEED)
    y0 = env.core.sim.state.vehicles[0, :, 1].copy()
    actions = []
    while True:
        actions.append(int(policy.act(obs)[0]))
        obs, _, terminated, truncated, info = env.step(actions[-1])
        if terminated or truncated:
            break
    st = env.core.sim.state
    changed = st.present[0] & (np.abs(st.vehicles[0, :, 1] - y0) > 1.0)
    assert st.n_lanes[0] >= 3 and changed.any()                  # cars changed lanes
    assert [d['action'] for d in decisions] == actions
    episode = summary['results'][0]
    assert episode['status'] == EpisodeStatus(info['status']).name.lower()
    # The planner node solves each QP with OSQP from a cold start, the in-process step in
    # closed form: over every step of 16 loaded runs the simulator's paths agreed to 2e-12,
    # the ego's state to 4e-14 and the cars' exactly; the decisions, action for action.
    np.testing.assert_allclose(episode['final_ego'], st.ego[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(episode['final_vehicles'], st.vehicles[0], rtol=0, atol=1e-9)
