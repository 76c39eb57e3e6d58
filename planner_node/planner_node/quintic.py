"""Quintic lateral paths that minimise curvature under a lateral-acceleration bound.

A lateral path y(x) (map frame: x along the road, y lateral, metres) takes the ego from its
current lateral state (y0, y'(x0), y''(x0)) to a target lane centre y_T at x_T, aligned with
the lane. In the normalised coordinate s = (x - x0) / L, L = x_T - x0, the path is

    y(x) = y0 + q(s),    q(s) = sum_{k=0..5} c_k s^k,
    y'(x) = q'(s) / L,   y''(x) = q''(s) / L^2.

The planner solves, for the six coefficients c, the quadratic program

    minimise    int_0^1 q''(s)^2 ds              (= L^3 * int_{x0}^{x_T} y''(x)^2 dx)
    subject to  q(0) = 0,  q'(0) = y'(x0) L,  q''(0) = y''(x0) L^2,
                q(1) = y_T - y0,  q'(1) = 0,
                |q''(s_k)| <= U (1 + tol),  U = a_max L^2 / max(|v|, v_eps)^2,
                min(0, h) - o <= q(s_k) <= max(0, h) + o,  h = y_T - y0,
                s_k = linspace(0, 1, K).

The start conditions match the current state, so lateral acceleration is continuous at a
replan; the end conditions put the car on the lane centre, aligned. The end curvature is the
one free degree of freedom the objective chooses; ``PlannerParams.end_condition =
'zero_curvature'`` fixes it instead with the paper's sixth condition q''(1) = 0, and the
bounds below then only accept or reject that path. The inequality is |v^2 y''| <= a_max at K
collocation points (between them it can exceed a_max slightly, about 1 % with K = 16). The
small relative slack tol (`PlannerParams.feasibility_tol`) makes a bound met with equality
feasible; both solvers use it, so they solve the same QP. The corridor (overshoot
o = 0.7 m, `PlannerParams.overshoot_m`) keeps the path between the lanes it joins: a replan
from a fast lateral motion that would swing past the target lane, and with a 2 m wide car on
3.5 m lanes off the road, is infeasible instead, and the caller keeps its current path.
Beyond x_T the path continues straight at y_T.

The five equalities leave a one-dimensional family c = c_p + t n of feasible coefficients, so
the QP has an exact closed form: minimise a scalar quadratic in t over the interval the
collocation bounds allow. `solve_quintic` implements that closed form for one problem as a
numba-compiled function; `plan_batch` runs it over a batch, the fused training step calls it
directly. The same QP solved by OSQP is :class:`~planner_node.osqp_planner.OsqpQuinticPlanner`
(the node's default solver); the tests check that the two agree.
"""

from dataclasses import dataclass
import math
import numbers

import numpy as np

from highway_common.jit import kernel
from highway_common.path import N_COEFFS, QuinticPath

# Null direction of the five equalities, n(s) = s^3 - 2 s^4 + s^5 (n, n', n'' vanish at 0;
# n, n' vanish at 1).
_NULL_DIRECTION = np.array([0.0, 0.0, 0.0, 1.0, -2.0, 1.0])


END_CONDITIONS = ('free_curvature', 'zero_curvature')
"""Values of ``PlannerParams.end_condition``; ``kernel_args`` passes the index."""


