"""Gymnasium environments: registration, check_env, spaces, autoreset, infeasible targets."""

import warnings

import gymnasium as gym
from gymnasium.utils.env_checker import check_env
import numpy as np
import pytest

from decision_node.baselines import RuleBasedPolicy
from highway_common.scenarios import get_scenario
from highway_common.world import EpisodeStatus
from highway_gym import ENV_IDS
from highway_gym.envs import HighwayEnv, HighwayVecEnv


@pytest.mark.parametrize('scenario', sorted(ENV_IDS))
@pytest.mark.parametrize('observation', ['full', 'limited', 'grid'])
def test_check_env_passes(scenario, observation):
    env = gym.make(ENV_IDS[scenario], observation=observation, render_mode='rgb_array')
    with warnings.catch_warnings():
        # The list observations are unbounded (distances in units of 150 m), by design.
        warnings.filterwarnings('ignore', message='.*Box observation space (min|max)imum')
        check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    # Eq. 5: L * D_max + 1 actions, L the scenario's most lanes (2 for the paper's).
    assert env.action_space.n == get_scenario(scenario).max_lanes * 5 + 1
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    # The frame shows the red ego somewhere.
    assert np.any(np.all(frame == (220, 40, 40), axis=2))


def test_make_vec_uses_the_batched_env():
    envs = gym.make_vec(ENV_IDS['oncoming'], num_envs=4, vectorization_mode='vector_entry_point',
                        observation='grid')
    assert isinstance(envs.unwrapped, HighwayVecEnv)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (4, 2, 2, 61)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert reward.shape == (4,) and terminated.dtype == bool and 'status' in info


def test_scenario_overrides_reach_the_simulator():
    env = HighwayEnv('overtake', scenario_overrides={'n_slow': 3, 'max_duration_s': 10.0})
    obs, _ = env.reset(seed=0)
    assert env.core.sim.world().n_vehicles == 3
    steps = 0
    truncated = terminated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(env.core.codec.keep_action)
        steps += 1
    assert steps == 50 and truncated and info['status'] == EpisodeStatus.TIMEOUT


def test_infeasible_target_keeps_the_current_path():
    env = HighwayEnv('overtake')
    env.reset(seed=0)
    codec = env.core.codec
    # A full lane change within 1 s at 120 km/h needs ~20 m/s^2 of lateral acceleration.
    _, _, _, _, info = env.step(int(codec.encode(1, 1)))
    assert info['infeasible']
    assert env.core.sim.world().target_y_m[0] == pytest.approx(1.75)
    # Over 3 s it is feasible and the target moves to lane 1.
    _, _, _, _, info = env.step(int(codec.encode(1, 3)))
    assert not info['infeasible']
    assert env.core.sim.world().target_y_m[0] == pytest.approx(5.25)


def test_same_step_autoreset_reports_the_final_observation():
    env = HighwayVecEnv(3, 'overtake', scenario_overrides={'max_duration_s': 2.0})
    env.reset(seed=[5, 6, 7])
    keep = np.full(3, env.core.codec.keep_action)
    for _ in range(9):
        obs, _, _, truncated, info = env.step(keep)
        assert not truncated.any()
    obs, _, _, truncated, info = env.step(keep)           # step 10 = 2 s: all time out
    assert truncated.all() and info['_final_obs'].all()
    assert np.all(info['episode']['l'] == 10)
    # The returned observation is that of the new episode, the final one is in the info.
    fresh = HighwayVecEnv(3, 'overtake')
    fresh.reset(seed=[5, 6, 7])
    assert not np.allclose(info['final_obs'], obs)
    assert np.all(env.core.sim.world().step == 0)


def test_actions_are_validated():
    env = HighwayVecEnv(2, 'overtake')
    env.reset(seed=0)
    with pytest.raises(ValueError, match='actions must be in'):
        env.step(np.array([0, 11]))
    with pytest.raises(ValueError, match='expected 2 actions'):
        env.step(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match='integers'):
        env.step(np.array([0.5, 1.0]))


@pytest.mark.parametrize('scenario, min_completed, max_collided', [('overtake', 0.98, 0.0),
                                                                     ('oncoming', 0.85, 0.02)])
def test_scenarios_are_solvable_by_the_rule_based_driver(scenario, min_completed,
                                                          max_collided):
    # The scenarios can be solved with the action set: a hand-written rule passes the slow
    # cars, waits for gaps in the oncoming traffic and returns (100 fresh seeds).
    n = 100
    env = HighwayVecEnv(n, scenario)
    env.reset(seed=10_000)
    policy = RuleBasedPolicy(env.core.scenario, env.core.codec)
    final = np.full(n, -1)
    while np.any(final < 0):
        _, _, terminated, truncated, info = env.step(policy.act(env.core.sim.world()))
        first = (terminated | truncated) & (final < 0)
        final[first] = info['status'][first]
    assert np.mean(final == EpisodeStatus.COMPLETED) >= min_completed
    assert np.mean(final == EpisodeStatus.COLLISION) <= max_collided
    assert not np.any(final == EpisodeStatus.OFF_ROAD)
