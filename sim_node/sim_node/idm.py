"""Longitudinal model of the non-ego cars (IDM or eq. 10), vectorised over a batch.

Every same-direction car follows the nearest car ahead that overlaps it laterally, the ego
included, so an ego that cuts in makes the car behind brake (which the reward's r3 term sees).
Oncoming cars drive at constant speed: they are the hazard the decision layer has to time.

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
from highway_common.world import VEH_LENGTH, VEH_VDES, VEH_WIDTH, VEH_Y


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
    a_max, b_comf, b_limit, time_gap, s0, delta = (params[0], params[1], params[2], params[3],
                                                   params[4], params[5])
    v = max(v_mps, 0.0)
    if v_desired_mps > 0.0:
        free = 1.0 - (v / v_desired_mps) ** delta
    else:
        free = -1.0 if v > 0.0 else 0.0
    interaction = 0.0
    if gap_m < np.inf:
        s_star = s0 + v * time_gap + v * (v - v_lead_mps) / (2.0 * math.sqrt(a_max * b_comf))
        interaction = (max(s_star, s0) / max(gap_m, 0.1)) ** 2
    return min(max(a_max * (free - interaction), -b_limit), a_max)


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
def idm_accels(ex, ey, ev, el, ew, x, v, veh, present, params, acc):
    """IDM accelerations [m/s^2] of the cars of one environment, written into ``acc`` (N,).

    ``x`` and ``v`` (N,) are the cars' x [m] and speed [m/s] (the simulator's, or a
    prediction's); ``veh`` (N, 8) gives their y, width, length and desired speed and
    ``present`` (N,) which of them exist. Each present same-direction car follows the nearest
    present same-direction car ahead of it that overlaps it laterally (within
    ``lateral_margin_m``), the ego included (at x ``ex``, y ``ey``, speed ``ev``, length
    ``el``, width ``ew``); oncoming and absent cars get 0 (they keep their speed).

    The cars are sorted by x once, and each car scans forward only until no car farther ahead
    can be nearer (bumper to bumper, with the longest car's length): the same leader as a
    scan of every pair (ties to the lower slot), in about N log N instead of N^2 steps.
    """
    n = x.shape[0]
    margin = params[6]
    order = np.empty(n, dtype=np.int64)
    m = 0
    longest = 0.0
    for i in range(n):
        acc[i] = 0.0
        if present[i] and v[i] >= 0.0:
            # Insertion into the x order of the same-direction cars (n is small).
            k = m
            while k > 0 and x[order[k - 1]] > x[i]:
                order[k] = order[k - 1]
                k -= 1
            order[k] = i
            m += 1
            longest = max(longest, veh[i, VEH_LENGTH])
    for p in range(m):
        i = order[p]
        xi, yi, wi, li = x[i], veh[i, VEH_Y], veh[i, VEH_WIDTH], veh[i, VEH_LENGTH]
        gap = np.inf
        lead = -1
        v_lead = 0.0
        if ev >= 0.0 and ex > xi and abs(ey - yi) < 0.5 * (ew + wi) + margin:
            gap = ex - xi - 0.5 * (el + li)
            v_lead = ev
        for q in range(p + 1, m):
            j = order[q]
            if x[j] - xi - 0.5 * (longest + li) > gap:
                break                         # every car from here on is farther
            if x[j] <= xi:
                continue
            if abs(veh[j, VEH_Y] - yi) < 0.5 * (veh[j, VEH_WIDTH] + wi) + margin:
                g = x[j] - xi - 0.5 * (veh[j, VEH_LENGTH] + li)
                if g < gap or (g == gap and lead >= 0 and j < lead):
                    gap = g
                    lead = j
                    v_lead = v[j]
        acc[i] = idm_accel(v[i], veh[i, VEH_VDES], gap, v_lead, params)