@dataclass(frozen=True)
class PlannerParams:
    """Parameters of the quintic lateral planner (one source of truth for node and sim)."""

    lat_accel_max_mps2: float = 5.0
    """Bound on |v^2 y''|, the lateral acceleration of the path at speed v [m/s^2]."""

    n_collocation: int = 16
    """Number K of points s_k = linspace(0, 1, K) where the bound is enforced (>= 2) [-]."""

    min_length_m: float = 5.0
    """Shortest planning distance L = x_T - x0 accepted; shorter targets are infeasible [m]."""

    v_eps_mps: float = 0.1
    """Speed floor in the bound U = a_max L^2 / max(|v|, v_eps)^2, so v = 0 is finite [m/s]."""

    feasibility_tol: float = 1e-6
    """Relative slack on the bound, a_max (1 + tol), used by both solvers, so that a bound met
    with equality is feasible despite rounding [-]."""

    osqp_eps_abs: float = 1e-10
    """OSQP absolute tolerance; tight because the problem is tiny and solved exactly [-]."""

    osqp_eps_rel: float = 1e-10
    """OSQP relative tolerance [-]."""

    osqp_max_iter: int = 20000
    """OSQP iteration limit; reaching it is reported as not solved [-]."""

    osqp_polish: bool = True
    """Run OSQP's polishing step (an active-set solve) for an accurate solution."""

    overshoot_m: float = 0.7
    """Corridor: at the collocation points the path stays within this distance of the
    interval between y0 and y_T [m]. A replan from a fast lateral motion that would swing
    past the target lane (and off the road) is infeasible instead. 0.7 m keeps a 2 m wide
    car on a road of 3.5 m lanes."""

    end_condition: str = 'free_curvature'
    """End of the path: 'free_curvature' (q''(1) left to the objective, the project's
    default) or 'zero_curvature' (the paper's six boundary conditions, q''(1) = 0: the path
    is then fully determined, and the collocation bounds are checks that reject it)."""

    def kernel_args(self):
        """What :func:`solve_quintic` needs, as a tuple."""
        return (float(self.lat_accel_max_mps2), int(self.n_collocation),
                float(self.min_length_m), float(self.v_eps_mps), float(self.feasibility_tol),
                float(self.overshoot_m), END_CONDITIONS.index(self.end_condition))

    def __post_init__(self):
        """Reject values the planner cannot use, naming the field."""
        _require_positive_float(self, 'lat_accel_max_mps2')
        _require_positive_float(self, 'min_length_m')
        _require_positive_float(self, 'v_eps_mps')
        _require_nonnegative_float(self, 'feasibility_tol')
        _require_nonnegative_float(self, 'overshoot_m')
        _require_nonnegative_float(self, 'osqp_eps_abs')
        _require_nonnegative_float(self, 'osqp_eps_rel')
        _require_int(self, 'n_collocation', minimum=2)
        _require_int(self, 'osqp_max_iter', minimum=1)
        if self.end_condition not in END_CONDITIONS:
            raise ValueError(f'PlannerParams.end_condition must be one of {END_CONDITIONS}, '
                             f'got {self.end_condition!r}')
        if not isinstance(self.osqp_polish, (bool, np.bool_)):
            # ValueError (not TypeError) for every bad field: one except clause in a node's
            # parameter loading catches them all.
            raise ValueError(  # noqa: TRY004
                f'PlannerParams.osqp_polish must be a bool, got {self.osqp_polish!r}')


def _require_float(params, name):
    value = getattr(params, name)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(  # noqa: TRY004 (see osqp_polish above)
            f'PlannerParams.{name} must be a real number, got {value!r}')
    if not math.isfinite(value):
        raise ValueError(f'PlannerParams.{name} must be finite, got {value!r}')
    return value


def _require_positive_float(params, name):
    if _require_float(params, name) <= 0.0:
        raise ValueError(f'PlannerParams.{name} must be > 0, got {getattr(params, name)!r}')


def _require_nonnegative_float(params, name):
    if _require_float(params, name) < 0.0:
        raise ValueError(f'PlannerParams.{name} must be >= 0, got {getattr(params, name)!r}')


def _require_int(params, name, minimum):
    value = getattr(params, name)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(  # noqa: TRY004 (see osqp_polish above)
            f'PlannerParams.{name} must be an integer, got {value!r}')
    if value < minimum:
        raise ValueError(f'PlannerParams.{name} must be >= {minimum}, got {value!r}')


def hessian():
    """Return the dense (6, 6) Hessian P of int_0^1 q''(s)^2 ds in c (c^T P c).

    P_ij = i (i-1) j (j-1) / (i + j - 3) for i, j >= 2, zero otherwise.
    """
    p = np.zeros((N_COEFFS, N_COEFFS))
    for i in range(2, N_COEFFS):
        for j in range(2, N_COEFFS):
            p[i, j] = i * (i - 1) * j * (j - 1) / (i + j - 3)
    return p


