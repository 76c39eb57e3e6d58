"""Per-call latency of the planner and the policy, the two calls on a node's hot path.

* Planner: one quintic QP per call, solved by OSQP (``OsqpQuinticPlanner.plan``: update the
  bounds and solve; the problem is built once) and by the closed form (``solve_quintic`` via
  ``plan_batch`` with B = 1), on targets a policy would pick from states of real episodes.
* Policy: the greedy action for one observation through ``Policy.act`` (numpy for the list
  observations, torch for the grid: what the node and the trainer use) and through the raw
  torch module.

Prints p50, p99 and max in microseconds against DESIGN.md's targets (QP solve p99 < 0.5 ms,
policy inference < 0.1 ms). Run it on an otherwise idle machine.
"""

import argparse
import sys
import time

import numpy as np


def _percentiles(samples_s):
    us = np.asarray(samples_s) * 1e6
    return np.percentile(us, 50), np.percentile(us, 99), us.max()


def planner_problems(n, seed=0):
    """Planning problems from the states of rule-driven oncoming episodes, random targets."""
    from decision_node.baselines import RuleBasedPolicy
    from highway_gym.envs import HighwayVecEnv

    env = HighwayVecEnv(64, 'oncoming')
    env.reset(seed=seed)
    rule = RuleBasedPolicy(env.core.scenario, env.core.codec)
    rng = np.random.default_rng(seed)
    problems = []
    while len(problems) < n:
        world = env.core.sim.world()
        _, dy, ddy = env.core.sim.path.evaluate(world.ego_x_m)
        for b in range(world.batch_size):
            d = rng.integers(1, 6)
            lane = rng.integers(0, 2)
            problems.append((world.ego_x_m[b], world.ego_y_m[b], dy[b], ddy[b],
                             world.ego_x_m[b] + world.ego_vx_mps[b] * d, 1.75 + 3.5 * lane,
                             world.ego_vx_mps[b]))
        env.step(rule.act(world))
    return problems[:n]


def main(argv=None):
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--calls', type=int, default=5000)
    args = parser.parse_args(argv)

    import torch

    from decision_node.agent import NetworkSpec, Policy, QNetwork
    from planner_node.osqp_planner import OsqpQuinticPlanner
    from planner_node.quintic import plan_batch

    problems = planner_problems(args.calls)
    planner = OsqpQuinticPlanner()
    plan_batch(*problems[0])
    osqp_s, osqp_total_s, closed_s, feasible = [], [], [], 0
    for prob in problems:
        t = time.perf_counter()
        result = planner.plan(*prob)
        osqp_total_s.append(time.perf_counter() - t)
        osqp_s.append(result.solve_time_s)
        feasible += result.feasible
        t = time.perf_counter()
        plan_batch(*prob)
        closed_s.append(time.perf_counter() - t)
    print(f'planner, {len(problems)} problems from oncoming episodes '
          f'({100.0 * feasible / len(problems):.0f} % feasible):')
    for name, samples in (('OSQP update + solve', osqp_s), ('OSQP plan() call', osqp_total_s),
                          ('closed form plan_batch(B=1)', closed_s)):
        p50, p99, worst = _percentiles(samples)
        print(f'  {name:28s} p50 {p50:7.1f} us  p99 {p99:7.1f} us  max {worst:8.1f} us')
    p99 = _percentiles(osqp_s)[1]
    print(f'  target: QP solve p99 < 500 us: {"met" if p99 < 500 else "not met"}')

    torch.set_num_threads(1)
    print('policy inference, one observation:')
    for shape, label in (((13,), 'list (overtake)'), ((2, 2, 61), 'grid')):
        net = QNetwork(NetworkSpec(shape, 11))
        policy = Policy(net)
        obs = np.zeros(shape, dtype=np.float32)
        timings = {}
        for name, fn in (('Policy.act', lambda: policy.act(obs)),
                         ('torch module', lambda: net(torch.from_numpy(obs[None])))):
            with torch.no_grad():
                for _ in range(200):
                    fn()
                samples = []
                for _ in range(args.calls):
                    t = time.perf_counter()
                    fn()
                    samples.append(time.perf_counter() - t)
            timings[name] = _percentiles(samples)
            p50, p99, worst = timings[name]
            print(f'  {label:16s} {name:12s} p50 {p50:7.1f} us  p99 {p99:7.1f} us  '
                  f'max {worst:8.1f} us')
        print(f'  target {label}: inference < 100 us (Policy.act, p50): '
              f'{"met" if timings["Policy.act"][0] < 100 else "not met"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
