"""The quintic QP of :mod:`planner_node.quintic` solved with OSQP, built once, updated per call.

Because everything is written in the normalised coordinate s, the Hessian P and the
constraint matrix A do not depend on the problem: only the bounds l and u change.
`OsqpQuinticPlanner` therefore builds the sparse OSQP problem once and per call does only
``update(l=, u=)`` and ``solve()``, which is how OSQP is meant to be used in a control loop:
the matrices and their factorisation are kept between calls (OSQP refactors only when its own
step-size rho adapts). It solves the same QP as the closed form
:func:`~planner_node.quintic.solve_quintic`, with the same relaxed bound.
"""

from dataclasses import dataclass
import functools
import math
import time

import numpy as np
import osqp
from scipy import sparse

from highway_common.path import N_COEFFS, QuinticPath

from .quintic import PlannerParams, hessian, plan_batch

N_EQUALITIES = 5
"""Boundary conditions: y, y', y'' at the start; y, y' at the end (and y'' = 0 at the end
with ``PlannerParams.end_condition = 'zero_curvature'``, a sixth row)."""


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one OSQP plan."""

    path: QuinticPath
    """The planned path (batch of one); for infeasible problems the fallback described in
    `OsqpQuinticPlanner.plan`, which the caller should not follow."""

    feasible: bool
    """True when all constraints hold to the tolerance and the path may be followed."""

    status: str
    """OSQP's status string ('solved', 'primal infeasible', ...) or, when OSQP was not
    called or its answer rejected, 'too_short', 'too_long', 'non_finite_input' or
    'bound_violated'."""

    solve_time_s: float
    """Wall time of update + solve [s] (0 when OSQP was not called)."""


@functools.lru_cache(maxsize=8)
def _collocation_d2(n_collocation):
    """Return (s_k, D) with D[k, i] = d2(s^i)/ds2 at s_k, so q''(s_k) = D @ c."""
    s = np.linspace(0.0, 1.0, n_collocation)
    d2 = np.zeros((n_collocation, N_COEFFS))
    for i in range(2, N_COEFFS):
        d2[:, i] = i * (i - 1) * s ** (i - 2)
    s.setflags(write=False)
    d2.setflags(write=False)
    return s, d2


def _bernstein_to_monomial():
    """Return M (6, 6), c = M b, from Bernstein control points b to monomial coefficients c.

    Column k holds the monomial coefficients of C(5, k) s^k (1 - s)^(5 - k).
    """
    m = np.zeros((N_COEFFS, N_COEFFS))
    deg = N_COEFFS - 1
    for k in range(N_COEFFS):
        for j in range(deg - k + 1):
            m[k + j, k] = math.comb(deg, k) * math.comb(deg - k, j) * (-1.0) ** j
    return m


def equality_matrix(zero_curvature=False):
    """Return the (5, 6) matrix E of the boundary conditions E @ c = b.

    The rows are q(0), q'(0), q''(0), q(1) and q'(1) (:mod:`planner_node.quintic`); with
    ``zero_curvature`` a sixth row q''(1) makes it (6, 6) and invertible.
    """
    e = np.zeros((N_EQUALITIES + int(zero_curvature), N_COEFFS))
    e[0, 0] = 1.0                                # q(0)
    e[1, 1] = 1.0                                # q'(0)
    e[2, 2] = 2.0                                # q''(0)
    e[3, :] = 1.0                                # q(1)
    e[4, :] = np.arange(N_COEFFS, dtype=float)   # q'(1)
    if zero_curvature:
        e[5, 2:] = [2.0, 6.0, 12.0, 20.0]        # q''(1)
    return e


def _bound_u(length_m, v_mps, params):
    """Bound on |q''(s_k)|: U (1 + tol), U = a_max L^2 / max(|v|, v_eps)^2 [m].

    Both solvers use this relaxed bound, so they solve the same QP, and a bound met with
    equality (up to rounding) is feasible for both.
    """
    v_safe = np.maximum(np.abs(v_mps), params.v_eps_mps)
    scale = 1.0 + params.feasibility_tol
    # numpy squares: a huge length gives inf (then no bound), where a float's ** would raise.
    return scale * params.lat_accel_max_mps2 * np.square(length_m) / np.square(v_safe)


MAX_LENGTH_M = 1.0e5
"""Planning distances beyond this [m] are not a lane change (and overflow in the bounds)."""

OSQP_RHO = 0.1
"""OSQP's initial step size (its default), set again before every solve."""