_HESSIAN_NULL = hessian() @ _NULL_DIRECTION
"""P n, used by the closed form (P is constant)."""

_NULL_CURVATURE = float(_NULL_DIRECTION @ _HESSIAN_NULL)
"""n^T P n = 12/35, the curvature of the objective along the free direction."""


def _broadcast_inputs(**inputs):
    """Broadcast scalar or (B,) inputs to float64 arrays of one shape (B,)."""
    arrays = {k: np.array(v, dtype=np.float64, ndmin=1) for k, v in inputs.items()}
    for name, arr in arrays.items():
        if arr.ndim != 1:
            raise ValueError(f'{name} must be a scalar or a 1-D array (B,), got {arr.shape}')
    try:
        values = np.broadcast_arrays(*arrays.values())
    except ValueError:
        shapes = ', '.join(f'{k}={v.shape}' for k, v in arrays.items())
        raise ValueError(f'inputs must be scalars or arrays of one shape (B,): {shapes}') from None
    return dict(zip(arrays, (np.array(v) for v in values)))


def plan_batch(x0_m, y0_m, dy0, ddy0_pm, x_target_m, y_target_m, v_mps,
               params=PlannerParams()):
    """Plan a batch of B quintic lateral paths with the exact closed-form QP solution.

    Inputs are scalars or (B,) arrays, map frame: ego x0 [m], y0 [m], slope dy0 = y'(x0) [-],
    curvature ddy0 = y''(x0) [1/m], target x_T [m], target y_T (a lane centre) [m] and ego
    speed v [m/s], which sets the lateral-acceleration bound. Each problem is solved by the
    compiled :func:`solve_quintic`, in one compiled loop over the batch.

    Returns (path, feasible): a QuinticPath of B paths and a (B,) bool array. Where the bounds
    cannot be met, feasible is False and the path is the unconstrained minimum-curvature
    path (finite, not to be followed). Where the inputs are non-finite or L < min_length_m,
    feasible is False and the path is straight at (x0, y0) (non-finite values replaced by 0).
    """
    inp = _broadcast_inputs(x0_m=x0_m, y0_m=y0_m, dy0=dy0, ddy0_pm=ddy0_pm,
                            x_target_m=x_target_m, y_target_m=y_target_m, v_mps=v_mps)
    batch = inp['x0_m'].shape[0]
    x0 = np.where(np.isfinite(inp['x0_m']), inp['x0_m'], 0.0)
    y0 = np.where(np.isfinite(inp['y0_m']), inp['y0_m'], 0.0)
    length = np.empty(batch)
    coeffs = np.empty((batch, N_COEFFS))
    feasible = np.empty(batch, dtype=np.bool_)
    _plan_batch_kernel(inp['x0_m'], inp['y0_m'], inp['dy0'], inp['ddy0_pm'],
                       inp['x_target_m'], inp['y_target_m'], inp['v_mps'],
                       params.kernel_args(), length, coeffs, feasible)
    return QuinticPath(x0, length, y0, coeffs), feasible


@kernel
def _interval(lo, hi, g, m, lower, upper):
    """Intersect [lo, hi] with {t : lower <= g + t m <= upper}; (lo, hi, still feasible)."""
    if m == 0.0:
        return lo, hi, lower <= g <= upper
    t_a = (lower - g) / m
    t_b = (upper - g) / m
    return max(lo, min(t_a, t_b)), min(hi, max(t_a, t_b)), True


@kernel
def _bounds_on_t(c1, c2, c3, c4, h, u_bound, n_coll, tol, overshoot):
    """The interval [lo, hi] of t where the collocation bounds hold; (lo, hi, ok)."""
    q_lo = min(0.0, h) - overshoot
    q_hi = max(0.0, h) + overshoot
    lo = -np.inf
    hi = np.inf
    ok = True
    for k in range(n_coll):
        s = k / (n_coll - 1)
        g = 2.0 * c2 + s * (6.0 * c3 + s * 12.0 * c4)           # q_p''(s)
        m = s * (6.0 + s * (-24.0 + s * 20.0))                  # n''(s)
        lo, hi, fine = _interval(lo, hi, g, m, -u_bound, u_bound)
        ok = ok and fine
        qp = s * (c1 + s * (c2 + s * (c3 + s * c4)))            # q_p(s)
        nv = s * s * s * (1.0 - s) * (1.0 - s)                  # n(s)
        lo, hi, fine = _interval(lo, hi, qp, nv, q_lo - tol, q_hi + tol)
        ok = ok and fine
    return lo, hi, ok


