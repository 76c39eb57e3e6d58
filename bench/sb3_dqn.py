#!/usr/bin/env python3
"""Our DQN trainer against Stable-Baselines3's DQN on overtake with the limited view.

Both train for ``--total-steps`` env steps on ``highway_dqn/Overtake-v0`` (limited view) with
the same settings: ``highway-train --preset fast`` with the torch learner, 16 environments,
batch 32 and one gradient step per 16 env steps (:data:`OURS_FLAGS`: the ``fast`` preset
before it moved to 64 environments and the compiled learner, which SB3 cannot match), so:
3 x 50 network, batch 32, a target sync every 2,000 env steps, Adam 1e-3,
gamma 0.99, epsilon 1 -> 0.1 over 150,000 env steps, 5,000 steps before learning, buffer
100,000, gradient norm clip 10, rewards scaled by 0.01). SB3's DQN has no dueling head and no
double target, so it learns a plain DQN with these settings; it steps 16 single
``HighwayEnv`` copies in its ``DummyVecEnv`` (what an SB3 user gets from ``make_vec_env``),
where ours steps the compiled batch. Each side then drives ``--test-episodes`` greedy episodes
on the test seeds of ``highway-evaluate`` (the same batch of episodes for both).

The two run one after the other, each in its own process (``--sb3-python`` runs SB3 under
another interpreter, which must import ``highway_gym`` and ``stable_baselines3``), so they
never share the CPUs; each loads the simulator's compiled kernels before its clock starts.
Figures: wall time of the training (ours includes its periodic evaluations, which SB3 does not
run), env steps/s, and test completion / collision %.

    .venv/bin/python bench/sb3_dqn.py                           # ~3 minutes
    .venv/bin/python bench/sb3_dqn.py --total-steps 100000 --json out/sb3.json
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]
FAST = {'hidden': [50, 50, 50], 'batch_size': 32, 'num_envs': 16, 'train_every': 16,
        'target_update_steps': 2_000, 'learning_rate': 1e-3, 'gamma': 0.99,
        'epsilon_steps': 150_000, 'epsilon_end': 0.1, 'learning_starts': 5_000,
        'buffer_size': 100_000, 'max_grad_norm': 10.0, 'reward_scale': 0.01}
"""The settings both libraries are given (checked against TrainConfig in ours)."""

OURS_FLAGS = ['--preset', 'fast', '--learner', 'torch', '--num-envs', '16', '--batch-size', '32',
              '--train-every', '16']
"""``highway-train``'s flags for :data:`FAST` (the torch learner, as SB3 learns with torch)."""


def _test(act, episodes):
    """Greedy test figures of ``act(obs) -> actions`` on the test seeds (a dict)."""
    from decision_node.evaluation import TEST_SEED_BASE, run_episodes, summarize

    seeds = [TEST_SEED_BASE + k for k in range(episodes)]
    return summarize(run_episodes(act, 'overtake', 'limited', seeds)).as_dict()


def _warm_up():
    """Load (or compile) the simulator's kernels before the clock starts, for both sides."""
    import numpy as np

    _test(lambda obs: np.zeros(len(obs), dtype=np.int64), 1)


def worker_ours(args):
    """Train with highway-train (:data:`OURS_FLAGS`); test the final and the best checkpoint."""
    from decision_node.agent import Policy
    from decision_node.config import config_from_args
    from decision_node.train import train

    out = Path(tempfile.mkdtemp(prefix='sb3_bench_ours_'))
    config = config_from_args([*OURS_FLAGS, '--scenario', 'overtake', '--observation',
                               'limited', '--seed', str(args.seed), '--total-steps',
                               str(args.total_steps), '--out-dir', str(out), '--no-progress'])
    for name, value in FAST.items():
        if name != 'hidden':
            assert getattr(config, name) == value, (name, getattr(config, name), value)
    assert [config.hidden_units] * config.hidden_layers == FAST['hidden']
    _warm_up()
    start = time.perf_counter()
    train(config)
    wall_s = time.perf_counter() - start
    final = Policy.load(out / 'final.safetensors')
    best = Policy.load(out / 'best.safetensors')
    return {'wall_s': wall_s, 'test': _test(final.act, args.test_episodes),
            'test_best': _test(best.act, args.test_episodes)}


