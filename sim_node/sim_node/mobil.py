"""Lane changes of the same-direction cars: MOBIL decisions and rate-limited lateral motion.

MOBIL (Kesting, Treiber and Helbing, "Minimizing overall braking induced by lane changes")
lets a car c change to an adjacent lane when the change is safe for the car n that would
follow it there and when its own gain in IDM acceleration, plus a politeness share of the
gains of the cars behind it, beats a threshold::

    safe:      a_n' >= -b_safe   and both bumper gaps (to the new leader, to n) >= min_gap
    incentive: a_c' - a_c + p ((a_n' - a_n) + (a_o' - a_o)) > a_th + a_bias   (to the left)
                                                             > a_th - a_bias   (to the right)

Primes mark the accelerations after the change, o is the car that follows c now. The keep-right
bias makes the rule asymmetric (the European one): with a_bias > a_th a car on a free road
returns to the lane on its right. Lane 0 is the rightmost lane. Accelerations come from
:func:`sim_node.idm.idm_accel` with the simulator's IDM parameters; the ego takes part as a car
of its own speed, size and a desired speed that the caller gives.

A decision only writes the lane centre a car heads for (``VEH_TARGET_Y``); :func:`lateral_step`
then moves it there over a finite time, rate-limited first order, so a car never jumps across
a lane. ``docs/traffic.md`` describes the model for users.
"""

from dataclasses import dataclass, fields
import math

import numpy as np

from highway_common.jit import kernel
from highway_common.world import (VEH_LENGTH, VEH_TARGET_Y, VEH_VDES, VEH_VX, VEH_VY, VEH_WIDTH,
                                  VEH_X, VEH_Y)

from .idm import free_terms, idm_free_term, sort_by_x, traffic_accel

NO_CAR = -1
"""Neighbour index meaning: no such car."""

EGO = -2
"""Neighbour index meaning: the ego."""

LANE_TOL_M = 1e-6
"""A car whose y is within this of its target lane centre is not changing lane [m]."""


@dataclass(frozen=True)
class MobilParams:
    """Parameters of the MOBIL lane changes and the lateral motion of the other cars."""

    politeness: float = 0.3
    """Politeness factor p: the weight of the followers' acceleration gains (>= 0)."""

    threshold_mps2: float = 0.2
    """Changing threshold a_th: the least net acceleration gain a change needs [m/s^2]."""

    safe_decel_mps2: float = 4.0
    """Safe deceleration b_safe: the hardest the new follower, or the changer behind its new
    leader, may have to brake [m/s^2]."""

    keep_right_bias_mps2: float = 0.2
    """Keep-right bias a_bias: a change to the right needs an incentive above a_th - a_bias,
    one to the left above a_th + a_bias [m/s^2]."""

    lateral_speed_mps: float = 1.0
    """Largest lateral speed |vy| of a lane change [m/s] (> 0)."""

    lateral_gain_per_s: float = 1.0
    """Gain of the lateral motion: vy = clip(gain * (target_y - y), +-lateral_speed) [1/s]."""

    min_gap_m: float = 2.0
    """Bumper-to-bumper gap a change needs to the new leader and to the new follower [m]."""

    decision_interval_steps: int = 5
    """Steps between two decisions of a car: slot i decides on steps with
    (step + i) % interval == 0, so the cars take turns (at 5 Hz, 5 is once a second)."""

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == 'decision_interval_steps':
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
                        or value < 1:
                    raise ValueError(f'MobilParams.{f.name} must be an integer >= 1, '
                                     f'got {value!r}')
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) \
                    or not math.isfinite(value) or value < 0:
                raise ValueError(f'MobilParams.{f.name} must be finite and >= 0, '
                                 f'got {value!r}')
        for name in ('lateral_speed_mps', 'lateral_gain_per_s'):
            if getattr(self, name) <= 0:
                raise ValueError(f'MobilParams.{name} must be > 0, got {getattr(self, name)}')

    def kernel_args(self):
        """The fields as a tuple in declaration order (floats; the interval as an int)."""
        return tuple(int(getattr(self, f.name)) if f.name == 'decision_interval_steps'
                     else float(getattr(self, f.name)) for f in fields(self))


