"""Longitudinal model of the non-ego cars (IDM or eq. 10), vectorised over a batch.

Every same-direction car follows the nearest car ahead whose lateral band overlaps its own,
the ego included, so an ego that cuts in makes the car behind brake (which the reward's r3
term sees). A car's band runs from its y to the centre of the lane it heads for
(``VEH_TARGET_Y``; a car keeping its lane is a point), so a car changing lanes follows the
nearest car of its own and of its target lane, and the cars of both follow it; the ego's band
runs from its y over the rest of its path in lane-changing traffic (to its end, and as far as
it swings out on the way: ``sim_node.simulator.ego_band``; the simulator passes its y in the
paper scenarios, where no other car changes lanes). Oncoming cars drive at constant
speed: they are the hazard the decision layer has to time.

The default model is the Intelligent Driver Model. ``IDMParams.model = 'eq10'`` drives the
cars with the paper's eq. 10 instead (sec. III.A: the non-ego cars move "as described in
section II.D"): ``min(alpha (v_des - v), alpha (v_lead - v) + alpha^2 / 4 (gap - d_s))``
with ``d_s = s0 + T v``, clipped to the limits, the same law as the ego's controller
(``controller_node.longitudinal.eq10_accel``) with each car's desired speed as its v_max.
"""

from dataclasses import astuple, dataclass, fields
import math

import numpy as np

from highway_common.jit import kernel
from highway_common.world import VEH_LENGTH, VEH_TARGET_Y, VEH_VDES, VEH_WIDTH, VEH_Y


TRAFFIC_MODELS = ('idm', 'eq10')
"""Values of ``IDMParams.model``."""


@dataclass(frozen=True)
class IDMParams:
    """Parameters of the Intelligent Driver Model of the non-ego cars."""

    accel_max_mps2: float = 1.5
    """Maximum acceleration a [m/s^2]."""

    decel_comfort_mps2: float = 2.0
    """Comfortable deceleration b [m/s^2]."""

    decel_limit_mps2: float = 9.0
    """Physical braking limit the IDM command is clipped to [m/s^2]."""

    time_gap_s: float = 1.5
    """Desired time gap T [s]."""

    standstill_gap_m: float = 2.0
    """Jam distance s0, bumper to bumper [m]."""

    delta: float = 4.0
    """Acceleration exponent delta."""

    lateral_margin_m: float = 0.3
    """Two cars interact when their lateral overlap exceeds minus this margin [m]."""

    model: str = 'idm'
    """Longitudinal model of the same-direction cars: 'idm' (the fields above) or 'eq10'
    (the paper's eq. 10 controller with the eq10_* fields below, sec. III.A)."""

    eq10_alpha_per_s: float = 1.0
    """Gain alpha of eq. 10 for the 'eq10' model [1/s] (the ego controller's default)."""

    eq10_standstill_gap_m: float = 5.0
    """Safety distance at standstill of the 'eq10' model, bumper to bumper [m]."""

    eq10_time_gap_s: float = 1.0
    """Time gap of the 'eq10' model's safety distance d_s = s0 + T v [s]."""

    eq10_accel_max_mps2: float = 2.0
    """Largest acceleration of the 'eq10' model [m/s^2]."""

    eq10_decel_max_mps2: float = 8.0
    """Largest deceleration of the 'eq10' model, a positive number [m/s^2]."""

    def __post_init__(self):
        if self.model not in TRAFFIC_MODELS:
            raise ValueError(f'IDMParams.model must be one of {TRAFFIC_MODELS}, '
                             f'got {self.model!r}')
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == 'model':
                continue
            if not np.isfinite(value) or value < 0:
                raise ValueError(f'IDMParams.{f.name} must be finite and >= 0, got {value!r}')
        for name in ('accel_max_mps2', 'decel_comfort_mps2', 'delta', 'eq10_alpha_per_s'):
            if getattr(self, name) <= 0:
                raise ValueError(f'IDMParams.{name} must be > 0, got {getattr(self, name)}')

    def kernel_args(self):
        """The fields as a tuple in declaration order, ``model`` as its TRAFFIC_MODELS index."""
        return tuple(TRAFFIC_MODELS.index(v) if f.name == 'model' else float(v)
                     for f, v in zip(fields(self), astuple(self)))


