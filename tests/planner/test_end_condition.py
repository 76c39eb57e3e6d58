"""The zero-curvature path end (the paper's six boundary conditions) in both solvers."""

import numpy as np
import pytest

from planner_node.osqp_planner import OsqpQuinticPlanner, equality_matrix
from planner_node.quintic import PlannerParams, plan_batch

ZERO = PlannerParams(end_condition='zero_curvature')
V_TOP = 120.0 / 3.6


def six_condition_quintic(y0, dy0, ddy0, y_t, length):
    """The quintic of the six conditions, solved as a 6x6 linear system (no planner code)."""
    k = np.arange(6)
    e = np.zeros((6, 6))
    e[0, 0], e[1, 1], e[2, 2] = 1.0, 1.0, 2.0   # q(0), q'(0), q''(0)
    e[3], e[4], e[5] = 1.0, k, k * (k - 1)      # q(1), q'(1), q''(1)
    b = np.array([0.0, dy0 * length, ddy0 * length**2, y_t - y0, 0.0, 0.0])
    return np.linalg.solve(e, b)


def derivatives(c, s):
    """q, q', q'' of the monomial coefficients c at s."""
    k = np.arange(6)
    q = np.sum(c * s**k)
    dq = np.sum(c[1:] * k[1:] * s ** (k[1:] - 1))
    ddq = np.sum(c[2:] * k[2:] * (k[2:] - 1) * s ** (k[2:] - 2))
    return q, dq, ddq


