"""The environment of the decision maker: observations, reward, actions, shield, Gymnasium envs.

Importing the package registers the Gymnasium environments ``highway_dqn/Overtake-v0`` and
``highway_dqn/Oncoming-v0`` (single: ``gymnasium.make``, batched: ``gymnasium.make_vec``).
Both take ``observation='full' | 'limited' | 'grid'`` and ``scenario_overrides={...}``.
"""

import gymnasium

ENV_IDS = {'overtake': 'highway_dqn/Overtake-v0', 'oncoming': 'highway_dqn/Oncoming-v0'}
"""Gymnasium ids of the built-in scenarios."""

for _scenario, _env_id in ENV_IDS.items():
    if _env_id not in gymnasium.registry:
        gymnasium.register(
            id=_env_id,
            entry_point='highway_gym.envs:HighwayEnv',
            vector_entry_point='highway_gym.envs:HighwayVecEnv',
            kwargs={'scenario': _scenario},
        )
