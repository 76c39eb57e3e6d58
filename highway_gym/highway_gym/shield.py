"""Safety shield: mask the actions whose trajectory would meet another car (issue 6).

The paper has no shield; this module is this project's addition (docs/paper_conformance.md).
Before an action is executed, the shield does for every action of the
:class:`~highway_gym.actions.ActionCodec` what the environment step would do with it, and
looks ahead:

1. **Candidate path.** A target action is planned exactly as the decision step plans it: a
   quintic (:func:`~planner_node.quintic.solve_quintic`) from the ego's lateral state on its
   current path to the target point. The keep action keeps the current path. A target the
   planner rejects as infeasible would be executed as keep by the environment; with
   ``ShieldParams.mask_infeasible`` (the default) it is masked, because the action would not
   do what it names, otherwise it is judged as the keep action it turns into.
2. **Ego rollout.** The ego follows the candidate path in steps of ``time_step_s``; its
   speed comes from the longitudinal controller (eq. 10 towards the car ahead in its lane or
   in the path's target lane, :func:`front_vehicle` and :func:`eq10_accel`), integrated as
   the simulator does. The shield is re-run at every decision.
3. **Other cars.** Predicted at constant speed (``'constant_velocity'``, what a node knows from
   one snapshot) or with the IDM of the simulator (``'idm'``: same-direction cars follow the
   car ahead of them, the predicted ego included, towards the world's desired speeds;
   oncoming cars keep their speed). Laterally, a car keeping its lane stays in it, and a car
   changing lanes (``VEH_TARGET_Y`` differs from its y) occupies the whole band from its y
   to the centre of its target lane for the whole horizon. A lane change that starts later
   is seen at the next decision; MOBIL starts none that would make the car's new follower,
   the ego included, brake harder than its safe deceleration or that leaves less than its
   minimum gap (docs/traffic.md, "What the shield assumes").
4. **Conflict check.** At every step the ego's and each car's rectangles, enlarged by the
   longitudinal and lateral margins, are tested for overlap, swept over the step (the
   interval of relative x and the ego's lateral range within the step), so a head-on pass at
   56 m/s relative speed cannot slip through a step. Leaving the road is a conflict too.
5. **Commitment and escape.** The candidate path itself must stay clear for ``commit_s``
   (4 s); from the state reached then, it is enough that *one* continuation stays clear up to
   ``horizon_s`` (8 s): the path itself, or an escape, any target action planned from there
   as the decision step would plan it (usually the return to the own lane behind the slow
   car). A pull-out is thus allowed while it can still be abandoned, and is masked once
   following it would leave no way out; judging every path over the full horizon
   (``commit_s = horizon_s``) masks far more pull-outs, and time-outs grow (see
   docs/results.md). The latest first conflict over the continuations is kept (+inf: one
   stays clear).

An action is **safe** when it has no conflict within the horizon. When no action is safe, the
fallback is the action, or actions, whose first conflict comes **latest** (the most time for
the next decisions to resolve it). In lane keeping that is the keep action, which follows the
car in front with eq. 10 and cannot run into it; during a lane change towards an oncoming
car, keeping the current path runs into it, and the latest conflict is usually the return to
the own lane (braking behind the slow car if need be), which is the safe default there. Late
in a lane change the planner cannot reverse it any more (its corridor and lateral
acceleration bound reject every return), and keep is the only feasible action left. The
keep action is always feasible, so every row of a mask allows at least one action.

The per-environment work is one numba-compiled loop (:func:`shield_batch`) over the batch,
the actions and the horizon; :class:`Shield` wraps it for a ``WorldState`` and the current
``QuinticPath``. This module imports no ROS package.
"""

from dataclasses import dataclass
import math

import numpy as np

from controller_node.longitudinal import ControllerParams, eq10_accel, front_vehicle
from highway_common.jit import kernel
from highway_common.path import eval_quintic
from highway_common.world import (EGO_LENGTH, EGO_VX, EGO_WIDTH, EGO_X, EGO_Y, VEH_LENGTH,
                                  VEH_TARGET_Y, VEH_VX, VEH_WIDTH, VEH_X, VEH_Y)