@kernel
def _kinematics(k, me, veh, free):
    """(x, speed, desired speed, length, IDM free term) of car ``k`` or, for EGO, the ego.

    ``me`` is the ego's (x, speed, length, desired speed, free term), ``free`` (N,) the
    cars' free terms (:func:`sim_node.idm.free_terms`).
    """
    if k == EGO:
        return me[0], me[1], me[3], me[2], me[4]
    return veh[k, VEH_X], veh[k, VEH_VX], veh[k, VEH_VDES], veh[k, VEH_LENGTH], free[k]


@kernel
def _accel_behind(f, lead, me, veh, free, idm):
    """IDM acceleration [m/s^2] of car ``f`` (an index or EGO) behind ``lead`` (or NO_CAR)."""
    fx, fv, fvd, fl, ff = _kinematics(f, me, veh, free)
    if lead == NO_CAR:
        return traffic_accel(ff, fv, fvd, np.inf, 0.0, idm)
    lx, lv, _, ll, _ = _kinematics(lead, me, veh, free)
    return traffic_accel(ff, fv, fvd, lx - fx - 0.5 * (ll + fl), lv, idm)


OWN, RIGHT, LEFT = 0, 1, 2
"""Rows of :func:`_neighbours`'s output: the car's own lane, the lane right of it, left."""


@kernel
def _neighbours(i, p, own_y, right_y, left_y, use_right, use_left, ex, ey, ety, el, ew, veh,
                present, order, m, longest, margin, out):
    """Car ``i``'s leader and follower in three lanes, centred at the given y [m], at once.

    Row k of ``out`` (3, 5) gets (leader, leader gap, follower, follower gap, blocked) of
    lane k (:data:`OWN`, :data:`RIGHT`, :data:`LEFT`): indices (EGO, NO_CAR) and
    bumper-to-bumper gaps [m] (+inf without a car), ``blocked`` 1.0 when an oncoming car in
    the lane has not yet passed car ``i``. A car belongs to a lane when its y or the lane
    centre it heads for overlaps car ``i`` placed there (half widths plus ``margin``), so two
    cars cannot start into the same gap from both sides. The ego, whose path covers the y
    from ``ey`` to ``ety`` (the simulator passes its y and the end of its path, widened to
    where the path swings out: ``sim_node.simulator.ego_band``), belongs to every lane that
    the band between the two overlaps: a car does not start into the lane the ego is
    changing to, or swinging into. On equal gaps the ego, then the
    lower slot, wins.

    ``order``, ``m``, ``longest`` are :func:`sim_node.idm.sort_by_x`'s, ``p`` is car ``i``'s
    place in the order. The search walks out from ``p`` both ways and stops where no car
    farther out can be nearer in any lane it looks at (the own lane, and the right / left
    one when ``use_right`` / ``use_left``; the rows of the others hold only the ego); the
    oncoming cars, after the m, are all looked at.
    """
    xi, wi, li = veh[i, VEH_X], veh[i, VEH_WIDTH], veh[i, VEH_LENGTH]
    lanes = (own_y, right_y, left_y)
    _ego_rows(xi, wi, li, lanes, ex, ey, ety, el, ew, margin, out)
    reach_max = 0.5 * (longest + li)
    for q in range(p + 1, m):                       # ahead (and level with it)
        j = order[q]
        xj = veh[j, VEH_X]
        if xj > xi and xj - xi - reach_max > _farthest(out, 1, use_right, use_left):
            break                                   # every car from here on is farther
        _consider(j, xi, wi, li, xj > xi, own_y, right_y, left_y, use_right, use_left, veh,
                  margin, out)
    for q in range(p - 1, -1, -1):                  # behind
        j = order[q]
        xj = veh[j, VEH_X]
        if xi - xj - reach_max > _farthest(out, 3, use_right, use_left):
            break
        _consider(j, xi, wi, li, False, own_y, right_y, left_y, use_right, use_left, veh,
                  margin, out)
    for q in range(m, order.shape[0]):              # oncoming (and absent) cars
        j = order[q]
        if present[j] and veh[j, VEH_VX] < 0.0 \
                and veh[j, VEH_X] + 0.5 * (veh[j, VEH_LENGTH] + li) > xi:
            reach = 0.5 * (veh[j, VEH_WIDTH] + wi) + margin
            for k in range(3):
                if (k != RIGHT or use_right) and (k != LEFT or use_left) and (
                        abs(veh[j, VEH_Y] - lanes[k]) < reach
                        or abs(veh[j, VEH_TARGET_Y] - lanes[k]) < reach):
                    out[k, 4] = 1.0


