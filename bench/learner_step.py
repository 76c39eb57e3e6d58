"""Cost of one TD update, torch learner against numba learner, and of one acting call.

Fills a replay buffer with random transitions of the overtake/limited shapes (13 features, 11
actions, the Table II network 3 x 50 with the dueling head; ``--grid``: the overtake grid,
2 x 2 x 61, through the CNN encoder), then times ``learn`` of each learner (double-DQN
target, Huber loss, clip, Adam) at each ``--batch-sizes`` entry and the Q-values of
``--act-batch`` observations (the torch policy's numpy copy, torch itself for the grid, and
the compiled forward pass). Each figure is the median of ``--repeats`` timed runs of
``--seconds``; the load average is printed with them, as the figures are wall-clock ones.
"""

import argparse
import os
import sys
import time

import numpy as np


def timed(fn, seconds, repeats):
    """Median seconds per call of ``fn`` over ``repeats`` runs of about ``seconds``."""
    fn()                                              # warm up (and compile)
    per_call = []
    for _ in range(repeats):
        calls, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            fn()
            calls += 1
        per_call.append((time.perf_counter() - start) / calls)
    return float(np.median(per_call))


def main(argv=None):
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--batch-sizes', type=int, nargs='+', default=[32, 128, 256])
    parser.add_argument('--act-batch', type=int, default=64)
    parser.add_argument('--seconds', type=float, default=1.0)
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--grid', action='store_true',
                        help='the grid observation (2 x 2 x 61) and its CNN encoder')
    args = parser.parse_args(argv)

    import torch

    from decision_node.agent import NetworkSpec
    from decision_node.buffers import ReplayBuffer
    from decision_node.config import TrainConfig
    from decision_node.fast_learner import NumbaLearner
    from decision_node.td import make_learner

    torch.set_num_threads(1)
    shape = (2, 2, 61) if args.grid else (13,)
    spec, n = NetworkSpec(shape, 11), 20_000 if args.grid else 50_000
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(n, shape, None)
    buffer.add(rng.normal(size=(n, *shape)).astype(np.float32), rng.integers(0, 11, n),
               rng.normal(size=n).astype(np.float32),
               rng.normal(size=(n, *shape)).astype(np.float32), np.zeros(n, np.float32))
    learners = {'torch': make_learner(spec, 1e-3), 'numba': NumbaLearner(spec, 1e-3)}
    encoder = 'the CNN encoder of the grid (2 x 2 x 61)' if args.grid else '13 features'
    print(f'load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs); network: '
          f'{encoder} -> 3 x 50 -> dueling head of 11 actions')
    for batch in args.batch_sizes:
        config = TrainConfig(batch_size=batch)
        cost = {name: timed(lambda lr=lr: lr.learn(buffer, 1, rng, config, 1e-3),
                            args.seconds, args.repeats)
                for name, lr in learners.items()}
        print(f'TD update, batch {batch}: torch {cost["torch"] * 1e6:,.0f} us, numba '
              f'{cost["numba"] * 1e6:,.0f} us ({cost["torch"] / cost["numba"]:.1f} x)')
    obs = rng.normal(size=(args.act_batch, *shape)).astype(np.float32)
    policies = {name: lr.policy() for name, lr in learners.items()}
    cost = {name: timed(lambda p=p: p.q_values(obs), args.seconds, args.repeats)
            for name, p in policies.items()}
    reference = 'torch policy' if args.grid else 'numpy copy'
    print(f'Q-values of {args.act_batch} observations: {reference} {cost["torch"] * 1e6:,.1f} '
          f'us, compiled {cost["numba"] * 1e6:,.1f} us')
    print(f'load average after: {os.getloadavg()[0]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