@kernel
def idm_accel(v_mps, v_desired_mps, gap_m, v_lead_mps, params):
    """IDM acceleration [m/s^2] at speed ``v`` behind a leader ``gap_m`` ahead (+inf: none).

    ``params`` is ``IDMParams.kernel_args()``. The interaction term uses the bumper-to-bumper
    gap, floored at 0.1 m; the result is clipped to [-decel_limit, accel_max]. A car whose
    desired speed is 0 stays stopped (the IDM's free term would start it at a_max). With
    ``model`` 'eq10' it returns :func:`eq10_traffic_accel` instead.
    """
    if params[7] == 1:
        return eq10_traffic_accel(v_mps, v_desired_mps, gap_m, v_lead_mps, params)
    return _idm_with_free(idm_free_term(v_mps, v_desired_mps, params), v_mps, gap_m,
                          v_lead_mps, params)


@kernel
def idm_free_term(v_mps, v_desired_mps, params):
    """The IDM's free-road term 1 - (v / v_des)^delta of a car (-1 or 0 when v_des is 0).

    It depends on the car alone: a step computes it once per car for every leader the car
    is given (:func:`traffic_accel`).
    """
    v = max(v_mps, 0.0)
    if v_desired_mps > 0.0:
        return 1.0 - (v / v_desired_mps) ** params[5]
    return -1.0 if v > 0.0 else 0.0


@kernel
def _idm_with_free(free, v_mps, gap_m, v_lead_mps, params):
    a_max, b_comf, b_limit, time_gap, s0 = params[0], params[1], params[2], params[3], params[4]
    v = max(v_mps, 0.0)
    interaction = 0.0
    if gap_m < np.inf:
        s_star = s0 + v * time_gap + v * (v - v_lead_mps) / (2.0 * math.sqrt(a_max * b_comf))
        interaction = (max(s_star, s0) / max(gap_m, 0.1)) ** 2
    return min(max(a_max * (free - interaction), -b_limit), a_max)


@kernel
def traffic_accel(free, v_mps, v_desired_mps, gap_m, v_lead_mps, params):
    """:func:`idm_accel` of a car whose :func:`idm_free_term` is ``free`` (unused by 'eq10')."""
    if params[7] == 1:
        return eq10_traffic_accel(v_mps, v_desired_mps, gap_m, v_lead_mps, params)
    return _idm_with_free(free, v_mps, gap_m, v_lead_mps, params)


@kernel
def free_terms(v, v_desired, order, m, params, out):
    """:func:`idm_free_term` of the cars ``order[:m]`` into ``out`` (N,) (nothing for 'eq10')."""
    if params[7] == 1:
        return
    for q in range(m):
        i = order[q]
        out[i] = idm_free_term(v[i], v_desired[i], params)


@kernel
def eq10_traffic_accel(v_mps, v_desired_mps, gap_m, v_lead_mps, params):
    """Eq. 10 acceleration [m/s^2] of a car at speed ``v`` behind a leader ``gap_m`` ahead.

    ``params`` is ``IDMParams.kernel_args()`` (its eq10_* fields). The free-road term
    ``alpha (v_des - v)`` and, with a leader (``gap_m`` < +inf), the following term
    ``alpha (v_lead - v) + alpha^2 / 4 (gap - s0 - T v)``: the smaller wins, clipped to
    [-decel_max, accel_max].
    """
    alpha, s0, time_gap, a_max, b_max = params[8], params[9], params[10], params[11], params[12]
    acc = alpha * (v_desired_mps - v_mps)
    if gap_m < np.inf:
        d_s = s0 + time_gap * v_mps
        follow = alpha * (v_lead_mps - v_mps) + 0.25 * alpha * alpha * (gap_m - d_s)
        acc = min(acc, follow)
    return min(max(acc, -b_max), a_max)