@kernel
def _farthest(out, col, use_right, use_left):
    """The largest gap in column ``col`` of the rows :func:`_neighbours` searches."""
    farthest = out[OWN, col]
    if use_right:
        farthest = max(farthest, out[RIGHT, col])
    if use_left:
        farthest = max(farthest, out[LEFT, col])
    return farthest


@kernel
def _ego_rows(xi, wi, li, lanes, ex, ey, ety, el, ew, margin, out):
    """Start :func:`_neighbours`' rows: no car, nothing blocked, the ego where it belongs."""
    ego_lo, ego_hi = min(ey, ety) - 0.5 * (ew + wi) - margin, max(ey, ety) + 0.5 * (ew + wi) \
        + margin
    for k in range(3):
        out[k, 0], out[k, 1], out[k, 2], out[k, 3], out[k, 4] = NO_CAR, np.inf, NO_CAR, \
            np.inf, 0.0
        if ego_lo < lanes[k] < ego_hi:
            if ex > xi:
                out[k, 0], out[k, 1] = EGO, ex - xi - 0.5 * (el + li)
            else:
                out[k, 2], out[k, 3] = EGO, xi - ex - 0.5 * (el + li)


@kernel
def _consider(j, xi, wi, li, ahead, own_y, right_y, left_y, use_right, use_left, veh, margin,
              out):
    """Same-direction car ``j`` as the leader or follower of car ``i``, lane by lane.

    Car ``i`` is at x ``xi`` with width ``wi`` and length ``li``; ``j`` is ahead of it when
    ``ahead``. Every lane of :func:`_neighbours` that ``j`` belongs to is updated.
    """
    yj, target_y = veh[j, VEH_Y], veh[j, VEH_TARGET_Y]
    reach = 0.5 * (veh[j, VEH_WIDTH] + wi) + margin
    gap = (veh[j, VEH_X] - xi if ahead else xi - veh[j, VEH_X]) - 0.5 * (veh[j, VEH_LENGTH] + li)
    col = 0 if ahead else 2
    if abs(yj - own_y) < reach or abs(target_y - own_y) < reach:
        _offer(j, gap, OWN, col, out)
    if use_right and (abs(yj - right_y) < reach or abs(target_y - right_y) < reach):
        _offer(j, gap, RIGHT, col, out)
    if use_left and (abs(yj - left_y) < reach or abs(target_y - left_y) < reach):
        _offer(j, gap, LEFT, col, out)


@kernel
def _offer(j, gap, row, col, out):
    """Car ``j`` at ``gap`` replaces ``out[row]``'s leader (col 0) or follower (2) if better.

    On equal gaps the ego, then the lower slot, wins.
    """
    best = int(out[row, col])
    if gap < out[row, col + 1] or (gap == out[row, col + 1] and best != EGO and j < best):
        out[row, col], out[row, col + 1] = j, gap


