"""Cost of the safety shield per decision: ``Shield.mask`` at batch 1 and batch 16.

The states come from rule-driven oncoming episodes (the rule pulls out, passes and returns,
so the scenes include lane changes and oncoming cars close by). Each call checks all 11
actions of every environment of the batch, with the default ``ShieldParams`` (commit 2 s,
horizon 8 s, 0.2 s steps) unless told otherwise. Prints p50, p99 and mean in microseconds per
call and the mean per environment. Run it on an otherwise idle machine.
"""

import argparse
import sys
import time

import numpy as np

from decision_node.baselines import RuleBasedPolicy
from highway_gym.envs import HighwayVecEnv
from highway_gym.shield import Shield, ShieldParams


def states(n_envs, n_steps, seed=0):
    """(world, path) snapshots of rule-driven oncoming episodes, one per step."""
    env = HighwayVecEnv(n_envs, 'oncoming')
    env.reset(seed=seed)
    rule = RuleBasedPolicy(env.core.scenario, env.core.codec)
    out = []
    for _ in range(n_steps):
        world = env.core.sim.world()
        out.append((world.take(np.arange(n_envs)), env.core.sim.path.take(np.arange(n_envs))))
        env.step(rule.act(world))
    return out


def main(argv=None):
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--calls', type=int, default=3000)
    parser.add_argument('--batch-sizes', type=int, nargs='+', default=[1, 16])
    parser.add_argument('--horizon-s', type=float, default=ShieldParams.horizon_s)
    parser.add_argument('--commit-s', type=float, default=ShieldParams.commit_s)
    args = parser.parse_args(argv)
    env = HighwayVecEnv(1, 'oncoming')
    params = ShieldParams(horizon_s=args.horizon_s, commit_s=args.commit_s)
    shield = Shield(env.core.scenario, shield_params=params)
    print(f'shield: {params}')
    print(f"{'batch':>5s} {'p50 us':>9s} {'p99 us':>9s} {'mean us':>9s} {'mean us/env':>12s}")
    for b in args.batch_sizes:
        snaps = states(b, 300)
        shield.mask(*snaps[0])                     # compile (or load the cache)
        samples = []
        for k in range(args.calls):
            world, path = snaps[k % len(snaps)]
            start = time.perf_counter()
            shield.mask(world, path)
            samples.append(time.perf_counter() - start)
        us = np.asarray(samples) * 1e6
        print(f'{b:5d} {np.percentile(us, 50):9.1f} {np.percentile(us, 99):9.1f} '
              f'{us.mean():9.1f} {us.mean() / b:12.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