from planner_node.quintic import PlannerParams, solve_quintic
from sim_node.idm import IDMParams, idm_accels

from .actions import ActionCodec

PREDICTIONS = ('constant_velocity', 'idm')
"""Prediction models of the other cars, by name."""


@dataclass(frozen=True)
class ShieldParams:
    """Parameters of the safety shield (one source of truth for node, training, evaluation)."""

    enabled: bool = True
    """Whether the shield masks anything; False allows every action (paper-faithful runs)."""

    horizon_s: float = 8.0
    """Look-ahead over which a candidate trajectory (with its escape) must stay clear [s]."""

    commit_s: float = 4.0
    """Time the candidate path itself must stay clear [s]. Up to horizon_s, the action also
    counts as safe when, after commit_s on its path, some action planned from there (an
    escape: any lane, any d) stays clear; commit_s = horizon_s judges the path alone. 4 s:
    with 2 s an escape that exists 2 s ahead need not be taken by the next decisions, and
    agents trained with the shield drove into such dead ends (20 collisions in 9,000 test
    episodes; 0 with 4 s, docs/results.md)."""

    time_step_s: float = 0.2
    """Time resolution of the rollout [s]; at the decision period (0.2 s) the ego rollout is
    the simulator's own integration, with eq. 10 evaluated once per step."""

    longitudinal_margin_m: float = 2.0
    """Added to the half lengths of the ego and a car in the overlap test [m]."""

    lateral_margin_m: float = 0.3
    """Added to the half widths of the ego and a car in the overlap test [m]; below 1.5 m,
    so that two cars centred in adjacent 3.5 m lanes do not conflict."""

    prediction: str = 'constant_velocity'
    """Motion model of the other cars: 'constant_velocity' or 'idm'."""

    mask_infeasible: bool = True
    """Mask targets the planner rejects (else they count as the keep action they become)."""

    def __post_init__(self):
        """Reject values the shield cannot use, naming the field."""
        for name in ('enabled', 'mask_infeasible'):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f'ShieldParams.{name} must be a bool, '
                                 f'got {getattr(self, name)!r}')
        for name in ('horizon_s', 'commit_s', 'time_step_s', 'longitudinal_margin_m',
                     'lateral_margin_m'):
            value = getattr(self, name)
            if (isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float))
                    or not math.isfinite(value)):
                raise ValueError(f'ShieldParams.{name} must be a finite number, got {value!r}')
            if value < 0.0:
                raise ValueError(f'ShieldParams.{name} must be >= 0, got {value!r}')
        for name in ('horizon_s', 'commit_s', 'time_step_s'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'ShieldParams.{name} must be > 0, got {getattr(self, name)!r}')
        if self.time_step_s > self.horizon_s:
            raise ValueError(f'ShieldParams.time_step_s must be <= horizon_s, got '
                             f'{self.time_step_s} > {self.horizon_s}')
        if self.commit_s > self.horizon_s:
            raise ValueError(f'ShieldParams.commit_s must be <= horizon_s, got '
                             f'{self.commit_s} > {self.horizon_s}')
        if self.prediction not in PREDICTIONS:
            raise ValueError(f'ShieldParams.prediction must be one of {PREDICTIONS}, '
                             f'got {self.prediction!r}')

    @property
    def n_steps(self):
        """Number of rollout steps, ceil(horizon_s / time_step_s)."""
        return max(1, math.ceil(self.horizon_s / self.time_step_s - 1e-9))

    @property
    def n_commit(self):
        """Rollout steps on the candidate path before an escape may take over (>= 1)."""
        return min(self.n_steps, max(1, math.ceil(self.commit_s / self.time_step_s - 1e-9)))

    def kernel_args(self):
        """What :func:`shield_batch` needs, as a tuple."""
        return (int(self.n_steps), int(self.n_commit), float(self.time_step_s),
                float(self.longitudinal_margin_m), float(self.lateral_margin_m),
                int(PREDICTIONS.index(self.prediction)), bool(self.mask_infeasible))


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
        # 2. The other cars: IDM behind the nearest same-direction car (the ego included) that
        #    overlaps laterally, as the simulator does; oncoming cars keep their speed.
        if use_idm:
            idm_accels(ex, ey, ev, el, ew, x, v, veh[b], present[b], idm, acc)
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
    n_actions = keep_action + 1
    coeffs = np.empty(6)
    escape = np.empty(6)
    x = np.empty(n)
    v = np.empty(n)
    acc = np.empty(n)
    x_commit = np.empty(n)
    v_commit = np.empty(n)
    for b in range(ego.shape[0]):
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
    return out_mask


