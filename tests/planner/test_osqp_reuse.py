"""One OSQP solver object, reused over thousands of driven replans, decides as a fresh one.

OSQP adapts its step size rho while it solves and, with warm starting, starts from the last
solution; a long-lived solver that kept both ran some feasible problems to its iteration limit
and reported them infeasible. The planner resets both before each solve; this test replays
the replanning problems of driven episodes (the shipped agent's targets and random ones)
through one solver and compares every answer with the closed form.
"""

import numpy as np

from highway_common.path import eval_quintic
from highway_common.world import EGO_VX, EGO_X, EGO_Y
from highway_gym.envs import HighwayEnv
from planner_node.osqp_planner import OsqpQuinticPlanner
from planner_node.quintic import PlannerParams, plan_batch

N_PROBLEMS = 5_000


def driven_problems(n, seed=0):
    """Planner inputs (x0, y0, y'0, y''0, x_T, y_T, v) of n replans along driven episodes."""
    rng = np.random.default_rng(seed)
    env = HighwayEnv('oncoming', 'full')
    codec, lane_w = env.core.codec, env.core.scenario.lane_width_m
    problems = []
    episode = 0
    env.reset(seed=1_500_000_000 + episode)
    while len(problems) < n:
        sim = env.core.sim
        ego, path = sim.state.ego[0], sim.path
        if rng.random() < 0.5:
            action = int(rng.integers(codec.n_actions - 1))
            x0, y0, v = ego[EGO_X], ego[EGO_Y], ego[EGO_VX]
            _, dy, ddy = eval_quintic(x0, path.x0_m[0], path.length_m[0], path.y0_m[0],
                                      path.coeffs[0])
            x_t, y_t, _ = codec.target(action, x0, v, lane_w)
            problems.append((x0, y0, dy, ddy, float(x_t), float(y_t), v))
        else:
            action = codec.keep_action
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            episode += 1
            env.reset(seed=1_500_000_000 + episode)
    return np.array(problems)


def test_one_solver_over_thousands_of_replans_agrees_with_the_closed_form():
    problems = driven_problems(N_PROBLEMS)
    params = PlannerParams()
    planner = OsqpQuinticPlanner(params)
    closed, feasible = plan_batch(*problems.T, params=params)
    disagree, worst = [], 0.0
    s = np.linspace(0.0, 1.0, 33)
    for k, problem in enumerate(problems):
        result = planner.plan(*problem)
        if result.feasible != bool(feasible[k]):
            disagree.append((k, result.status))
        elif result.feasible:
            x = closed.x0_m[k] + closed.length_m[k] * s
            y_osqp = result.path.evaluate(x[None, :])[0][0]
            y_closed = closed.take(k).evaluate(x[None, :])[0][0]
            worst = max(worst, float(np.max(np.abs(y_osqp - y_closed))))
    assert not disagree, f'{len(disagree)} of {N_PROBLEMS} decisions differ: {disagree[:5]}'
    assert feasible.sum() > N_PROBLEMS // 4 and (~feasible).sum() > 100   # both kinds occur
    assert worst < 1e-6, worst


def test_absurd_targets_are_infeasible_not_an_error():
    planner = OsqpQuinticPlanner()
    for x_target in (1.3407807929942597e+154, 1e6):
        result = planner.plan(0.0, 1.75, 0.0, 0.0, x_target, 5.25, 30.0)
        assert not result.feasible and result.status == 'too_long'