@kernel
def _target_lane_terms(i, nb, me, veh, free, idm, mobil):
    """(a_c', a_n' - a_n) of car ``i`` changing to the lane of neighbours ``nb`` [m/s^2].

    ``nb`` is that lane's row of :func:`_neighbours`. a_c' is -inf when the change is
    unsafe: an oncoming car ahead in the lane, a bumper gap below ``min_gap_m``, a new
    follower that would brake harder than ``safe_decel_mps2``, or the changer itself
    braking harder than that behind its new leader (a fast car does not cut in behind a
    slow one at a short gap). The cheap gap checks come first: most refusals cost no IDM
    evaluation.
    """
    lead, lead_gap, fol, fol_gap = int(nb[0]), nb[1], int(nb[2]), nb[3]
    if nb[4] > 0.0 or lead_gap < mobil[6] or fol_gap < mobil[6]:
        return -np.inf, 0.0
    a_n_new = 0.0
    if fol != NO_CAR:
        a_n_new = _accel_behind(fol, i, me, veh, free, idm)
        if a_n_new < -mobil[2]:
            return -np.inf, 0.0
    a_c_new = _accel_behind(i, lead, me, veh, free, idm)
    if a_c_new < -mobil[2]:
        return -np.inf, 0.0
    if fol == NO_CAR:
        return a_c_new, 0.0
    return a_c_new, a_n_new - _accel_behind(fol, lead, me, veh, free, idm)


@kernel
def _own_lane_terms(i, nb, me, veh, free, idm):
    """(a_c, a_o' - a_o) of car ``i`` in its own lane (neighbours ``nb``) [m/s^2].

    a_c is its acceleration now, a_o' - a_o what its follower o would gain if it left.
    """
    lead, fol = int(nb[0]), int(nb[2])
    a_c = _accel_behind(i, lead, me, veh, free, idm)
    if fol == NO_CAR:
        return a_c, 0.0
    return a_c, (_accel_behind(fol, lead, me, veh, free, idm)
                 - _accel_behind(fol, i, me, veh, free, idm))


@kernel
def _decide_car(i, p, me, ey, ety, ew, veh, present, order, m, longest, free, usable_lanes,
                lane_w, idm, mobil, nb):
    """The lane car ``i`` changes to (an index in [0, usable_lanes)), or -1 to keep its own.

    ``p`` is its place in the x order (``order``, ``m``, ``longest``: see
    :func:`_neighbours`), ``me`` and ``free`` are :func:`_kinematics`'s; ``nb`` (3, 5) is
    scratch space for :func:`_neighbours`.
    """
    ex, el = me[0], me[2]
    lane = int(np.floor(veh[i, VEH_TARGET_Y] / lane_w))
    if lane < 0 or lane >= usable_lanes:
        return -1
    _neighbours(i, p, veh[i, VEH_TARGET_Y], (lane - 0.5) * lane_w, (lane + 1.5) * lane_w,
                lane > 0, lane + 1 < usable_lanes, ex, ey, ety, el, ew, veh, present, order, m,
                longest, idm[6], nb)
    best_lane, best_margin = -1, 0.0
    own_known, a_c, old_gain = False, 0.0, 0.0
    for side in (-1, 1):                  # -1: to the right (lane 0 is the rightmost)
        target = lane + side
        if target < 0 or target >= usable_lanes:
            continue
        a_c_new, new_gain = _target_lane_terms(i, nb[RIGHT if side < 0 else LEFT], me, veh,
                                               free, idm, mobil)
        if a_c_new == -np.inf:
            continue
        if not own_known:
            a_c, old_gain = _own_lane_terms(i, nb[OWN], me, veh, free, idm)
            own_known = True
        incentive = a_c_new - a_c + mobil[0] * (new_gain + old_gain)
        margin = incentive - (mobil[1] + side * mobil[3])
        if margin > best_margin:
            best_lane, best_margin = target, margin
    return best_lane


