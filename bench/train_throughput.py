"""Training throughput and time to a solved overtake, measured on this machine.

Trains one agent (``--preset fast``, default overtake with the limited view) for
``--total-steps`` env steps and prints env steps/s including learning, acting and the periodic
evaluations, and the wall time from the start to the first evaluation at 100 % completion.
Run it on an otherwise idle machine: the figures are wall-clock figures.
"""

import argparse
import csv
import pathlib
import shutil
import sys
import tempfile
import time

TARGET_SPS = 5_000
TARGET_SOLVE_S = 300


def main(argv=None):
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--scenario', default='overtake', choices=['overtake', 'oncoming'])
    parser.add_argument('--observation', default='limited',
                        choices=['full', 'limited', 'grid'])
    parser.add_argument('--total-steps', type=int, default=300_000)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)

    from decision_node.config import config_from_args
    from decision_node.train import train

    out = pathlib.Path(tempfile.mkdtemp(prefix='train_bench_'))
    config = config_from_args(['--preset', 'fast', '--scenario', args.scenario,
                               '--observation', args.observation, '--seed', str(args.seed),
                               '--total-steps', str(args.total_steps), '--out-dir', str(out),
                               '--no-progress'])
    start = time.perf_counter()
    train(config)
    wall = time.perf_counter() - start
    with open(out / 'progress.csv') as f:
        rows = list(csv.DictReader(f))
    solved = [r for r in rows if float(r['eval/completion_pct']) >= 100.0]
    sps = args.total_steps / wall
    print(f'training {args.scenario}/{args.observation}, seed {args.seed}, preset fast: '
          f'{args.total_steps:,} env steps in {wall:.1f} s')
    print(f'  env steps/s including learning and evaluation: {sps:,.0f} '
          f'(target >= {TARGET_SPS:,}: {"met" if sps >= TARGET_SPS else "not met"})')
    print(f'  last logged env steps/s (charts/sps): {float(rows[-1]["charts/sps"]):,.0f}')
    if solved:
        first = solved[0]
        t = float(first['wall_s'])
        print(f'  first evaluation at 100 % completion: step {int(first["step"]):,}, '
              f'{t:.1f} s into the training loop (target < {TARGET_SOLVE_S} s: '
              f'{"met" if t < TARGET_SOLVE_S else "not met"})')
    else:
        print('  no evaluation reached 100 % completion')
    shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
