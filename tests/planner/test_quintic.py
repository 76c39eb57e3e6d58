"""Core tests of the quintic lateral planner: boundary conditions, OSQP vs closed form."""

import dataclasses

import numpy as np
import pytest

from highway_common.path import QuinticPath
from planner_node.osqp_planner import OsqpQuinticPlanner
from planner_node.quintic import PlannerParams, hessian, plan_batch

LANE_CENTRES_M = (1.75, 5.25)
LANE_WIDTH_M = 3.5
V_HIGHWAY_MPS = 33.33


def random_problems(rng, n, length_range_m=(60.0, 200.0), v_range_mps=(15.0, 35.0)):
    """Draw n random boundary-value problems in the highway envelope."""
    x0 = rng.uniform(-100.0, 1000.0, n)
    length = rng.uniform(*length_range_m, n)
    return {
        'x0_m': x0,
        'y0_m': rng.uniform(0.0, 7.0, n),
        'dy0': rng.uniform(-0.05, 0.05, n),
        'ddy0_pm': rng.uniform(-1e-3, 1e-3, n),
        'x_target_m': x0 + length,
        'y_target_m': rng.choice(LANE_CENTRES_M, n),
        'v_mps': rng.uniform(*v_range_mps, n),
    }


def tight_problems(rng, n, params):
    """Draw n problems whose speed puts the unconstrained optimum just over the bound.

    The speed is chosen so that max_k |v^2 y''(s_k)| of the unconstrained path is 0.1 % to
    3 % above lat_accel_max_mps2: the bound is active, and often still satisfiable by moving
    the end curvature.
    """
    prob = random_problems(rng, n, length_range_m=(30.0, 80.0))
    unconstrained, _ = plan_batch(**prob, params=PlannerParams(lat_accel_max_mps2=1e9))
    peak_pm = np.abs(collocation_accel_mps2(unconstrained, np.ones(n), params)).max(axis=1)
    excess = rng.uniform(1.001, 1.03, n)
    prob['v_mps'] = np.sqrt(params.lat_accel_max_mps2 * excess / peak_pm)
    return prob


def row(problems, i):
    """Return problem i of a batch as scalar keyword arguments."""
    return {k: float(v[i]) for k, v in problems.items()}


def collocation_accel_mps2(path, v_mps, params):
    """Return (B, K) v^2 y'' at the collocation points of each path."""
    s = np.linspace(0.0, 1.0, params.n_collocation)
    x = path.x0_m[:, None] + path.length_m[:, None] * s[None, :]
    _, _, d2y = path.evaluate(x)
    return np.asarray(v_mps)[:, None] ** 2 * d2y


def within_corridor(path, y_target_m, params):
    """Return (B,) whether each path stays in its corridor at the collocation points."""
    s = np.linspace(0.0, 1.0, params.n_collocation)
    x = path.x0_m[:, None] + path.length_m[:, None] * s[None, :]
    y, _, _ = path.evaluate(x)
    lo = np.minimum(path.y0_m, y_target_m)[:, None] - params.overshoot_m
    hi = np.maximum(path.y0_m, y_target_m)[:, None] + params.overshoot_m
    return np.all((y >= lo) & (y <= hi), axis=1)


def objective(coeffs):
    """Return int_0^1 q''(s)^2 ds for (B, 6) coefficients."""
    return np.einsum('bi,ij,bj->b', coeffs, hessian(), coeffs)


