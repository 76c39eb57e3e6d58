"""Collisions and completion with and without the safety shield, on the oncoming scenario.

For each policy, the same test episodes (seeds 2000000000 + k, as ``highway-evaluate``) are
driven greedily without the shield and with it (the greedy choice restricted to the safe
actions, ``highway_gym.shield``). Policies: the shipped ``oncoming-*`` ones and, where a
reproduction left them in ``runs/reproduce/oncoming-<obs>-s<seed>/best.safetensors``, the best
checkpoint of each training seed. Prints one row per policy and run, and the mean across the
seeds of each observation; ``--json`` writes the rows.
"""

import argparse
import json
import pathlib
import sys
import time

import numpy as np

from decision_node.agent import Policy
from decision_node.evaluation import TEST_SEED_BASE, evaluate_policy
from decision_node.registry import POLICY_DIR
from highway_gym.shield import ShieldParams

OBSERVATIONS = ('full', 'limited', 'grid')


def policies(runs_dir, include_seeds):
    """(label, observation, path) of the shipped policies and the per-seed checkpoints."""
    out = [(f'shipped oncoming-{o}', o, POLICY_DIR / f'oncoming-{o}.safetensors')
           for o in OBSERVATIONS]
    if include_seeds:
        for o in OBSERVATIONS:
            for path in sorted(pathlib.Path(runs_dir).glob(f'oncoming-{o}-s*/best.safetensors')):
                out.append((f'seed {path.parent.name}', o, path))
    return out


def main(argv=None):
    """Run the evaluations and print the table."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--episodes', type=int, default=1000)
    parser.add_argument('--runs-dir', default='runs/reproduce')
    parser.add_argument('--no-seeds', action='store_true', help='shipped policies only')
    parser.add_argument('--horizon-s', type=float, default=ShieldParams.horizon_s)
    parser.add_argument('--commit-s', type=float, default=ShieldParams.commit_s)
    parser.add_argument('--prediction', default=ShieldParams.prediction)
    parser.add_argument('--seed-base', type=int, default=TEST_SEED_BASE,
                        help='episode k uses seed SEED_BASE + k (default: the test seeds)')
    parser.add_argument('--json', type=pathlib.Path)
    args = parser.parse_args(argv)
    params = ShieldParams(horizon_s=args.horizon_s, commit_s=args.commit_s,
                          prediction=args.prediction)
    print(f'shield: {params}; {args.episodes} episodes from seed {args.seed_base}')
    print(f"{'policy':28s} {'obs':8s} {'shield':6s} {'done %':>7s} {'crash %':>8s} "
          f"{'timeout %':>9s} {'v m/s':>6s} {'wall s':>7s}")
    rows = []
    for label, obs, path in policies(args.runs_dir, not args.no_seeds):
        policy = Policy.load(path)
        for shielded in (False, True):
            start = time.perf_counter()
            result, _ = evaluate_policy(policy, 'oncoming', obs, args.episodes, args.seed_base,
                                        shield_params=params if shielded else None)
            wall = time.perf_counter() - start
            row = {'policy': label, 'path': str(path), 'observation': obs,
                   'shield': shielded, 'wall_s': wall, **result.as_dict()}
            rows.append(row)
            print(f"{label:28s} {obs:8s} {'on' if shielded else 'off':6s} "
                  f"{row['completion_pct']:7.1f} {row['collision_pct']:8.1f} "
                  f"{row['timeout_pct']:9.1f} {row['mean_speed_mps']:6.2f} {wall:7.1f}",
                  flush=True)
    for obs in OBSERVATIONS:
        for shielded in (False, True):
            sel = [r for r in rows if r['observation'] == obs and r['shield'] == shielded
                   and r['policy'].startswith('seed')]
            if sel:
                mean = {k: float(np.mean([r[k] for r in sel]))
                        for k in ('completion_pct', 'collision_pct', 'timeout_pct')}
                print(f"{'mean of ' + str(len(sel)) + ' seeds':28s} {obs:8s} "
                      f"{'on' if shielded else 'off':6s} {mean['completion_pct']:7.1f} "
                      f"{mean['collision_pct']:8.1f} {mean['timeout_pct']:9.1f}")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