@kernel
def solve_quintic(x0_m, y0_m, dy0, ddy0_pm, x_target_m, y_target_m, v_mps, args, out):
    """Solve one quintic QP in closed form; write c_0..c_5 into ``out`` (6,).

    ``args`` is ``PlannerParams.kernel_args()``. Returns ``(length_m, feasible)``; see
    :func:`plan_batch` for the inputs and for what an infeasible problem returns.

    Derivation: c0 = 0, c1 = dy0 L, c2 = ddy0 L^2 / 2 are fixed; (c3, c4, c5) satisfy
    c3 + c4 + c5 = r0 = h - c1 - c2 and 3 c3 + 4 c4 + 5 c5 = r1 = -c1 - 2 c2, h = y_T - y0,
    so c = c_p + t n with c_p = (0, c1, c2, 4 r0 - r1, r1 - 3 r0, 0) and n = (0, 0, 0, 1, -2, 1).
    The objective is a t^2 + 2 b t + const with a = n^T P n = 12/35, b = n^T P c_p, minimised
    at t* = -b / a. Each collocation bound (|q''(s_k)| <= U and the corridor on q(s_k)) is an
    interval for t; t = clip(t*, lo, hi) over their intersection.

    With the zero-curvature end (``end_condition`` 'zero_curvature', the paper's sixth
    condition q''(1) = 0) t is fixed instead: q''(1) = 2 c2 + 6 c3 + 12 c4 + 2 t = 0, and the
    path is feasible when that t lies in [lo, hi] (the bounds become checks).
    """
    a_max, n_coll, min_length, v_eps, tol, overshoot, end_condition = args
    for i in range(N_COEFFS):
        out[i] = 0.0
    length = x_target_m - x0_m
    finite = (np.isfinite(x0_m) and np.isfinite(y0_m) and np.isfinite(dy0)
              and np.isfinite(ddy0_pm) and np.isfinite(x_target_m)
              and np.isfinite(y_target_m) and np.isfinite(v_mps))
    if not finite or not length >= min_length:
        return min_length, False
    h = y_target_m - y0_m
    c1 = dy0 * length
    c2 = 0.5 * ddy0_pm * length * length
    r0 = h - c1 - c2
    r1 = -c1 - 2.0 * c2
    c3 = 4.0 * r0 - r1
    c4 = r1 - 3.0 * r0
    b = c2 * _HESSIAN_NULL[2] + c3 * _HESSIAN_NULL[3] + c4 * _HESSIAN_NULL[4]   # n^T P c_p
    t_star = -b / _NULL_CURVATURE
    v_safe = max(abs(v_mps), v_eps)
    u_bound = (1.0 + tol) * a_max * length * length / (v_safe * v_safe)
    lo, hi, ok = _bounds_on_t(c1, c2, c3, c4, h, u_bound, n_coll, tol, overshoot)
    if end_condition == 1:
        t_star = -(c2 + 3.0 * c3 + 6.0 * c4)
        feasible = ok and lo <= t_star <= hi
        t = t_star
    else:
        feasible = ok and lo <= hi
        t = min(max(t_star, lo), hi) if feasible else t_star
    out[1] = c1
    out[2] = c2
    out[3] = c3 + t
    out[4] = c4 - 2.0 * t
    out[5] = t
    return length, feasible


@kernel
def _plan_batch_kernel(x0, y0, dy0, ddy0, x_t, y_t, v, args, length, coeffs, feasible):
    for b in range(x0.shape[0]):
        length[b], feasible[b] = solve_quintic(x0[b], y0[b], dy0[b], ddy0[b], x_t[b], y_t[b],
                                               v[b], args, coeffs[b])
