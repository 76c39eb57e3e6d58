"""Presets for small Gymnasium tasks, like RL Zoo's hyperparameter files: one per env id.

``highway-train --env-id CartPole-v1`` picks ``TASK_PRESETS['CartPole-v1']`` by itself (a
``--preset`` given wins; ``--preset CartPole-v1`` alone trains that task). Each preset is a set
of :class:`~decision_node.config.TrainConfig` overrides sized for 100,000 env steps.

Table II's values are for the highway scenarios; on a classic task they fail for two reasons
that the logged mean Q shows. The target network bootstraps one step per sync, so after ``k``
syncs a Q-value can hold at most ``(1 - gamma^k) / (1 - gamma)`` rewards of 1: with 20,000 env
steps between syncs, 100,000 env steps give 5 syncs and Q <= 4.9, which cannot tell a pole
about to fall from one that stands for 500 steps. And Table II's 150,000 steps of epsilon
decay leave epsilon at 0.40 after 100,000 steps. The presets count the target interval so
that each sync follows about 100 gradient steps (a few hundred syncs per run), finish the
exploration within the first fifth of the run, start learning after 1,000 steps, learn from
unscaled rewards and use RL Zoo's wider 2 x 256 network; the per-task values and their
measured effect are in docs/paper_conformance.md and docs/benchmarks.md.
"""

_CLASSIC = {
    'total_steps': 100_000, 'num_envs': 4, 'hidden_units': 256, 'hidden_layers': 2,
    'reward_scale': 1.0, 'learning_starts': 1_000, 'eval_every': 5_000, 'eval_episodes': 20,
    'checkpoint_every': 100_000,
}
"""What every classic-task preset shares: the budget, the network, unscaled rewards, and a
cheap vectorised evaluation of 20 episodes every 5,000 env steps (the best one is kept)."""

TASK_PRESETS = {
    'CartPole-v1': {
        'env_id': 'CartPole-v1', **_CLASSIC, 'learning_rate': 2.3e-3,
        'learning_rate_end': 1e-4, 'batch_size': 64, 'buffer_size': 100_000,
        'train_every': 2, 'target_update_steps': 256, 'epsilon_steps': 16_000,
        'epsilon_end': 0.04,
    },
    'Acrobot-v1': {
        'env_id': 'Acrobot-v1', **_CLASSIC, 'learning_rate': 6.3e-4, 'batch_size': 128,
        'buffer_size': 50_000, 'train_every': 4, 'target_update_steps': 400,
        'epsilon_steps': 12_000, 'epsilon_end': 0.1,
    },
    'MountainCar-v0': {
        'env_id': 'MountainCar-v0', **_CLASSIC, 'total_steps': 120_000, 'learning_rate': 4e-3,
        'gamma': 0.98, 'batch_size': 128, 'buffer_size': 10_000, 'train_every': 2,
        'target_update_steps': 600, 'epsilon_steps': 24_000, 'epsilon_end': 0.07,
    },
    'LunarLander-v3': {
        'env_id': 'LunarLander-v3', **_CLASSIC, 'learning_rate': 6.3e-4, 'batch_size': 128,
        'buffer_size': 50_000, 'train_every': 4, 'target_update_steps': 400,
        'epsilon_steps': 12_000, 'epsilon_end': 0.1,
    },
}
"""TrainConfig overrides per Gymnasium env id. LunarLander-v3 needs Gymnasium's box2d extra
(``Box2D==2.3.10``, in requirements.txt)."""


def task_preset(env_id):
    """The name of the preset for ``env_id`` (the id itself), or None if it has none."""
    return env_id if env_id in TASK_PRESETS else None