def worker_sb3(args):
    """Train SB3's DQN with the same settings; test the final model."""
    import gymnasium as gym
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_util import make_vec_env
    import torch

    import highway_gym  # noqa: F401  (registers highway_dqn/Overtake-v0)

    torch.set_num_threads(1)
    _warm_up()

    def scaled(env):
        return gym.wrappers.TransformReward(env, lambda r: r * FAST['reward_scale'])

    envs = make_vec_env('highway_dqn/Overtake-v0', n_envs=FAST['num_envs'], seed=args.seed,
                        env_kwargs={'observation': 'limited'}, wrapper_class=scaled)
    model = DQN('MlpPolicy', envs, learning_rate=FAST['learning_rate'], gamma=FAST['gamma'],
                buffer_size=FAST['buffer_size'], batch_size=FAST['batch_size'],
                learning_starts=FAST['learning_starts'], train_freq=1, gradient_steps=1,
                target_update_interval=FAST['target_update_steps'],
                exploration_initial_eps=1.0, exploration_final_eps=FAST['epsilon_end'],
                exploration_fraction=min(1.0, FAST['epsilon_steps'] / args.total_steps),
                max_grad_norm=FAST['max_grad_norm'],
                policy_kwargs={'net_arch': FAST['hidden']}, seed=args.seed, device='cpu')
    start = time.perf_counter()
    model.learn(total_timesteps=args.total_steps)
    wall_s = time.perf_counter() - start
    return {'wall_s': wall_s,
            'test': _test(lambda obs: model.predict(obs, deterministic=True)[0],
                          args.test_episodes)}


def _run(python, which, args):
    """One worker in a subprocess; its JSON result."""
    cmd = [python, __file__, '--worker', which, '--seed', str(args.seed), '--total-steps',
           str(args.total_steps), '--test-episodes', str(args.test_episodes)]
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env)
    if done.returncode != 0:
        sys.stderr.write(done.stderr[-3000:])
        raise SystemExit(f'sb3_dqn: the {which} worker failed (exit {done.returncode})')
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None):
    """Run both workers and print the comparison."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--total-steps', type=int, default=150_000, help='env steps each')
    parser.add_argument('--seed', type=int, default=0, help='run seed of both')
    parser.add_argument('--test-episodes', type=int, default=200, help='greedy test episodes')
    parser.add_argument('--sb3-python', default=sys.executable,
                        help="interpreter of SB3's run (default: this one)")
    parser.add_argument('--json', type=Path, help='write the figures as JSON here')
    parser.add_argument('--worker', choices=['ours', 'sb3'], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        result = (worker_ours if args.worker == 'ours' else worker_sb3)(args)
        print(json.dumps(result))
        return 0
    print(f'{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; '
          f'{args.total_steps:,} env steps each, seed {args.seed}')
    rows = {'ours': _run(sys.executable, 'ours', args), 'sb3': _run(args.sb3_python, 'sb3', args)}
    print(f"{'trainer':28s} {'wall s':>7s} {'env steps/s':>11s} {'test done %':>11s} "
          f"{'crash %':>8s}")
    for name, label in (('ours', 'highway-train (final)'), ('sb3', 'Stable-Baselines3 DQN')):
        r = rows[name]
        r['sps'] = args.total_steps / r['wall_s']
        print(f"{label:28s} {r['wall_s']:7.1f} {r['sps']:11,.0f} "
              f"{r['test']['completion_pct']:11.1f} {r['test']['collision_pct']:8.1f}")
    best = rows['ours']['test_best']
    print(f"{'highway-train (best)':28s} {'':7s} {'':11s} {best['completion_pct']:11.1f} "
          f"{best['collision_pct']:8.1f}")
    print(f"ratio of env steps/s: {rows['ours']['sps'] / rows['sb3']['sps']:.1f}x")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(dict(rows, steps=args.total_steps, seed=args.seed),
                                        indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
