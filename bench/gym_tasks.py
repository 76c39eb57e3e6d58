#!/usr/bin/env python3
"""The generic path on classic Gymnasium tasks: train each task preset on several seeds.

Every (task, seed) is one ``python -m decision_node.train --env-id TASK --seed S`` run with the
task's own preset (``decision_node/task_presets.py``; extra flags after ``--`` go to every run),
at most ``--jobs`` at a time. Afterwards the run's ``best.safetensors`` (the best periodic
evaluation, 20 episodes on the evaluation seeds) and ``final.safetensors`` are tested greedily
on ``--episodes`` (20) fresh test episodes (``highway-evaluate``'s seeds, run side by side). A
seed meets the goal when its best checkpoint's test return reaches the task's goal (CartPole-v1
475, Acrobot-v1 -100, MountainCar-v0 -110, LunarLander-v3 200); a task when ``--need`` (2) of
its seeds do. Prints one row per run (env steps, wall time, best and final test returns) and
writes them as JSON with ``--json``.

    .venv/bin/python bench/gym_tasks.py                        # CartPole + Acrobot, 3 seeds
    .venv/bin/python bench/gym_tasks.py --tasks Acrobot-v1 --seeds 0 --json out/acro.json
"""

import argparse
from concurrent.futures import ThreadPoolExecutor
import json
import os
from pathlib import Path
import platform
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parents[1]
GOALS = {'CartPole-v1': 475.0, 'Acrobot-v1': -100.0, 'MountainCar-v0': -110.0,
         'LunarLander-v3': 200.0}
"""Greedy mean return that counts as solved (Gymnasium's reward thresholds)."""


def _train(task, seed, root, extra, reuse=False):
    """One training run in a subprocess; returns ``(out_dir, wall s, return code)``.

    With ``reuse``, a run that finished before in ``root`` (its ``<run>.json``) is taken as it
    is, with the wall time it took then.
    """
    out = root / f'{task}-s{seed}'
    record = root / f'{task}-s{seed}.json'
    if reuse and record.exists() and (out / 'final.safetensors').exists():
        done = json.loads(record.read_text())
        return out, done['wall_s'], done['rc']
    cmd = [sys.executable, '-m', 'decision_node.train', '--env-id', task, '--seed', str(seed),
           '--out-dir', str(out), '--overwrite', '--no-progress', *extra]
    t0 = time.perf_counter()
    with open(root / f'{task}-s{seed}.log', 'w') as log:
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO)
    wall_s = time.perf_counter() - t0
    record.write_text(json.dumps({'wall_s': wall_s, 'rc': rc, 'load_after': os.getloadavg()[0]}))
    return out, wall_s, rc


def _test(out, episodes):
    """Test returns of a run's best and final checkpoints, and its best evaluation."""
    from decision_node.agent import Policy
    from decision_node.evaluation import TEST_SEED_BASE, evaluate_env

    row = {}
    for which in ('best', 'final'):
        policy = Policy.load(out / f'{which}.safetensors')
        env_id = policy.metadata['config']['env_id']
        row[f'{which}_test_return'] = evaluate_env(policy, env_id, episodes,
                                                   TEST_SEED_BASE)['mean_return']
        if which == 'best':
            row['best_eval_return'] = policy.metadata['eval']['mean_return']
            row['best_eval_step'] = policy.metadata['eval']['step']
            row['env_steps'] = policy.metadata['config']['total_steps']
    return row


def main(argv=None):
    """Run the tasks and print the table."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--tasks', nargs='+', default=['CartPole-v1', 'Acrobot-v1'],
                        choices=sorted(GOALS), help='env ids (each with its own preset)')
    parser.add_argument('--seeds', nargs='+', type=int, default=[0, 1, 2], help='run seeds')
    parser.add_argument('--jobs', type=int, default=2, help='training runs at a time')
    parser.add_argument('--episodes', type=int, default=20, help='test episodes per checkpoint')
    parser.add_argument('--need', type=int, default=2, help='seeds that must meet the goal')
    parser.add_argument('--root', type=Path, default=REPO / 'out' / 'gym_tasks',
                        help='folder of the runs')
    parser.add_argument('--json', type=Path, help='write the rows as JSON here')
    parser.add_argument('--reuse', action='store_true',
                        help='keep the runs that finished before in --root (their wall time '
                             'as measured then) and train only the others')
    parser.add_argument('extra', nargs='*', help='flags for every run, after --')
    args = parser.parse_args(argv)
    args.root.mkdir(parents=True, exist_ok=True)
    print(f'{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, '
          f'load {os.getloadavg()[0]:.1f}, {args.jobs} runs at a time')
    jobs = [(task, seed) for task in args.tasks for seed in args.seeds]
    with ThreadPoolExecutor(args.jobs) as pool:
        done = list(pool.map(lambda job: _train(*job, args.root, args.extra, args.reuse),
                             jobs))
    rows = []
    for (task, seed), (out, wall_s, rc) in zip(jobs, done):
        row = {'task': task, 'seed': seed, 'wall_s': round(wall_s, 1), 'rc': rc}
        if rc == 0:
            row.update(_test(out, args.episodes))
            row['goal_met'] = row['best_test_return'] >= GOALS[task]
        rows.append(row)
    _print(rows, args)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2) + '\n')
    return 0 if all(r['rc'] == 0 for r in rows) else 1


def _print(rows, args):
    """One row per run and one verdict per task."""
    print(f"{'task':15s} {'seed':>4s} {'steps':>7s} {'wall s':>7s} {'best eval':>9s} "
          f"{'at step':>8s} {'best test':>9s} {'final test':>10s} goal")
    for r in rows:
        if r['rc'] != 0:
            print(f"{r['task']:15s} {r['seed']:4d} failed (exit {r['rc']}), see its log")
            continue
        print(f"{r['task']:15s} {r['seed']:4d} {r['env_steps']:7d} {r['wall_s']:7.1f} "
              f"{r['best_eval_return']:9.1f} {r['best_eval_step']:8d} "
              f"{r['best_test_return']:9.1f} {r['final_test_return']:10.1f} "
              f"{'met' if r['goal_met'] else 'missed'}")
    for task in args.tasks:
        met = sum(bool(r.get('goal_met')) for r in rows if r['task'] == task)
        print(f'{task}: goal {GOALS[task]:g} met by the best checkpoint on {met} of '
              f'{len(args.seeds)} seeds (need {args.need}): '
              f"{'PASS' if met >= args.need else 'FAIL'}")


if __name__ == '__main__':
    sys.exit(main())