class Shield:
    """Core of the safety shield: one call per decision, from a world snapshot to a mask."""

    def __init__(self, scenario_params, planner_params=PlannerParams(),
                 controller_params=ControllerParams(), shield_params=ShieldParams(), d_max=5,
                 idm_params=IDMParams(), lane_capacity=None):
        """Build the shield of one scenario (its road, speed limit and action codec).

        ``idm_params`` are used by the 'idm' prediction (the simulator's by default);
        ``lane_capacity`` is the policy's (eq. 5's L; default the scenario's most lanes).
        """
        self.scenario = scenario_params
        self.params = shield_params
        self.codec = ActionCodec(lane_capacity or scenario_params.max_lanes, d_max)
        self._args = (planner_params.kernel_args(), controller_params.kernel_args(),
                      idm_params.kernel_args(), shield_params.kernel_args())

    @property
    def n_actions(self):
        """Number of actions of the codec (11 with two lanes and d_max = 5)."""
        return self.codec.n_actions

    def check(self, world, path):
        """Return ``(mask, conflict_s)``, both (B, n_actions): allowed actions, conflict times.

        ``world`` is a ``WorldState``, ``path`` the ego's current ``QuinticPath`` (batch B).
        ``conflict_s`` is the time of the first predicted conflict of each action [s] (+inf:
        none within the horizon; -inf: a masked infeasible target). With the shield disabled
        every action is allowed and the conflict times are +inf.
        """
        b = world.batch_size
        if len(path.x0_m) != b:
            raise ValueError(f'path has {len(path.x0_m)} rows, the world {b}')
        mask = np.ones((b, self.n_actions), dtype=np.bool_)
        conflict = np.full((b, self.n_actions), np.inf)
        if not self.params.enabled:
            return mask, conflict
        s = self.scenario
        shield_batch(self.codec.keep_action, self.codec.d_max, float(s.lane_width_m),
                     world.n_lanes, float(s.v_max_mps), world.ego, world.vehicles,
                     world.present, path.x0_m, path.length_m, path.y0_m, path.coeffs,
                     world.target_y_m, *self._args, mask, conflict)
        return mask, conflict

    def mask(self, world, path):
        """Safe-action mask (B, n_actions) bool; every row allows at least one action."""
        return self.check(world, path)[0]

    def filter(self, actions, mask, q_values=None):
        """Replace each masked action of ``actions`` (B,) by an allowed one.

        The replacement is the allowed action of highest Q-value when ``q_values`` (B, A) are
        given (the greedy choice restricted to the mask), else the keep action when it is
        allowed, else the first allowed action. Allowed actions are returned unchanged.
        """
        acts = np.asarray(actions, dtype=np.int64).reshape(-1).copy()
        mask = np.asarray(mask, dtype=np.bool_)
        rows = np.arange(len(acts))
        bad = ~mask[rows, acts]
        if not bad.any():
            return acts
        if q_values is not None:
            q = np.where(mask[bad], np.asarray(q_values, dtype=np.float64)[bad], -np.inf)
            acts[bad] = q.argmax(axis=1)
        else:
            keep = self.codec.keep_action
            acts[bad] = np.where(mask[bad, keep], keep, mask[bad].argmax(axis=1))
        return acts
