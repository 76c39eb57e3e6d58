"""The corridor constraint: a replan never swings the path past the lanes it joins."""

import numpy as np

from planner_node.osqp_planner import OsqpQuinticPlanner
from planner_node.quintic import PlannerParams, plan_batch


def test_aborted_lane_change_stays_in_the_corridor():
    # Half-way into a change to the left lane (y = 3.5, moving left at 1.5 m/s at 30 m/s),
    # the target goes back to the right lane: the path turns round without passing y_T - 0.5.
    v = 30.0
    args = dict(x0_m=0.0, y0_m=3.5, dy0=1.5 / v, ddy0_pm=0.0, x_target_m=3 * v,
                y_target_m=1.75, v_mps=v)
    params = PlannerParams()
    path, feasible = plan_batch(**args, params=params)
    assert feasible[0]
    x = np.linspace(0.0, 3 * v, 400)[None, :]
    y, _, _ = path.evaluate(x)
    # The corridor is enforced at the collocation points; between them it may be exceeded by
    # a few millimetres.
    assert y.max() <= 3.5 + params.overshoot_m + 0.01
    assert y.min() >= 1.75 - params.overshoot_m - 0.01
    # Without the corridor the same replan swings further left first.
    free, _ = plan_batch(**args, params=PlannerParams(overshoot_m=1e6))
    assert free.evaluate(x)[0].max() > y.max() + 0.01
    result = OsqpQuinticPlanner(params).plan(**args)
    assert result.feasible
    np.testing.assert_allclose(result.path.coeffs, path.coeffs, atol=1e-6)


def test_replan_that_must_leave_the_road_is_infeasible():
    # Moving left at 3 m/s in the left lane, a short target in the same lane would need to
    # overshoot by more than the corridor allows: rejected, so the caller keeps its path.
    v = 30.0
    args = dict(x0_m=0.0, y0_m=5.25, dy0=3.0 / v, ddy0_pm=0.0, x_target_m=1.2 * v,
                y_target_m=5.25, v_mps=v)
    assert not plan_batch(**args)[1][0]
    assert not OsqpQuinticPlanner().plan(**args).feasible