class OsqpQuinticPlanner:
    """The quintic QP solved with OSQP, built once and updated per call (one problem)."""

    def __init__(self, params=PlannerParams()):
        """Build the sparse OSQP problem; P and A are constant, only l and u change."""
        self.params = params
        self._zero_curvature = params.end_condition == 'zero_curvature'
        s_k, d2 = _collocation_d2(params.n_collocation)
        # With q''(1) = 0 an equality, the bound row at s = 1 would duplicate it (a degenerate
        # KKT system) and holds anyway: it is left out.
        self._d2 = d2[:-1] if self._zero_curvature else d2
        self._equalities = equality_matrix(self._zero_curvature)
        # Corridor rows q(s_k) = V @ c at the interior points: at s = 0 and 1 the equalities
        # already fix q, and duplicated rows would make the KKT system degenerate.
        self._values = s_k[1:-1, None] ** np.arange(N_COEFFS)[None, :]
        a_dense = np.vstack([self._equalities, self._d2, self._values])
        # OSQP works on Bernstein control points b (c = M b): they are lateral offsets in
        # metres of similar size, far better conditioned than the monomial c_3..c_5, which
        # grow large and cancel when the corridor or the bound is active.
        self._basis = _bernstein_to_monomial()
        p = sparse.triu(sparse.csc_matrix(self._basis.T @ hessian() @ self._basis),
                        format='csc')
        a = sparse.csc_matrix(a_dense @ self._basis)
        n_rows = a_dense.shape[0]
        self._solver = osqp.OSQP()
        self._zero_x, self._zero_y = np.zeros(N_COEFFS), np.zeros(n_rows)
        self._solver.setup(
            P=p, q=np.zeros(N_COEFFS), A=a, l=-np.ones(n_rows), u=np.ones(n_rows), rho=OSQP_RHO,
            eps_abs=params.osqp_eps_abs, eps_rel=params.osqp_eps_rel,
            max_iter=params.osqp_max_iter, polishing=params.osqp_polish, verbose=False)

    def plan(self, x0_m, y0_m, dy0, ddy0_pm, x_target_m, y_target_m, v_mps):
        """Plan one path; scalar inputs as in `plan_batch` (map frame, m, -, 1/m, m, m, m/s).

        Returns a PlanResult. When feasible is False the path is the one `plan_batch` returns
        for the same inputs (unconstrained optimum, or straight at (x0, y0) for bad inputs);
        the caller's fallback is to keep its previous path or to keep the lane.
        """
        values = np.array([x0_m, y0_m, dy0, ddy0_pm, x_target_m, y_target_m, v_mps],
                          dtype=np.float64)
        if values.shape != (7,):
            raise ValueError('OsqpQuinticPlanner.plan takes scalar inputs; use plan_batch')
        if not np.all(np.isfinite(values)):
            return self._infeasible(values, 'non_finite_input', 0.0)
        x0_m, y0_m, dy0, ddy0_pm, x_target_m, y_target_m, v_mps = (float(v) for v in values)
        length = x_target_m - x0_m
        if length < self.params.min_length_m:
            return self._infeasible(values, 'too_short', 0.0)
        if length > MAX_LENGTH_M:
            return self._infeasible(values, 'too_long', 0.0)

        u_bound = float(_bound_u(length, v_mps, self.params))
        b_eq = np.array([0.0, dy0 * length, ddy0_pm * length**2, y_target_m - y0_m, 0.0,
                         0.0][:self._equalities.shape[0]])
        k = self.params.n_collocation
        n_bound = self._d2.shape[0]
        h = y_target_m - y0_m
        tol = self.params.feasibility_tol
        q_lo = min(0.0, h) - self.params.overshoot_m - tol
        q_hi = max(0.0, h) + self.params.overshoot_m + tol
        lower = np.concatenate([b_eq, np.full(n_bound, -u_bound), np.full(k - 2, q_lo)])
        upper = np.concatenate([b_eq, np.full(n_bound, u_bound), np.full(k - 2, q_hi)])

        start = time.perf_counter()
        # Start every solve as a fresh solver would: OSQP adapts rho while it solves and warm
        # starts from the last solution, and a solver that kept both across replans ran a few
        # feasible problems to max_iter (2 of 5,000 driven replans; tests/planner/
        # test_osqp_reuse.py). Resetting costs about 30 us a solve, far less than a new setup.
        self._solver.warm_start(x=self._zero_x, y=self._zero_y)
        self._solver.update_settings(rho=OSQP_RHO)
        self._solver.update(l=lower, u=upper)
        # Statuses are handled below, so OSQP must not raise on infeasibility.
        res = self._solver.solve(raise_error=False)
        solve_time_s = time.perf_counter() - start

        status = str(res.info.status)
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            return self._infeasible(values, status, solve_time_s)
        c = self._basis @ np.asarray(res.x, dtype=np.float64)
        if not self._constraints_hold(c, b_eq, u_bound, q_lo, q_hi):
            return self._infeasible(values, 'bound_violated', solve_time_s)
        path = QuinticPath(x0_m, length, y0_m, c[None, :])
        return PlanResult(path=path, feasible=True, status=status, solve_time_s=solve_time_s)

    def _constraints_hold(self, c, b_eq, u_bound, q_lo, q_hi):
        """Check a solution against the equalities and the bound, with the tolerance."""
        if not np.all(np.isfinite(c)):
            return False
        # u_bound already holds the relative slack; the check adds a slack of the same size
        # again to absorb OSQP's own tolerances (1e-10 by default) but nothing coarser.
        tol = self.params.feasibility_tol
        eq_err = np.abs(self._equalities @ c - b_eq)
        if np.any(eq_err > tol * np.maximum(1.0, np.abs(b_eq))):
            return False
        q = self._values @ c
        slack = tol * max(1.0, abs(q_lo), abs(q_hi))
        return bool(np.all(np.abs(self._d2 @ c) <= u_bound * (1.0 + tol))
                    and np.all(q >= q_lo - slack) and np.all(q <= q_hi + slack))

    def _infeasible(self, values, status, solve_time_s):
        path, _ = plan_batch(*values, params=self.params)
        return PlanResult(path=path, feasible=False, status=status, solve_time_s=solve_time_s)
