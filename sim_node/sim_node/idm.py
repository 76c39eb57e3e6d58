"""Intelligent Driver Model for the non-ego cars, vectorised over a batch of environments.

Every same-direction car follows the nearest car ahead that overlaps it laterally, the ego
included, so an ego that cuts in makes the car behind brake (which the reward's r3 term sees).
Oncoming cars drive at constant speed: they are the hazard the decision layer has to time.
"""

from dataclasses import dataclass, fields
import math

import numpy as np

from highway_common.jit import float_fields, kernel
from highway_common.world import VEH_LENGTH, VEH_VDES, VEH_WIDTH, VEH_Y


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

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f'IDMParams.{f.name} must be finite and >= 0, got {value!r}')
        for name in ('accel_max_mps2', 'decel_comfort_mps2', 'delta'):
            if getattr(self, name) <= 0:
                raise ValueError(f'IDMParams.{name} must be > 0, got {getattr(self, name)}')

    def kernel_args(self):
        """The fields as a float tuple, in declaration order, for the compiled functions."""
        return float_fields(self)


@kernel
def idm_accel(v_mps, v_desired_mps, gap_m, v_lead_mps, params):
    """IDM acceleration [m/s^2] at speed ``v`` behind a leader ``gap_m`` ahead (+inf: none).

    ``params`` is ``IDMParams.kernel_args()``. The interaction term uses the bumper-to-bumper
    gap, floored at 0.1 m; the result is clipped to [-decel_limit, accel_max]. A car whose
    desired speed is 0 stays stopped (the IDM's free term would start it at a_max).
    """
    a_max, b_comf, b_limit, time_gap, s0, delta, _ = params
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
def idm_accels(ex, ey, ev, el, ew, x, v, veh, present, params, acc):
    """IDM accelerations [m/s^2] of the cars of one environment, written into ``acc`` (N,).

    ``x`` and ``v`` (N,) are the cars' x [m] and speed [m/s] (the simulator's, or a
    prediction's); ``veh`` (N, 6) gives their y, width, length and desired speed and
    ``present`` (N,) which of them exist. Each present same-direction car follows the nearest
    present same-direction car ahead of it that overlaps it laterally (within
    ``lateral_margin_m``), the ego included (at x ``ex``, y ``ey``, speed ``ev``, length
    ``el``, width ``ew``); oncoming and absent cars get 0 (they keep their speed).
    """
    n = x.shape[0]
    margin = params[6]
    for i in range(n):
        acc[i] = 0.0
        if not present[i] or v[i] < 0.0:
            continue
        xi, yi, wi, li = x[i], veh[i, VEH_Y], veh[i, VEH_WIDTH], veh[i, VEH_LENGTH]
        gap = np.inf
        v_lead = 0.0
        if ev >= 0.0 and ex > xi and abs(ey - yi) < 0.5 * (ew + wi) + margin:
            gap = ex - xi - 0.5 * (el + li)
            v_lead = ev
        for j in range(n):
            if j == i or not present[j] or v[j] < 0.0 or x[j] <= xi:
                continue
            if abs(veh[j, VEH_Y] - yi) < 0.5 * (veh[j, VEH_WIDTH] + wi) + margin:
                g = x[j] - xi - 0.5 * (veh[j, VEH_LENGTH] + li)
                if g < gap:
                    gap = g
                    v_lead = v[j]
        acc[i] = idm_accel(v[i], veh[i, VEH_VDES], gap, v_lead, params)
