# highway-sweep docs/sweep_overtake_limited.yaml --out runs/sweeps/overtake-limited
# The sweep of docs/sweeps.md: 3 fields x 16 trials x 2 seeds, short runs of the fast preset
# on the torch learner with 16 environments and batch 32 (the fast preset when the sweep was
# measured; today's fast preset steps 64 environments on the compiled learner).
preset: fast
base:
  learner: torch
  num_envs: 16
  batch_size: 32
  train_every: 16
  scenario: overtake
  observation: limited
  total_steps: 60000
  eval_every: 5000
  eval_episodes: 50
  checkpoint_every: 60000
space:
  learning_rate: {loguniform: [1.0e-4, 3.0e-3]}
  target_update_steps: {logint: [500, 8000]}
  n_step: {choice: [1, 3, 5]}
seeds: [0, 1]
objective: completion_minus_collisions
num_samples: 16
scheduler: asha
grace_steps: 15000
reduction_factor: 2
startup_trials: 5
