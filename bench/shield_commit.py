"""The shield's commitment time against its collisions and completion, on the trained agents.

Every best checkpoint of ``runs/shielded/`` (trained with the shield) and ``runs/reproduce/``
(the paper's agents) drives the 1000 test episodes of the oncoming scenario with
``ShieldParams(commit_s=..., horizon_s=...)``; prints completion / collision / timeout % per
agent. Two processes. The figures of docs/results.md ("A 4 s commitment") come from
``python bench/shield_commit.py --commit-s 4``.
"""

import argparse
from multiprocessing import Pool
import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')


def evaluate(job):
    """Drive one agent: (path, commit_s, horizon_s, episodes) -> (path, done, crash, timeout %)."""
    import torch
    torch.set_num_threads(1)
    from decision_node.agent import Policy
    from decision_node.evaluation import TEST_SEED_BASE, evaluate_policy
    from highway_gym.shield import ShieldParams
    path, commit, horizon, episodes = job
    policy = Policy.load(path)
    result, _ = evaluate_policy(policy, 'oncoming', policy.metadata['config']['observation'],
                                episodes, TEST_SEED_BASE, None,
                                ShieldParams(commit_s=commit, horizon_s=horizon))
    return path, result.completion_pct, result.collision_pct, result.timeout_pct


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--commit-s', type=float, default=4.0)
    parser.add_argument('--horizon-s', type=float, default=8.0)
    parser.add_argument('--episodes', type=int, default=1000)
    args = parser.parse_args()
    paths = [f'runs/{group}/oncoming-{obs}-s{seed}/best.safetensors'
             for group in ('shielded', 'reproduce') for obs in ('full', 'limited', 'grid')
             for seed in (0, 1, 2)]
    paths = [p for p in paths if os.path.exists(p)]
    if not paths:
        raise SystemExit('no checkpoints in runs/shielded or runs/reproduce: train them first')
    jobs = [(p, args.commit_s, args.horizon_s, args.episodes) for p in paths]
    print(f'commit {args.commit_s} s, horizon {args.horizon_s} s, {args.episodes} episodes')
    with Pool(2) as pool:
        for path, done, crash, timeout in pool.imap(evaluate, jobs):
            print(f'{path:55s} completion {done:5.1f} %  collision {crash:4.1f} %  '
                  f'timeout {timeout:4.1f} %', flush=True)


if __name__ == '__main__':
    main()