def random_problems(n, seed=0):
    """Plausible replans: speed, distance factor, lateral state, a lane-centre target."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(5.0, V_TOP, n)
    return dict(x0_m=rng.uniform(-100.0, 100.0, n), y0_m=rng.uniform(1.0, 6.0, n),
                dy0=rng.uniform(-0.05, 0.05, n), ddy0_pm=rng.uniform(-3e-3, 3e-3, n),
                v_mps=v, y_target_m=rng.choice([1.75, 5.25], n),
                d=rng.integers(1, 6, n))


def test_zero_curvature_path_meets_the_six_conditions_and_is_the_closed_form_quintic():
    p = random_problems(300)
    x_t = p['x0_m'] + p['v_mps'] * p['d']
    path, feasible = plan_batch(p['x0_m'], p['y0_m'], p['dy0'], p['ddy0_pm'], x_t,
                                p['y_target_m'], p['v_mps'], ZERO)
    assert feasible.sum() > 100
    for b in np.flatnonzero(feasible):
        length = path.length_m[b]
        c = path.coeffs[b]
        q0, dq0, ddq0 = derivatives(c, 0.0)
        q1, dq1, ddq1 = derivatives(c, 1.0)
        scale = max(1.0, abs(p['ddy0_pm'][b]) * length**2)
        assert abs(q0) <= 1e-9
        assert abs(dq0 - p['dy0'][b] * length) <= 1e-9 * max(1.0, length)
        assert abs(ddq0 - p['ddy0_pm'][b] * length**2) <= 1e-9 * scale
        assert abs(q1 - (p['y_target_m'][b] - p['y0_m'][b])) <= 1e-9 * scale
        assert abs(dq1) <= 1e-9 * scale
        assert abs(ddq1) <= 1e-9 * scale
        ref = six_condition_quintic(p['y0_m'][b], p['dy0'][b], p['ddy0_pm'][b],
                                    p['y_target_m'][b], length)
        np.testing.assert_allclose(c, ref, rtol=0.0, atol=1e-9 * scale)


def test_infeasible_exactly_where_the_six_condition_path_breaks_a_bound():
    p = random_problems(500, seed=1)
    x_t = p['x0_m'] + p['v_mps'] * p['d']
    path, feasible = plan_batch(p['x0_m'], p['y0_m'], p['dy0'], p['ddy0_pm'], x_t,
                                p['y_target_m'], p['v_mps'], ZERO)
    s = np.linspace(0.0, 1.0, ZERO.n_collocation)
    for b in range(len(feasible)):
        length = path.length_m[b]
        ref = six_condition_quintic(p['y0_m'][b], p['dy0'][b], p['ddy0_pm'][b],
                                    p['y_target_m'][b], length)
        ay = np.array([derivatives(ref, sk)[2] for sk in s]) * p['v_mps'][b]**2 / length**2
        q = np.array([derivatives(ref, sk)[0] for sk in s])
        h = p['y_target_m'][b] - p['y0_m'][b]
        inside = (np.all(np.abs(ay) <= ZERO.lat_accel_max_mps2 * (1.0 + 1e-9))
                  and np.all(q >= min(0.0, h) - ZERO.overshoot_m - 1e-9)
                  and np.all(q <= max(0.0, h) + ZERO.overshoot_m + 1e-9))
        assert feasible[b] == inside, b
        # The returned coefficients are the six-condition path either way.
        np.testing.assert_allclose(path.coeffs[b], ref, atol=1e-8 * max(1.0, abs(ref).max()))


def test_at_top_speed_the_paper_path_rejects_d2_which_the_free_end_accepts():
    d = np.arange(1, 6)
    free_path, free_ok = plan_batch(0.0, 1.75, 0.0, 0.0, V_TOP * d, 5.25, V_TOP)
    zero_path, zero_ok = plan_batch(0.0, 1.75, 0.0, 0.0, V_TOP * d, 5.25, V_TOP, ZERO)
    assert free_ok.tolist() == [False, True, True, True, True]
    assert zero_ok.tolist() == [False, False, True, True, True]
    x = np.linspace(0.0, V_TOP * 2.0, 4001)
    peak = np.abs(zero_path.take([1]).evaluate(x[None, :])[2]).max() * V_TOP**2
    assert peak == pytest.approx(5.05, abs=0.01)          # the 5 m/s^2 bound rejects it
    end = free_path.take([1]).evaluate(np.array([[V_TOP * 2.0 - 1e-9]]))[2][0, 0] * V_TOP**2
    assert end == pytest.approx(-4.375, abs=1e-6)          # free end: a_y jumps at x_T


def test_osqp_and_closed_form_agree_on_1000_random_feasible_targets():
    p = random_problems(3000, seed=2)
    x_t = p['x0_m'] + p['v_mps'] * p['d']
    path, feasible = plan_batch(p['x0_m'], p['y0_m'], p['dy0'], p['ddy0_pm'], x_t,
                                p['y_target_m'], p['v_mps'], ZERO)
    planner = OsqpQuinticPlanner(ZERO)
    picked = np.flatnonzero(feasible)[:1000]
    assert len(picked) == 1000
    for b in picked:
        res = planner.plan(p['x0_m'][b], p['y0_m'][b], p['dy0'][b], p['ddy0_pm'][b], x_t[b],
                           p['y_target_m'][b], p['v_mps'][b])
        assert res.feasible, (b, res.status)
        c = path.coeffs[b]
        np.testing.assert_allclose(res.path.coeffs[0], c, rtol=0.0,
                                   atol=1e-6 * max(1.0, np.abs(c).max()))
    # And OSQP declares the closed form's infeasible targets infeasible.
    for b in np.flatnonzero(~feasible)[:200]:
        res = planner.plan(p['x0_m'][b], p['y0_m'][b], p['dy0'][b], p['ddy0_pm'][b], x_t[b],
                           p['y_target_m'][b], p['v_mps'][b])
        assert not res.feasible, b


def test_the_sixth_equality_row_is_q_second_derivative_at_the_end():
    e = equality_matrix(zero_curvature=True)
    assert e.shape == (6, 6)
    np.testing.assert_array_equal(e[:5], equality_matrix())
    c = np.array([0.3, -1.0, 2.0, 0.5, -0.25, 0.125])
    assert e[5] @ c == pytest.approx(derivatives(c, 1.0)[2])


def test_the_default_is_the_free_end_and_a_bad_value_names_the_field():
    assert PlannerParams().end_condition == 'free_curvature'
    assert PlannerParams().kernel_args()[-1] == 0 and ZERO.kernel_args()[-1] == 1
    with pytest.raises(ValueError, match='PlannerParams.end_condition'):
        PlannerParams(end_condition='clamped')
