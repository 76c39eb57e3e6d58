"""Training throughput and time to a solved overtake, measured on this machine.

Trains one agent per ``--seeds`` entry (``--preset fast``, default overtake with the limited
view) for ``--total-steps`` env steps and prints, per seed, env steps/s including learning,
acting and the periodic evaluations, and the wall time from the start of the training loop
to the first evaluation at 100 % completion. Any further arguments are ``highway-train``
flags (``--learner numba --num-envs 64``). The load average of the machine is printed with
each run: the figures are wall-clock figures, and only those of an idle machine compare.
"""

import argparse
import csv
import os
import pathlib
import shutil
import sys
import tempfile
import time

TARGET_SPS = 50_000
TARGET_GRID_SPS = 10_000
TARGET_SOLVE_S = 30


def run_one(args, seed, extra):
    """Train one seed; returns (env steps/s, seconds to the first 100 % evaluation or None)."""
    from decision_node.config import config_from_args
    from decision_node.train import train

    out = pathlib.Path(tempfile.mkdtemp(prefix='train_bench_'))
    config = config_from_args(['--preset', args.preset, '--scenario', args.scenario,
                               '--observation', args.observation, '--seed', str(seed),
                               '--total-steps', str(args.total_steps), '--out-dir', str(out),
                               '--no-progress', *extra])
    load = os.getloadavg()[0]
    start = time.perf_counter()
    train(config)
    wall = time.perf_counter() - start
    with open(out / 'progress.csv') as f:
        rows = list(csv.DictReader(f))
    shutil.rmtree(out, ignore_errors=True)
    solved = [r for r in rows if float(r['eval/completion_pct'] or 0) >= 100.0]
    sps = args.total_steps / wall
    target = TARGET_GRID_SPS if args.observation == 'grid' else TARGET_SPS
    print(f'seed {seed}: {args.total_steps:,} env steps in {wall:.1f} s (load average '
          f'{load:.2f} before, {os.getloadavg()[0]:.2f} after; {os.cpu_count()} CPUs)')
    print(f'  env steps/s including learning, acting and evaluation: {sps:,.0f} '
          f'(target >= {target:,}: {"met" if sps >= target else "not met"})')
    print(f'  last logged env steps/s (charts/sps): {float(rows[-1]["charts/sps"]):,.0f}')
    if not solved:
        print('  no evaluation reached 100 % completion')
        return sps, None
    t = float(solved[0]['wall_s'])
    print(f'  first evaluation at 100 % completion: step {int(solved[0]["step"]):,}, '
          f'{t:.1f} s into the training loop (target < {TARGET_SOLVE_S} s: '
          f'{"met" if t < TARGET_SOLVE_S else "not met"})')
    return sps, t


def main(argv=None):
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--scenario', default='overtake', choices=['overtake', 'oncoming'])
    parser.add_argument('--observation', default='limited',
                        choices=['full', 'limited', 'grid'])
    parser.add_argument('--preset', default='fast')
    parser.add_argument('--total-steps', type=int, default=300_000)
    parser.add_argument('--seeds', type=int, nargs='+', default=[0])
    args, extra = parser.parse_known_args(argv)
    print(f'training {args.scenario}/{args.observation}, preset {args.preset}, flags '
          f'{" ".join(extra) or "(none)"}')
    results = [run_one(args, seed, extra) for seed in args.seeds]
    if len(results) > 1:
        rates = sorted(r[0] for r in results)
        times = [r[1] for r in results]
        solved = [t for t in times if t is not None]
        print(f'{len(results)} seeds: env steps/s {rates[0]:,.0f} - {rates[-1]:,.0f}; first '
              f'100 % evaluation in {len(solved)} of {len(results)} seeds, at '
              + ', '.join('never' if t is None else f'{t:.1f} s' for t in times))
    return 0


if __name__ == '__main__':
    sys.exit(main())