def test_boundary_conditions_hold():
    rng = np.random.default_rng(1)
    prob = random_problems(rng, 200)
    path, feasible = plan_batch(**prob)
    # The boundary conditions hold whether or not the bound can be met; most problems can.
    assert feasible.sum() >= 150

    y, dy, d2y = path.evaluate(prob['x0_m'])
    np.testing.assert_allclose(y, prob['y0_m'], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(dy, prob['dy0'], rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(d2y, prob['ddy0_pm'], rtol=1e-9, atol=1e-12)

    y, dy, _ = path.evaluate(prob['x_target_m'])
    np.testing.assert_allclose(y, prob['y_target_m'], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(dy, 0.0, atol=1e-9)
    np.testing.assert_allclose(path.end_x_m, prob['x_target_m'], rtol=1e-12)
    np.testing.assert_allclose(path.end_y_m, prob['y_target_m'], rtol=1e-12, atol=1e-9)

    # Beyond the target the path is straight on the lane centre.
    beyond = prob['x_target_m'][:, None] + np.array([1e-3, 1.0, 50.0, 1e4])[None, :]
    y, dy, d2y = path.evaluate(beyond)
    np.testing.assert_allclose(y, np.broadcast_to(prob['y_target_m'][:, None], y.shape),
                               rtol=1e-12, atol=1e-9)
    assert np.all(dy == 0.0) and np.all(d2y == 0.0)

    # Before the start the path holds its start values.
    y, dy, _ = path.evaluate(prob['x0_m'] - 10.0)
    np.testing.assert_allclose(y, prob['y0_m'], atol=1e-9)
    np.testing.assert_allclose(dy, prob['dy0'], atol=1e-9)

    # At the start with no longitudinal acceleration the lateral acceleration is v^2 y''.
    acc = path.lateral_accel_mps2(prob['x0_m'], prob['v_mps'], 0.0)
    np.testing.assert_allclose(acc, prob['v_mps'] ** 2 * prob['ddy0_pm'], rtol=1e-9, atol=1e-9)
    acc = path.lateral_accel_mps2(prob['x0_m'], 0.0, 2.0)
    np.testing.assert_allclose(acc, 2.0 * prob['dy0'], atol=1e-9)


def test_full_lane_change_golden_coefficients():
    # From rest in the lane (y' = y'' = 0) the unconstrained optimum is h (7.5, -10, 3.5).
    h = LANE_WIDTH_M
    path, feasible = plan_batch(0.0, 1.75, 0.0, 0.0, 150.0, 1.75 + h, 20.0)
    assert feasible.all()
    np.testing.assert_allclose(path.coeffs[0], h * np.array([0, 0, 0, 7.5, -10.0, 3.5]),
                               atol=1e-12)


def test_osqp_matches_closed_form_including_active_bounds():
    params = PlannerParams()
    planner = OsqpQuinticPlanner(params)
    rng = np.random.default_rng(2)
    # Long problems (bound inactive) and short high-speed ones (bound active or infeasible).
    wide = random_problems(rng, 100)
    short = random_problems(rng, 100, length_range_m=(45.0, 80.0), v_range_mps=(28.0, 35.0))
    tight = tight_problems(rng, 100, params)
    prob = {k: np.concatenate([wide[k], short[k], tight[k]]) for k in wide}
    path, feasible = plan_batch(**prob, params=params)
    unconstrained, _ = plan_batch(**prob, params=PlannerParams(lat_accel_max_mps2=1e9))

    n_active = 0
    n_infeasible = 0
    for i in range(len(path)):
        result = planner.plan(**row(prob, i))
        assert result.feasible == feasible[i], (i, result.status)
        assert result.solve_time_s > 0.0
        if not result.feasible:
            assert result.status == 'primal infeasible'
            n_infeasible += 1
            continue
        assert result.status == 'solved'
        np.testing.assert_allclose(result.path.coeffs[0], path.coeffs[i], rtol=0.0, atol=1e-6)
        _, y_osqp = result.path.sample(41)
        _, y_batch = path[i].sample(41)
        np.testing.assert_allclose(y_osqp, y_batch, rtol=0.0, atol=1e-6)
        if not np.allclose(path.coeffs[i], unconstrained.coeffs[i], rtol=0.0, atol=1e-6):
            n_active += 1
    # The comparison must really exercise the clipped case and the infeasible case.
    assert n_active >= 40
    assert n_infeasible >= 20


def test_bound_holds_at_collocation_points():
    params = PlannerParams()
    rng = np.random.default_rng(3)
    wide = random_problems(rng, 200, length_range_m=(40.0, 120.0), v_range_mps=(25.0, 35.0))
    tight = tight_problems(rng, 100, params)
    prob = {k: np.concatenate([wide[k], tight[k]]) for k in wide}
    path, feasible = plan_batch(**prob, params=params)
    assert 100 <= feasible.sum() < len(feasible)
    acc = collocation_accel_mps2(path, prob['v_mps'], params)[feasible]
    # Active bounds sit at a_max (1 + tol); allow rounding only.
    bound = params.lat_accel_max_mps2 * (1.0 + params.feasibility_tol) * (1.0 + 1e-12)
    assert np.all(np.abs(acc) <= bound)
    # Some solutions sit on the bound, so the check above is not vacuous.
    peak = np.abs(acc).max(axis=1)
    assert np.sum(peak > params.lat_accel_max_mps2 * (1.0 - 1e-9)) >= 40


def test_closed_form_is_optimal_against_feasible_perturbations():
    params = PlannerParams()
    rng = np.random.default_rng(4)
    wide = random_problems(rng, 100, length_range_m=(45.0, 200.0), v_range_mps=(20.0, 35.0))
    tight = tight_problems(rng, 100, params)
    prob = {k: np.concatenate([wide[k], tight[k]]) for k in wide}
    path, feasible = plan_batch(**prob, params=params)
    path = path[feasible]
    v = prob['v_mps'][feasible]
    y_target = prob['y_target_m']
    best = objective(path.coeffs)
    # The one free direction of the five equalities is n(s) = s^3 - 2 s^4 + s^5.
    null = np.array([0.0, 0.0, 0.0, 1.0, -2.0, 1.0])
    n_compared = 0
    for dt in np.concatenate([-np.logspace(-6, 1, 30), np.logspace(-6, 1, 30)]):
        trial = QuinticPath(path.x0_m, path.length_m, path.y0_m, path.coeffs + dt * null)
        acc = collocation_accel_mps2(trial, v, params)
        ok = (np.all(np.abs(acc) <= params.lat_accel_max_mps2, axis=1)
              & within_corridor(trial, y_target[feasible], params))
        assert np.all(objective(trial.coeffs)[ok] >= best[ok] * (1.0 - 1e-12))
        n_compared += ok.sum()
    assert n_compared > 1000


def test_lane_change_feasibility_depends_on_duration():
    params = PlannerParams()
    planner = OsqpQuinticPlanner(params)
    v = V_HIGHWAY_MPS
    for duration_s, expected in ((1.0, False), (3.0, True)):
        args = {'x0_m': 0.0, 'y0_m': 1.75, 'dy0': 0.0, 'ddy0_pm': 0.0,
                'x_target_m': v * duration_s, 'y_target_m': 5.25, 'v_mps': v}
        path, feasible = plan_batch(**args, params=params)
        result = planner.plan(**args)
        assert feasible[0] == expected
        assert result.feasible == expected
        assert np.all(np.isfinite(path.coeffs)) and np.all(np.isfinite(result.path.coeffs))
        if not expected:
            assert result.status == 'primal infeasible'
            # The reported path is the unconstrained optimum (about 20 m/s^2 at its peak).
            unconstrained, _ = plan_batch(**args, params=PlannerParams(lat_accel_max_mps2=1e9))
            np.testing.assert_allclose(path.coeffs, unconstrained.coeffs, atol=1e-12)
            np.testing.assert_allclose(result.path.coeffs, unconstrained.coeffs, atol=1e-12)
            peak = np.abs(collocation_accel_mps2(path, [v], params)).max()
            assert 15.0 < peak < 25.0


def test_inaccurate_osqp_solution_is_rejected():
    # With loose tolerances and no polishing OSQP stops with the bound visibly violated on
    # this active case; the planner must not pass that on as feasible.
    params = PlannerParams(osqp_eps_abs=1e-2, osqp_eps_rel=1e-2, osqp_polish=False)
    result = OsqpQuinticPlanner(params).plan(0.0, 1.75, 0.0, 0.0, 58.0, 5.25, 30.0)
    assert not result.feasible
    assert result.status == 'bound_violated'
    assert OsqpQuinticPlanner().plan(0.0, 1.75, 0.0, 0.0, 58.0, 5.25, 30.0).feasible


def min_peak_accel_mps2(path, v_mps, params):
    """Return min over t of max_k |v^2 y''(s_k)| along c + t n (ternary search, convex)."""
    null = np.array([0.0, 0.0, 0.0, 1.0, -2.0, 1.0])

    def peak(dt):
        trial = QuinticPath(path.x0_m, path.length_m, path.y0_m, path.coeffs + dt * null)
        return np.abs(collocation_accel_mps2(trial, [v_mps], params)).max()

    lo, hi = -100.0, 100.0
    for _ in range(200):
        a, b = lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0
        lo, hi = (lo, b) if peak(a) < peak(b) else (a, hi)
    return peak(0.5 * (lo + hi))


def test_feasibility_edge_is_the_same_for_both_solvers():
    # A lane change whose unconstrained optimum (4.62 m/s^2) is above the smallest peak any
    # end curvature can reach (a_crit, about 4.35 m/s^2).
    args = {'x0_m': 0.0, 'y0_m': 1.75, 'dy0': 0.01, 'ddy0_pm': 2e-4, 'x_target_m': 60.0,
            'y_target_m': 5.25, 'v_mps': 30.0}
    loose = PlannerParams(lat_accel_max_mps2=1e9)
    unconstrained, _ = plan_batch(**args, params=loose)
    a_crit = min_peak_accel_mps2(unconstrained, args['v_mps'], loose)
    peak_unconstrained = np.abs(collocation_accel_mps2(unconstrained, [30.0], loose)).max()
    assert a_crit < 0.97 * peak_unconstrained

    # Met with equality (and just below, within the relative tolerance 1e-6): feasible.
    for ratio in (1.0, 1.0 - 1e-7, 1.0 - 5e-7):
        params = PlannerParams(lat_accel_max_mps2=a_crit * ratio)
        path, feasible = plan_batch(**args, params=params)
        result = OsqpQuinticPlanner(params).plan(**args)
        assert feasible[0] and result.feasible, (ratio, result.status)
        for planned in (path, result.path):
            peak = np.abs(collocation_accel_mps2(planned, [30.0], params)).max()
            assert peak <= params.lat_accel_max_mps2 * (1.0 + params.feasibility_tol + 1e-9)
        np.testing.assert_allclose(result.path.coeffs, path.coeffs, atol=1e-5)
    # Beyond the tolerance: infeasible for both.
    for ratio in (1.0 - 2e-6, 1.0 - 1e-4, 0.9):
        params = PlannerParams(lat_accel_max_mps2=a_crit * ratio)
        assert not plan_batch(**args, params=params)[1][0], ratio
        assert OsqpQuinticPlanner(params).plan(**args).status == 'primal infeasible', ratio


def test_start_curvature_is_bounded_too():
    # The collocation point s = 0 bounds the current curvature, which no t can change.
    # (No corridor here: holding that curvature over 200 m swings far out of the lane.)
    params = PlannerParams(overshoot_m=1e9)
    v = 30.0
    for ratio, expected in ((1.0, True), (1.001, False)):
        args = {'x0_m': 0.0, 'y0_m': 1.75, 'dy0': 0.0,
                'ddy0_pm': ratio * params.lat_accel_max_mps2 / v**2,
                'x_target_m': 200.0, 'y_target_m': 1.75, 'v_mps': v}
        assert plan_batch(**args, params=params)[1][0] == expected
        assert OsqpQuinticPlanner(params).plan(**args).feasible == expected


def test_tighter_bound_moves_the_end_curvature():
    args = {'x0_m': 0.0, 'y0_m': 1.75, 'dy0': 0.0, 'ddy0_pm': 0.0, 'x_target_m': 60.0,
            'y_target_m': 5.25, 'v_mps': 30.0}
    loose = PlannerParams(lat_accel_max_mps2=1e9)
    unconstrained, _ = plan_batch(**args, params=loose)
    peak = np.abs(collocation_accel_mps2(unconstrained, [30.0], loose)).max()
    below = PlannerParams(lat_accel_max_mps2=float(peak) * 0.99)
    path, feasible = plan_batch(**args, params=below)
    assert feasible[0]
    assert np.abs(path.coeffs - unconstrained.coeffs).max() > 1e-3
    assert objective(path.coeffs)[0] > objective(unconstrained.coeffs)[0]


@pytest.mark.parametrize('change, status', [
    ({'x_target_m': 4.0}, 'too_short'),
    ({'x_target_m': -50.0}, 'too_short'),
    ({'y_target_m': float('nan')}, 'non_finite_input'),
    ({'v_mps': float('inf')}, 'non_finite_input'),
    ({'dy0': float('nan')}, 'non_finite_input'),
])
def test_invalid_inputs_are_infeasible(change, status):
    args = {'x0_m': 0.0, 'y0_m': 1.75, 'dy0': 0.0, 'ddy0_pm': 0.0, 'x_target_m': 100.0,
            'y_target_m': 5.25, 'v_mps': 30.0}
    args.update(change)
    result = OsqpQuinticPlanner().plan(**args)
    assert not result.feasible
    assert result.status == status
    path, feasible = plan_batch(**args)
    assert not feasible[0]
    for arr in (path.x0_m, path.length_m, path.y0_m, path.coeffs):
        assert np.all(np.isfinite(arr))


def test_invalid_entry_does_not_affect_rest_of_batch():
    y_target = np.array([5.25, np.nan, 1.75])
    path, feasible = plan_batch(0.0, 1.75, 0.0, 0.0, 120.0, y_target, 30.0)
    np.testing.assert_array_equal(feasible, [True, False, True])
    np.testing.assert_allclose(path.end_y_m[[0, 2]], [5.25, 1.75], atol=1e-9)


def test_lane_keeping_is_straight():
    path, feasible = plan_batch(0.0, np.array(LANE_CENTRES_M), 0.0, 0.0, 100.0,
                                np.array(LANE_CENTRES_M), 30.0)
    assert feasible.all()
    np.testing.assert_allclose(path.coeffs, 0.0, atol=1e-12)
    result = OsqpQuinticPlanner().plan(0.0, 1.75, 0.0, 0.0, 100.0, 1.75, 30.0)
    assert result.feasible
    np.testing.assert_allclose(result.path.coeffs, 0.0, atol=1e-8)

    straight = QuinticPath.straight([10.0, 20.0], 5.25)
    y, dy, d2y = straight.evaluate(np.array([15.0, 500.0]))
    np.testing.assert_array_equal(y, [5.25, 5.25])
    assert np.all(dy == 0.0) and np.all(d2y == 0.0)


def test_batch_inputs_must_broadcast():
    with pytest.raises(ValueError, match='one shape'):
        plan_batch(np.zeros(3), 0.0, 0.0, 0.0, np.full(2, 100.0), 1.75, 30.0)
    with pytest.raises(ValueError, match='x0_m'):
        plan_batch(np.zeros((2, 2)), 0.0, 0.0, 0.0, 100.0, 1.75, 30.0)


@pytest.mark.parametrize('field, value', [
    ('lat_accel_max_mps2', 0.0),
    ('lat_accel_max_mps2', float('nan')),
    ('n_collocation', 1),
    ('n_collocation', 16.0),
    ('min_length_m', -1.0),
    ('v_eps_mps', 0.0),
    ('feasibility_tol', -1e-9),
    ('osqp_eps_abs', -1.0),
    ('osqp_eps_rel', float('inf')),
    ('osqp_max_iter', 0),
    ('osqp_polish', 'yes'),
])
def test_params_reject_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        PlannerParams(**{field: value})


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        PlannerParams().lat_accel_max_mps2 = 1.0


def test_assign_overwrites_only_selected_rows():
    base = QuinticPath.straight(np.arange(5.0), np.full(5, 1.75))
    new, _ = plan_batch(np.arange(5.0), 1.75, 0.0, 0.0, np.arange(5.0) + 100.0, 5.25, 30.0)
    mask = np.array([False, True, False, True, False])
    before = base.take(~mask)
    base.assign(mask, new[mask])
    for name in ('x0_m', 'length_m', 'y0_m', 'coeffs'):
        np.testing.assert_array_equal(getattr(base, name)[mask], getattr(new, name)[mask])
        np.testing.assert_array_equal(getattr(base, name)[~mask], getattr(before, name))
    np.testing.assert_allclose(base.end_y_m, [1.75, 5.25, 1.75, 5.25, 1.75], atol=1e-9)

    # Integer indices and a single broadcast row.
    base.assign([0, 4], new[2])
    np.testing.assert_array_equal(base.coeffs[[0, 4]], np.repeat(new.coeffs[[2]], 2, axis=0))
    np.testing.assert_array_equal(base.coeffs[2], np.zeros(6))
    assert len(base[3]) == 1


def test_sample_spans_start_to_target():
    path, _ = plan_batch([0.0, 10.0], 1.75, 0.0, 0.0, [100.0, 60.0], 5.25, 30.0)
    x, y = path.sample(11)
    assert x.shape == y.shape == (2, 11)
    np.testing.assert_allclose(x[:, 0], [0.0, 10.0])
    np.testing.assert_allclose(x[:, -1], [100.0, 60.0])
    np.testing.assert_allclose(y, path.evaluate(x)[0], atol=1e-12)
    np.testing.assert_allclose(y[:, -1], 5.25, atol=1e-12)
