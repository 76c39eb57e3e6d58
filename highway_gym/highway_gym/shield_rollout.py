"""The shield's compiled rollout (``highway_gym.shield`` describes what it does).

:func:`shield_batch` masks a batch on one core, :func:`shield_batch_parallel` spreads large
batches over every core; both compute each environment with :func:`_shield_env`, so they
give the same masks.
"""


import numpy as np

from controller_node.longitudinal import eq10_accel, front_vehicle
from highway_common.jit import kernel, parallel_kernel, prange
from highway_common.path import eval_quintic
from highway_common.world import (EGO_LENGTH, EGO_VX, EGO_WIDTH, EGO_X, EGO_Y, VEH_LENGTH,
                                  VEH_TARGET_Y, VEH_VX, VEH_WIDTH, VEH_X, VEH_Y)
from planner_node.quintic import solve_quintic
from sim_node.idm import idm_accels


@kernel
def _plan_action(a, d_max, lane_w, x0, y0, dy, ddy, v, planner, out):
    """Plan target action ``a`` from the ego's state as the decision step does (eqs. 6, 7).

    The target is the centre of lane ``a // d_max``, ``v * (a % d_max + 1)`` metres ahead.
    Writes the coefficients into ``out`` and returns :func:`solve_quintic`'s
    ``(length_m, feasible)``.
    """
    y_target = (a // d_max + 0.5) * lane_w
    return solve_quintic(x0, y0, dy, ddy, x0 + v * (a % d_max + 1), y_target, v, planner, out)


@kernel
def _advance(b, t0, ex, ey, ev, el, ew, px0, plen, py0, c, target_y, veh, present, v_max,
             road_w, half_corridor, ctrl, idm, n_steps, dt, long_margin, lat_margin, use_idm,
             x, v, acc):
    """Roll the ego along one path for ``n_steps`` from (ex, ey, ev) at time ``t0`` [s].

    ``x`` and ``v`` (N,) hold the predicted cars' x [m] and speed [m/s] and are advanced in
    place; ``acc`` is scratch. Returns ``(conflict_s, ex, ey, ev)``: the time of the first
    conflict (+inf: none) and the ego's state at the end (or at the conflict).
    """
    n = veh.shape[1]
    for i in range(n):
        acc[i] = 0.0
    for k in range(n_steps):
        # 1. The ego's command (eq. 10) from the predicted state at the start of the step.
        gap, v_front = front_vehicle(ex, ey, target_y, el, half_corridor, x, veh[b, :, VEH_Y],
                                     v, veh[b, :, VEH_LENGTH], present[b])
        a_ego = eq10_accel(ev, v_max, gap, v_front, ctrl)
        # 2. The other cars: IDM behind the nearest same-direction car (the ego included) whose
        #    band overlaps theirs, as the simulator does, but with the ego's band its y only
        #    (no car is predicted to yield to the ego's lane change); oncoming cars keep their
        #    speed.
        if use_idm:
            idm_accels(ex, ey, ey, ev, el, ew, x, v, veh[b], present[b], idm, acc)
        # 3. Advance the ego along the path (it stops, it does not reverse) and the cars.
        ev_new = max(ev + a_ego * dt, 0.0)
        ex_new = ex + 0.5 * (ev + ev_new) * dt
        ey_new = eval_quintic(ex_new, px0, plen, py0, c)[0]
        y_lo = min(ey, ey_new)
        y_hi = max(ey, ey_new)
        # Leaving the road is a conflict too (the simulator ends the episode as off road).
        conflict = y_lo - 0.5 * ew < 0.0 or y_hi + 0.5 * ew > road_w
        for i in range(n):
            if not present[b, i]:
                continue
            vi_new = max(v[i] + acc[i] * dt, 0.0) if v[i] >= 0.0 else v[i]
            xi_new = x[i] + 0.5 * (v[i] + vi_new) * dt
            # 4. Swept overlap test with margins: the relative x interval of the step against
            #    the half lengths, the ego's lateral range of the step against the half widths.
            dx0 = x[i] - ex
            dx1 = xi_new - ex_new
            half_l = 0.5 * (veh[b, i, VEH_LENGTH] + el) + long_margin
            half_w = 0.5 * (veh[b, i, VEH_WIDTH] + ew) + lat_margin
            car_lo = min(veh[b, i, VEH_Y], veh[b, i, VEH_TARGET_Y])  # its band, lane change
            car_hi = max(veh[b, i, VEH_Y], veh[b, i, VEH_TARGET_Y])  # included
            if (min(dx0, dx1) < half_l and max(dx0, dx1) > -half_l
                    and y_lo < car_hi + half_w and y_hi > car_lo - half_w):
                conflict = True
            x[i] = xi_new
            v[i] = vi_new
        if conflict:
            return t0 + (k + 1) * dt, ex, ey, ev
        ex, ey, ev = ex_new, ey_new, ev_new
    return np.inf, ex, ey, ev


@kernel
def _first_conflict(b, ex0, ey0, ev0, el, ew, px0, plen, py0, c, target_y, veh, present,
                    keep_action, d_max, lane_w, v_max, road_lanes, half_corridor, planner, ctrl,
                    idm, n_steps, n_commit, dt, long_margin, lat_margin, use_idm, x, v, acc,
                    x_commit, v_commit, escape):
    """Conflict time [s] of one candidate path: committed to, then with the best escape.

    The ego follows the path for ``n_commit`` steps; a conflict there is the answer. From the
    state reached, the path itself and every target action planned from there (the escapes)
    are rolled out to the horizon; the latest first conflict among them is returned (+inf:
    some continuation stays clear). With ``n_commit == n_steps`` the path alone is judged.
    Escapes only target the ``road_lanes`` lanes of the episode's road.
    """
    road_w = road_lanes * lane_w
    for i in range(veh.shape[1]):
        x[i] = veh[b, i, VEH_X]
        v[i] = veh[b, i, VEH_VX]
    t, ex, ey, ev = _advance(b, 0.0, ex0, ey0, ev0, el, ew, px0, plen, py0, c, target_y, veh,
                             present, v_max, road_w, half_corridor, ctrl, idm, n_commit, dt,
                             long_margin, lat_margin, use_idm, x, v, acc)
    if t < np.inf or n_commit >= n_steps:
        return t
    x_commit[:] = x
    v_commit[:] = v
    t0 = n_commit * dt
    rest = n_steps - n_commit
    best = _advance(b, t0, ex, ey, ev, el, ew, px0, plen, py0, c, target_y, veh, present,
                    v_max, road_w, half_corridor, ctrl, idm, rest, dt, long_margin, lat_margin,
                    use_idm, x, v, acc)[0]
    if best == np.inf:
        return best
    _, dy, ddy = eval_quintic(ex, px0, plen, py0, c)
    for e in range(min(keep_action, road_lanes * d_max)):
        length, ok = _plan_action(e, d_max, lane_w, ex, ey, dy, ddy, ev, planner, escape)
        if not ok:
            continue
        x[:] = x_commit
        v[:] = v_commit
        t = _advance(b, t0, ex, ey, ev, el, ew, ex, length, ey, escape, ey + escape.sum(), veh,
                     present, v_max, road_w, half_corridor, ctrl, idm, rest, dt, long_margin,
                     lat_margin, use_idm, x, v, acc)[0]
        if t > best:
            best = t
            if best == np.inf:
                break
    return best


@kernel
def _shield_env(b, keep_action, d_max, lane_w, road_lanes, v_max, ego, veh, present, px0, plen,
                py0, pc, target_y, planner_args, ctrl_args, idm_args, out_mask, out_conflict_s,
                n_steps, n_commit, dt, long_margin, lat_margin, use_idm, mask_infeasible,
                half_corridor, coeffs, escape, x, v, acc, x_commit, v_commit):
    """The mask and conflict times of environment ``b`` (the rest: scratch)."""
    n_actions = keep_action + 1
    ex, ey, ev = ego[b, EGO_X], ego[b, EGO_Y], ego[b, EGO_VX]
    el, ew = ego[b, EGO_LENGTH], ego[b, EGO_WIDTH]
    # The keep action first: an unmasked infeasible target is judged as keep.
    t_keep = _first_conflict(b, ex, ey, ev, el, ew, px0[b], plen[b], py0[b], pc[b],
                             target_y[b], veh, present, keep_action, d_max, lane_w, v_max,
                             road_lanes[b], half_corridor, planner_args, ctrl_args, idm_args,
                             n_steps, n_commit, dt, long_margin, lat_margin, use_idm, x, v,
                             acc, x_commit, v_commit, escape)
    out_conflict_s[b, keep_action] = t_keep
    _, dy, ddy = eval_quintic(ex, px0[b], plen[b], py0[b], pc[b])
    for a in range(keep_action):
        length, ok = 0.0, False
        if a // d_max < road_lanes[b]:
            length, ok = _plan_action(a, d_max, lane_w, ex, ey, dy, ddy, ev, planner_args,
                                      coeffs)
        if not ok:
            out_conflict_s[b, a] = -np.inf if mask_infeasible else t_keep
            continue
        out_conflict_s[b, a] = _first_conflict(
            b, ex, ey, ev, el, ew, ex, length, ey, coeffs, ey + coeffs.sum(), veh, present,
            keep_action, d_max, lane_w, v_max, road_lanes[b], half_corridor, planner_args,
            ctrl_args, idm_args, n_steps, n_commit, dt, long_margin, lat_margin, use_idm,
            x, v, acc, x_commit, v_commit, escape)
    latest = -np.inf
    for a in range(n_actions):
        latest = max(latest, out_conflict_s[b, a])
    # latest is +inf when some action is safe: then exactly the safe ones pass.
    for a in range(n_actions):
        out_mask[b, a] = out_conflict_s[b, a] >= latest


@kernel
def shield_batch(keep_action, d_max, lane_w, road_lanes, v_max, ego, veh, present, px0, plen,
                 py0, pc, target_y, planner_args, ctrl_args, idm_args, shield_args, out_mask,
                 out_conflict_s):
    """Safe-action mask (B, A) and first conflict times [s] (B, A) of a batch.

    ``ego`` (B, 8), ``veh`` (B, N, 8), ``present`` (B, N) are a ``WorldState``'s arrays,
    ``road_lanes`` (B,) its episodes' lane counts (a target in a lane beyond is infeasible),
    ``px0, plen, py0, pc`` the current ``QuinticPath`` and ``target_y`` (B,) its end y [m].
    Action ``a < keep_action`` targets lane ``a // d_max`` at distance factor
    ``a % d_max + 1`` (eqs. 6, 7); ``keep_action`` keeps the current path. The parameter
    tuples are ``PlannerParams``, ``ControllerParams``, ``IDMParams`` and ``ShieldParams``
    ``kernel_args()``. A masked infeasible target has conflict time -inf. Every row of the
    mask allows at least one action: the safe ones, else those whose conflict comes latest.
    """
    n_steps, n_commit, dt, long_margin, lat_margin, model, mask_infeasible = shield_args
    use_idm = model == 1
    half_corridor = 0.5 * lane_w + ctrl_args[5]
    n = veh.shape[1]
    coeffs = np.empty(6)
    escape = np.empty(6)
    x = np.empty(n)
    v = np.empty(n)
    acc = np.empty(n)
    x_commit = np.empty(n)
    v_commit = np.empty(n)
    for b in range(ego.shape[0]):
        _shield_env(b, keep_action, d_max, lane_w, road_lanes, v_max, ego, veh, present, px0, plen,
                    py0, pc, target_y, planner_args, ctrl_args, idm_args, out_mask, out_conflict_s,
                    n_steps, n_commit, dt, long_margin, lat_margin, use_idm, mask_infeasible,
                    half_corridor, coeffs, escape, x, v, acc, x_commit, v_commit)
    return out_mask


@parallel_kernel
def shield_batch_parallel(keep_action, d_max, lane_w, road_lanes, v_max, ego, veh, present,
                          px0, plen, py0, pc, target_y, planner_args, ctrl_args, idm_args,
                          shield_args, out_mask, out_conflict_s):
    """:func:`shield_batch` with the environments spread over the cores (large batches)."""
    n_steps, n_commit, dt, long_margin, lat_margin, model, mask_infeasible = shield_args
    use_idm = model == 1
    half_corridor = 0.5 * lane_w + ctrl_args[5]
    n = veh.shape[1]
    for b in prange(ego.shape[0]):
        coeffs = np.empty(6)
        escape = np.empty(6)
        x = np.empty(n)
        v = np.empty(n)
        acc = np.empty(n)
        x_commit = np.empty(n)
        v_commit = np.empty(n)
        _shield_env(b, keep_action, d_max, lane_w, road_lanes, v_max, ego, veh, present, px0, plen,
                    py0, pc, target_y, planner_args, ctrl_args, idm_args, out_mask, out_conflict_s,
                    n_steps, n_commit, dt, long_margin, lat_margin, use_idm, mask_infeasible,
                    half_corridor, coeffs, escape, x, v, acc, x_commit, v_commit)
    return out_mask
