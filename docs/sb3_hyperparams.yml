# RL-Zoo-style hyperparameters for Stable-Baselines3's DQN on the paper's scenarios
# (docs/rl_libraries.md). The values are the paper's Table II as this repository reads it
# (docs/paper_conformance.md, decision_node/decision_node/config.py): Adam 1e-3, gamma 0.99,
# epsilon 1 -> 0.1 over 150,000 env steps, target sync every 20,000 env steps, batch 32,
# buffer 100,000, three hidden layers of 50 units; 16 environments with one gradient step per
# vector step (one update per 16 env steps, as highway-train), 5,000 env steps before learning,
# gradient norm clip 10. exploration_fraction is 150,000 / n_timesteps.
# Not expressible here: the dueling head and the double-DQN target (SB3's DQN has neither),
# and the reward scale 0.01 of highway-train.
# The observation is an env kwarg: --env-kwargs observation:"'limited'" (the paper's agents).
highway_dqn/Overtake-v0:
  n_timesteps: !!float 4e5
  policy: 'MlpPolicy'
  n_envs: 16
  learning_rate: !!float 1e-3
  gamma: 0.99
  buffer_size: 100000
  batch_size: 32
  learning_starts: 5000
  train_freq: 1
  gradient_steps: 1
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.1
  exploration_fraction: 0.375
  target_update_interval: 20000
  max_grad_norm: 10
  policy_kwargs: 'dict(net_arch=[50, 50, 50])'

highway_dqn/Oncoming-v0:
  n_timesteps: !!float 1.5e6
  policy: 'MlpPolicy'
  n_envs: 16
  learning_rate: !!float 1e-3
  gamma: 0.99
  buffer_size: 100000
  batch_size: 32
  learning_starts: 5000
  train_freq: 1
  gradient_steps: 1
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.1
  exploration_fraction: 0.1
  target_update_interval: 20000
  max_grad_norm: 10
  policy_kwargs: 'dict(net_arch=[50, 50, 50])'
