"""The environment of the decision maker: observations, reward, actions, shield, Gymnasium envs.

Importing the package registers the Gymnasium environments ``highway_dqn/Overtake-v0``,
``highway_dqn/Oncoming-v0`` (the paper's), ``highway_dqn/Highway-v0`` and
``highway_dqn/Mixed-v0`` (single: ``gymnasium.make``, batched: ``gymnasium.make_vec``). All
take ``observation='full' | 'limited' | 'grid'`` and ``scenario_overrides={...}`` (ranges as
2-item lists).

Each spec's ``max_episode_steps`` is its scenario's ``max_steps`` (70 s at 5 Hz: 350 decision
steps). The environment ends the episode itself at that step (``truncated``, status
``TIMEOUT``, ``info['episode']``); the ``TimeLimit`` that ``gymnasium.make`` adds fires on the
same step, so an episode is truncated once. See ``docs/rl_libraries.md``.
"""

import gymnasium

from highway_common.scenarios import get_scenario

ENV_IDS = {'overtake': 'highway_dqn/Overtake-v0', 'oncoming': 'highway_dqn/Oncoming-v0',
           'highway': 'highway_dqn/Highway-v0', 'mixed': 'highway_dqn/Mixed-v0'}
"""Gymnasium ids of the built-in scenarios."""

for _scenario, _env_id in ENV_IDS.items():
    if _env_id not in gymnasium.registry:
        gymnasium.register(
            id=_env_id,
            entry_point='highway_gym.envs:HighwayEnv',
            vector_entry_point='highway_gym.envs:HighwayVecEnv',
            max_episode_steps=get_scenario(_scenario).max_steps,
            kwargs={'scenario': _scenario},
        )