@kernel
def sort_by_x(x, v, length, present, order):
    """Sort the present same-direction cars of one environment by x; returns (m, longest).

    ``order`` (N,) is a permutation of the car slots, reordered in place: its first m entries
    become the present cars with speed ``v`` >= 0 in increasing ``x`` (ties keep their order
    in ``order``), the other slots follow in any order. ``longest`` is the largest ``length``
    [m] among the m. An insertion sort: any permutation is a valid start, and the order of
    the step before, where few cars have overtaken, makes it about N steps instead of N^2 / 4.
    """
    m = 0
    longest = 0.0
    for q in range(x.shape[0]):
        i = order[q]
        if present[i] and v[i] >= 0.0:
            # order[:m] holds the sorted cars, order[m:q] the others: one of those moves to
            # q, and car i is inserted into the sorted ones.
            if m < q:
                order[q] = order[m]
            k = m
            while k > 0 and x[order[k - 1]] > x[i]:
                order[k] = order[k - 1]
                k -= 1
            order[k] = i
            m += 1
            longest = max(longest, length[i])
    return m, longest


@kernel
def idm_accels(ex, ey, ety, ev, el, ew, x, v, veh, present, params, acc):
    """IDM accelerations [m/s^2] of the cars of one environment, written into ``acc`` (N,).

    ``x`` and ``v`` (N,) are the cars' x [m] and speed [m/s] (the simulator's, or a
    prediction's); ``veh`` (N, 8) gives their y, target y, width, length and desired speed
    and ``present`` (N,) which of them exist. Each present same-direction car follows the
    nearest present same-direction car ahead of it whose band overlaps its own (within
    ``lateral_margin_m``; a band runs from the car's y to its target y), the ego included (at
    x ``ex``, band from y ``ey`` to ``ety``, speed ``ev``, length ``el``, width ``ew``);
    oncoming and absent cars get 0 (they keep their speed).

    :func:`sort_by_x` from the slot order, then :func:`idm_accels_sorted`; a caller that steps
    the same cars again keeps its order and calls the two itself.
    """
    order = np.arange(x.shape[0])
    m, longest = sort_by_x(x, v, veh[:, VEH_LENGTH], present, order)
    free = np.empty(x.shape[0])
    free_terms(v, veh[:, VEH_VDES], order, m, params, free)
    idm_accels_sorted(ex, ey, ety, ev, el, ew, x, v, veh, order, m, longest, free, params,
                      acc)


@kernel
def idm_accels_sorted(ex, ey, ety, ev, el, ew, x, v, veh, order, m, longest, free, params, acc):
    """:func:`idm_accels` given the cars' x order and free-road terms.

    ``order``, ``m`` and ``longest`` are :func:`sort_by_x`'s on the same ``x`` and ``v``,
    ``free`` (N,) :func:`free_terms`'s.

    Each car scans forward in the order only until no car farther ahead can be nearer
    (bumper to bumper, with the longest car's length): the same leader as a scan of every
    pair (ties to the lower slot), in about N log N instead of N^2 steps. Two bands overlap
    when their distance (below 0 for an overlap) is less than the half widths plus the
    margin; for two cars keeping their lanes that is ``|y_i - y_j|``, bit for bit.
    """
    margin = params[6]
    e_lo, e_hi = min(ey, ety), max(ey, ety)
    for i in range(x.shape[0]):
        acc[i] = 0.0
    for p in range(m):
        i = order[p]
        xi, wi, li = x[i], veh[i, VEH_WIDTH], veh[i, VEH_LENGTH]
        lo = min(veh[i, VEH_Y], veh[i, VEH_TARGET_Y])
        hi = max(veh[i, VEH_Y], veh[i, VEH_TARGET_Y])
        gap = np.inf
        lead = -1
        v_lead = 0.0
        reach = 0.5 * (ew + wi) + margin
        if ev >= 0.0 and ex > xi and max(e_lo - hi, lo - e_hi) < reach:
            gap = ex - xi - 0.5 * (el + li)
            v_lead = ev
        for q in range(p + 1, m):
            j = order[q]
            if x[j] - xi - 0.5 * (longest + li) > gap:
                break                         # every car from here on is farther
            if x[j] <= xi:
                continue
            reach = 0.5 * (veh[j, VEH_WIDTH] + wi) + margin
            yj, tj = veh[j, VEH_Y], veh[j, VEH_TARGET_Y]
            if max(min(yj, tj) - hi, lo - max(yj, tj)) < reach:      # the bands' distance
                g = x[j] - xi - 0.5 * (veh[j, VEH_LENGTH] + li)
                if g < gap or (g == gap and lead >= 0 and j < lead):
                    gap = g
                    lead = j
                    v_lead = v[j]
        acc[i] = traffic_accel(free[i], v[i], veh[i, VEH_VDES], gap, v_lead, params)