@kernel
def mobil_decide(step, ex, ey, ety, ev, el, ew, ego_v_des, veh, present, usable_lanes, lane_w,
                 idm, mobil):
    """MOBIL lane-change decisions of the cars of one environment; returns how many started.

    ``step`` is the environment's decision step count; the ego is at x ``ex`` [m] on a path
    that covers the y from ``ey`` to ``ety`` [m] (its y and the lane it heads for, in the
    simulator also as far as the path swings out), speed ``ev`` [m/s], length ``el``, width
    ``ew`` [m] and counts as a car with desired speed ``ego_v_des`` [m/s] in every lane
    from ``ey`` to ``ety``. ``veh`` (N, 8) and ``present`` (N,) are the
    environment's cars, lanes 0 .. ``usable_lanes`` - 1 of width ``lane_w`` [m] carry the
    same-direction traffic,
    ``idm`` is ``IDMParams.kernel_args()`` and ``mobil`` ``MobilParams.kernel_args()``.

    A present same-direction car (vx >= 0) that is not changing lane (y within LANE_TOL_M of
    its target) and whose turn it is ((step + i) % interval == 0) looks at the lanes left and
    right of its own within the usable ones; when a change is safe and its incentive beats
    the threshold of its side (the better margin wins when both do), the new lane's centre is
    written into ``veh[i, VEH_TARGET_Y]``. Oncoming and absent cars are never touched.

    The cars are sorted by x first (:func:`sim_node.idm.sort_by_x`); the simulator, which
    keeps their order from step to step, calls :func:`mobil_decide_sorted` itself.
    """
    order = np.arange(veh.shape[0])
    m, longest = sort_by_x(veh[:, VEH_X], veh[:, VEH_VX], veh[:, VEH_LENGTH], present, order)
    free = np.empty(veh.shape[0])
    free_terms(veh[:, VEH_VX], veh[:, VEH_VDES], order, m, idm, free)
    return mobil_decide_sorted(step, ex, ey, ety, ev, el, ew, ego_v_des, veh, present, order, m,
                               longest, free, usable_lanes, lane_w, idm, mobil)


@kernel
def mobil_decide_sorted(step, ex, ey, ety, ev, el, ew, ego_v_des, veh, present, order, m,
                        longest, free, usable_lanes, lane_w, idm, mobil):
    """:func:`mobil_decide` given the cars' x order and IDM free terms.

    ``order``, ``m`` and ``longest`` are :func:`sim_node.idm.sort_by_x`'s on the cars' x and
    speed, ``free`` :func:`sim_node.idm.free_terms`'s. The cars decide in slot order, as in
    :func:`mobil_decide`.
    """
    me = (ex, ev, el, ego_v_des, idm_free_term(ev, ego_v_des, idm))
    interval = mobil[7]
    started = 0
    nb = np.empty((3, 5))
    first = (interval - step % interval) % interval      # (step + first) % interval == 0
    for i in range(first, veh.shape[0], interval):
        if not present[i] or veh[i, VEH_VX] < 0.0:
            continue
        if abs(veh[i, VEH_Y] - veh[i, VEH_TARGET_Y]) >= LANE_TOL_M:
            continue
        p = 0
        while order[p] != i:                # its place in the x order
            p += 1
        target = _decide_car(i, p, me, ey, ety, ew, veh, present, order, m, longest, free,
                             usable_lanes, lane_w, idm, mobil, nb)
        if target >= 0:
            veh[i, VEH_TARGET_Y] = (target + 0.5) * lane_w
            started += 1
    return started


@kernel
def lateral_step(veh, present, dt, mobil):
    """Move each present car of one environment ``dt`` seconds toward its VEH_TARGET_Y.

    Rate-limited first order: vy = clip(gain * (target_y - y), +-lateral_speed), y += vy dt,
    never past the target; a car within LANE_TOL_M of it is put exactly on it. VEH_VY gets the
    step's mean lateral speed [m/s] (0 once on target). So |dy| <= lateral_speed * dt per call.
    """
    lat_speed, gain = mobil[4], mobil[5]
    for i in range(veh.shape[0]):
        if not present[i]:
            continue
        err = veh[i, VEH_TARGET_Y] - veh[i, VEH_Y]
        if abs(err) < LANE_TOL_M:
            veh[i, VEH_Y] = veh[i, VEH_TARGET_Y]
            veh[i, VEH_VY] = 0.0
            continue
        vy = min(max(gain * err, -lat_speed), lat_speed)
        if abs(vy) * dt >= abs(err):
            veh[i, VEH_Y] = veh[i, VEH_TARGET_Y]
            veh[i, VEH_VY] = err / dt
            continue
        veh[i, VEH_Y] += vy * dt
        veh[i, VEH_VY] = vy
        if abs(veh[i, VEH_TARGET_Y] - veh[i, VEH_Y]) < LANE_TOL_M:
            veh[i, VEH_Y] = veh[i, VEH_TARGET_Y]
