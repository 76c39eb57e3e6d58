"""Batched highway simulator: B environments stepped together.

The road is straight: x runs along it, y across it (map frame, metres), lane i has its centre
at y = (i + 1/2) * lane_width; each episode has its own lane count (``WorldState.n_lanes``).
The ego follows its planned lateral path y(x) exactly (the paper's assumption, sec. II.D) and
its longitudinal motion comes from an acceleration command (the controller's). The other cars
follow the IDM or, when oncoming, drive at constant speed; where the scenario has lane
changes, same-direction cars decide them with MOBIL (``sim_node.mobil``) and move laterally
at a bounded speed, continuously.

The state lives in the packed arrays of :class:`~highway_common.world.WorldState`. One decision
step of one environment is the compiled function :func:`step_env`; the batch API loops over
environments inside compiled code, so a batch of 4096 costs one Python call, and a single
environment is a batch of one. Resets draw their traffic in one compiled call as well; Python
loops only over explicitly given seeds.

Collisions are checked between the ego's and each car's axis-aligned rectangle, swept over the
substep: the relative x motion is taken as linear within it, which gives the time window in
which the rectangles overlap along x, and the ego's lateral position along its path over that
window is checked against the car's lateral range over the substep (it moves too when it
changes lanes). So a head-on pass at 56 m/s relative speed cannot tunnel through a 0.2 s
step, and neither can an ego that leaves or enters the car's lane, or a car that cuts in.
"""

import numpy as np

from highway_common.jit import kernel
from highway_common.path import QuinticPath, eval_quintic, path_y_range
from highway_common.scenarios import ScenarioParams
from highway_common.world import (EGO_AX, EGO_AY, EGO_LENGTH, EGO_VX, EGO_VY, EGO_WIDTH, EGO_X,
                                  EGO_Y, VEH_LENGTH, VEH_TARGET_Y, VEH_VDES, VEH_VX, VEH_VY,
                                  VEH_WIDTH, VEH_X, VEH_Y, EpisodeStatus, WorldState)

from .idm import IDMParams, free_terms, idm_accels_sorted, sort_by_x
from .mobil import MobilParams, lateral_step, mobil_decide_sorted
from .sampling import (ROAD_COLUMNS, check_seed, config_seed_of,
                       distribution_table, draw_config, sample_episode)


def scenario_kernel_args(params):
    """The scenario values the compiled step needs, as a tuple (see :func:`step_env`)."""
    return (float(params.lane_width_m), float(params.lane_center_m(params.ego_lane)),
            float(params.completion_margin_m), float(params.completion_lateral_tol_m),
            int(params.max_steps), float(params.dt_s), int(params.substeps),
            float(params.v_max_mps))


@kernel
def _substep(b, ego, veh, present, px0, plen, py0, pc, order, free, sorted_m, longest, acc_cmd,
             dt, idm, lane_changes, mobil, band_lo, band_hi):
    """Advance environment ``b`` by ``dt`` seconds; return whether the ego collided.

    ``band_lo``, ``band_hi``: :func:`ego_band` of the step (+inf, -inf: the ego's y alone).

    ``order`` (N,) is the environment's x order of its cars (:func:`sim_node.idm.sort_by_x`),
    and ``free`` (N,) their IDM free terms: both computed here, unless ``sorted_m`` >= 0 says
    that the step has sorted this state already (``sorted_m``, ``longest``: what the sort
    returned).
    """
    n = veh.shape[1]
    ex, ev = ego[b, EGO_X], ego[b, EGO_VX]
    el, ew = ego[b, EGO_LENGTH], ego[b, EGO_WIDTH]
    # 1. Accelerations of the other cars from the state at the start of the substep: each
    #    same-direction car follows the nearest same-direction car (the ego included) ahead of
    #    it whose lateral band overlaps its own (sim_node.idm); oncoming cars keep their speed.
    #    In lane-changing traffic the ego's band runs from its y over the rest of its path.
    acc = _traffic_accels(b, ego, veh, present, order, free, sorted_m, longest, idm,
                          min(ego[b, EGO_Y], band_lo), max(ego[b, EGO_Y], band_hi))
    # 2. The ego: longitudinal from the command (it stops, it does not reverse), lateral from
    #    its path, which it follows exactly.
    ev_new = max(ev + acc_cmd * dt, 0.0)
    ex_new = ex + 0.5 * (ev + ev_new) * dt
    a_eff = (ev_new - ev) / dt
    y, dy, ddy = eval_quintic(ex_new, px0[b], plen[b], py0[b], pc[b])
    ego[b, EGO_X] = ex_new
    ego[b, EGO_Y] = y
    ego[b, EGO_VX] = ev_new
    ego[b, EGO_VY] = dy * ev_new
    ego[b, EGO_AX] = a_eff
    ego[b, EGO_AY] = ddy * ev_new * ev_new + dy * a_eff
    # 3. The other cars (a forward car stops, it does not reverse; a lane-changing one moves
    #    towards its lane at a bounded lateral speed), and the swept collision check of each
    #    against the ego, over the car's lateral range within the substep.
    if lane_changes:
        lateral_step(veh[b], present[b], dt, mobil)     # y += vy * dt, vy bounded
    hit = False
    for i in range(n):
        if not present[b, i]:
            continue
        v = veh[b, i, VEH_VX]
        dx_before = veh[b, i, VEH_X] - ex
        v_new = max(v + acc[i] * dt, 0.0) if v >= 0.0 else v
        veh[b, i, VEH_X] += 0.5 * (v + v_new) * dt
        veh[b, i, VEH_VX] = v_new
        dx_after = veh[b, i, VEH_X] - ex_new
        half_l = 0.5 * (veh[b, i, VEH_LENGTH] + el)
        if min(dx_before, dx_after) >= half_l or max(dx_before, dx_after) <= -half_l:
            continue              # no overlap along x within the substep (the common case)
        half_w = 0.5 * (veh[b, i, VEH_WIDTH] + ew)
        y_lo = y_hi = veh[b, i, VEH_Y]
        if lane_changes:                                 # the car's y range over the substep
            y_then = y_lo - veh[b, i, VEH_VY] * dt
            y_lo = min(y_lo, y_then) - 1e-6
            y_hi = max(y_hi, y_then) + 1e-6
        if _swept_hit(dx_before, dx_after, half_l, y_lo, y_hi, half_w, ex, ev, a_eff, dt,
                      px0[b], plen[b], py0[b], pc[b]):
            hit = True
    return hit


LANE_SNAP_M = 1e-3
"""A path end within this of a lane centre [m] ends on it exactly (see :func:`ego_band`)."""


@kernel
def ego_band(ex, ey, px0, plen, py0, c, lane_w):
    """(lo, hi): the y range [m] the ego's path covers from its x ``ex`` on, beyond ``ey``.

    The ego's band, as the other cars see it (IDM leaders, MOBIL), runs from its y over
    ``[lo, hi]``: the path's end and, where a path swings out before it comes back (a lane
    change reversed half-way), the farthest y it reaches (:func:`path_y_range`). The end is
    a lane centre up to the rounding of the coefficients (1e-13 m for a path rebuilt from a
    message, 1e-6 m for an OSQP solve), which could decide a band test that ties exactly:
    within LANE_SNAP_M of a centre it is that centre, bit for bit, and a swing counts only
    beyond LANE_SNAP_M (a path straight to its end gives (end, end)).
    """
    y = eval_quintic(px0 + plen, px0, plen, py0, c)[0]
    centre = (np.floor(y / lane_w) + 0.5) * lane_w
    end = centre if abs(y - centre) < LANE_SNAP_M else y
    lo = hi = end
    reach_lo, reach_hi = path_y_range(ex, px0, plen, py0, c)
    if reach_lo < min(ey, end) - LANE_SNAP_M:
        lo = reach_lo
    if reach_hi > max(ey, end) + LANE_SNAP_M:
        hi = reach_hi
    return lo, hi


@kernel
def _traffic_accels(b, ego, veh, present, order, free, sorted_m, longest, idm, e_lo, e_hi):
    """The other cars' accelerations (N,) from the state of environment ``b``.

    ``e_lo``, ``e_hi``: the ego's lateral band (its y, or with lane changes its y and
    :func:`ego_band`).
    ``order`` and ``free`` are brought up to date unless ``sorted_m`` >= 0 (see
    :func:`_substep`).
    """
    m = sorted_m
    if m < 0:
        m, longest = sort_by_x(veh[b, :, VEH_X], veh[b, :, VEH_VX], veh[b, :, VEH_LENGTH],
                               present[b], order[b])
        free_terms(veh[b, :, VEH_VX], veh[b, :, VEH_VDES], order[b], m, idm, free)
    acc = np.empty(veh.shape[1])
    idm_accels_sorted(ego[b, EGO_X], e_lo, e_hi, ego[b, EGO_VX], ego[b, EGO_LENGTH],
                      ego[b, EGO_WIDTH], veh[b, :, VEH_X], veh[b, :, VEH_VX], veh[b], order[b],
                      m, longest, free, idm, acc)
    return acc


@kernel
def _swept_hit(dx_before, dx_after, half_l, car_y_lo, car_y_hi, half_w, ex, ev, a_eff, dt, px0,
               plen, py0, c):
    """Whether the ego and a car overlap at some time within a substep.

    ``dx_before``/``dx_after`` are the car's x minus the ego's at the start and end; the
    relative x motion is taken as linear in between. Within the window where the rectangles
    overlap along x, the ego's y comes from its path at its x then, at the start, middle and
    end of the window (exact where y is monotonic over the window, which is a few metres),
    against the car's lateral range [car_y_lo, car_y_hi] over the substep.
    """
    if min(dx_before, dx_after) >= half_l or max(dx_before, dx_after) <= -half_l:
        return False
    ddx = dx_after - dx_before
    f0, f1 = 0.0, 1.0
    if ddx != 0.0:
        fa = (half_l - dx_before) / ddx
        fb = (-half_l - dx_before) / ddx
        f0 = max(f0, min(fa, fb))
        f1 = min(f1, max(fa, fb))
    y_lo, y_hi = np.inf, -np.inf
    for f in (f0, 0.5 * (f0 + f1), f1):
        t = f * dt
        y = eval_quintic(ex + ev * t + 0.5 * a_eff * t * t, px0, plen, py0, c)[0]
        y_lo = min(y_lo, y)
        y_hi = max(y_hi, y)
    return y_lo < car_y_hi + half_w and y_hi > car_y_lo - half_w


@kernel
def _status(b, ego, veh, present, step_count, collided, n_lanes, goal_x, scen):
    """Episode status of environment ``b`` after a step (collision wins, then off road, ...).

    An episode with a distance goal completes when the ego reaches it; one without, when the
    ego has passed every same-direction car and is back in its initial lane (the paper's).
    """
    lane_w, lane_y, margin, lat_tol, max_steps = scen[0], scen[1], scen[2], scen[3], scen[4]
    if collided:
        return EpisodeStatus.COLLISION
    half_w = 0.5 * ego[b, EGO_WIDTH]
    if ego[b, EGO_Y] - half_w < 0.0 or ego[b, EGO_Y] + half_w > n_lanes[b] * lane_w:
        return EpisodeStatus.OFF_ROAD
    if goal_x[b] < np.inf:
        if ego[b, EGO_X] >= goal_x[b]:
            return EpisodeStatus.COMPLETED
        if step_count[b] >= max_steps:
            return EpisodeStatus.TIMEOUT
        return EpisodeStatus.RUNNING
    rear = ego[b, EGO_X] - 0.5 * ego[b, EGO_LENGTH]
    passed = True
    for i in range(veh.shape[1]):
        if present[b, i] and veh[b, i, VEH_VX] >= 0.0:
            if rear <= veh[b, i, VEH_X] + 0.5 * veh[b, i, VEH_LENGTH] + margin:
                passed = False
    if passed and abs(ego[b, EGO_Y] - lane_y) <= lat_tol:
        return EpisodeStatus.COMPLETED
    if step_count[b] >= max_steps:
        return EpisodeStatus.TIMEOUT
    return EpisodeStatus.RUNNING


@kernel
def step_env(b, acc_cmd, ego, veh, present, px0, plen, py0, pc, step_count, n_lanes, goal_x,
             traffic_lanes, order, idm, mobil, scen):
    """One decision step of environment ``b`` with ego acceleration ``acc_cmd`` [m/s^2].

    Updates the packed state arrays in place and returns the ``EpisodeStatus`` value.
    ``n_lanes``, ``goal_x`` (B,) are the episodes' roads, ``traffic_lanes`` (B,) the lanes
    lane-changing cars may use (0: no lane changes), ``order`` (B, N) the cars' x order of
    each environment, kept from step to step (:func:`sim_node.idm.sort_by_x`; any permutation
    of the slots will do, the last step's makes sorting cheap; it changes no result).
    ``idm`` is ``IDMParams.kernel_args()``,
    ``mobil`` ``MobilParams.kernel_args()``, ``scen`` :func:`scenario_kernel_args`.
    """
    substeps = scen[6]
    dt = scen[5] / substeps
    lanes = traffic_lanes[b]
    free = np.empty(veh.shape[1])
    m, longest = -1, 0.0                   # not sorted yet
    band_lo, band_hi = np.inf, -np.inf
    if lanes > 0:
        # Lane-change decisions once per decision step, from the state at its start.
        # The ego counts in the lanes from its y over the rest of its path (the lane it heads
        # for, and any lane it swings into on the way), as a changing car counts in both.
        ey = ego[b, EGO_Y]
        band_lo, band_hi = ego_band(ego[b, EGO_X], ey, px0[b], plen[b], py0[b], pc[b], scen[0])
        m, longest = sort_by_x(veh[b, :, VEH_X], veh[b, :, VEH_VX], veh[b, :, VEH_LENGTH],
                               present[b], order[b])
        free_terms(veh[b, :, VEH_VX], veh[b, :, VEH_VDES], order[b], m, idm, free)
        mobil_decide_sorted(step_count[b], ego[b, EGO_X], min(ey, band_lo), max(ey, band_hi),
                            ego[b, EGO_VX], ego[b, EGO_LENGTH], ego[b, EGO_WIDTH], scen[7],
                            veh[b], present[b],
                            order[b], m, longest, free, lanes, scen[0], idm, mobil)
    collided = False
    for k in range(substeps):
        # MOBIL's sort and free terms hold for the first substep (lane decisions move no car).
        if _substep(b, ego, veh, present, px0, plen, py0, pc, order, free, m if k == 0 else -1,
                    longest, acc_cmd, dt, idm, lanes > 0, mobil, band_lo, band_hi):
            collided = True
    step_count[b] += 1
    return _status(b, ego, veh, present, step_count, collided, n_lanes, goal_x, scen)


@kernel
def _step_batch(acc_cmd, ego, veh, present, px0, plen, py0, pc, step_count, n_lanes, goal_x,
                traffic_lanes, order, status, idm, mobil, scen):
    for b in range(ego.shape[0]):
        status[b] = step_env(b, acc_cmd[b], ego, veh, present, px0, plen, py0, pc,
                             step_count, n_lanes, goal_x, traffic_lanes, order, idm, mobil,
                             scen)
    return status


@kernel
def _sample_batch(indices, seeds, episodes, config_seeds, table, cum_weights, ego_lane, lane_w,
                  vehicles, present, road):
    """Draw the episodes of the environments ``indices``: traffic into the state, roads."""
    cfg = np.empty(table.shape[1])
    for i in indices:
        veh = vehicles[i]
        draw_config(config_seed_of(seeds[i], episodes[i], config_seeds), table, cum_weights,
                    cfg)
        sample_episode(seeds[i], episodes[i], cfg, ego_lane, lane_w, veh[:, VEH_X],
                       veh[:, VEH_Y], veh[:, VEH_VX], present[i], road[i])
        for j in range(veh.shape[0]):
            veh[j, VEH_VDES] = veh[j, VEH_VX]
            veh[j, VEH_VY] = 0.0
            veh[j, VEH_TARGET_Y] = veh[j, VEH_Y]


class HighwaySim:
    """A batch of ``batch_size`` highway environments of one scenario."""

    def __init__(self, params=ScenarioParams(), batch_size=1, idm_params=IDMParams(),
                 mobil_params=MobilParams(), config_seeds=()):
        """Build the batch and start episode 0 of seed i in environment i.

        ``config_seeds``: draw the episodes' configurations from these only (see
        ``sim_node.sampling``); empty: every episode draws its own.
        """
        if int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f'batch_size must be a positive integer, got {batch_size!r}')
        self.params = params
        self.idm_params = idm_params
        self.mobil_params = mobil_params
        self.batch_size = b = int(batch_size)
        self.state = WorldState.empty(b, params.n_vehicles, params.max_lanes)
        self.seeds = np.arange(b, dtype=np.int64)       # environment i: seed, episode index
        self.episodes = np.zeros(b, dtype=np.int64)
        self.config_seeds = np.array([check_seed(c) for c in config_seeds], dtype=np.int64)
        self._table = distribution_table(params)
        self.road = np.zeros((b, ROAD_COLUMNS))
        self.traffic_lanes = np.zeros(b, dtype=np.int64)
        # The cars' x order per environment: a cache of the step (any permutation is valid).
        self.order = np.tile(np.arange(params.n_vehicles, dtype=np.int64), (b, 1))
        self.path = QuinticPath.straight(np.zeros(b), np.zeros(b))
        self.status = np.zeros(b, dtype=np.int8)
        self._idm_args = idm_params.kernel_args()
        self._mobil_args = mobil_params.kernel_args()
        self._scen_args = scenario_kernel_args(params)
        self.reset(np.arange(b), seeds=list(range(b)))

    # -- episodes -------------------------------------------------------------------------

    def reset(self, indices=None, seeds=None):
        """Start new episodes in the environments ``indices`` (default: all).

        ``seeds`` (one per index, or None) re-seeds those environments: their next episode is
        episode 0 of that seed. Without a seed an environment moves on to the next episode of
        its seed. Episode k of seed s is the same in any environment of any batch.
        """
        p = self.params
        st = self.state
        indices = np.arange(self.batch_size) if indices is None else np.asarray(indices)
        if seeds is not None and len(seeds) != len(indices):
            raise ValueError(f'got {len(seeds)} seeds for {len(indices)} environments')
        self.episodes[indices] += 1
        if seeds is not None:
            for k, i in enumerate(indices):
                if seeds[k] is not None:
                    self.seeds[i] = check_seed(seeds[k])
                    self.episodes[i] = 0
        _sample_batch(indices.astype(np.int64), self.seeds, self.episodes, self.config_seeds,
                      *self._table, int(p.ego_lane), float(p.lane_width_m), st.vehicles,
                      st.present, self.road)
        road = self.road[indices]
        y0 = p.lane_center_m(p.ego_lane)
        st.vehicles[indices, :, VEH_LENGTH] = p.vehicle_length_m
        st.vehicles[indices, :, VEH_WIDTH] = p.vehicle_width_m
        st.ego[indices] = 0.0
        st.ego[indices, EGO_Y] = y0
        st.ego[indices, EGO_VX] = road[:, 1]
        st.ego[indices, EGO_LENGTH] = p.vehicle_length_m
        st.ego[indices, EGO_WIDTH] = p.vehicle_width_m
        st.n_lanes[indices] = road[:, 0].astype(np.int64)
        st.goal_x_m[indices] = road[:, 2]
        self.traffic_lanes[indices] = road[:, 3].astype(np.int64)
        st.step[indices] = 0
        self.status[indices] = EpisodeStatus.RUNNING
        self.path.assign(indices, QuinticPath.straight(np.zeros(len(indices)),
                                                       np.full(len(indices), y0)))
        self._sync_target(indices)

    def set_paths(self, indices, paths):
        """Replace the planned path of the environments ``indices`` by ``paths``."""
        self.path.assign(indices, paths)
        self._sync_target(indices)

    def _sync_target(self, indices):
        ends = self.path.take(indices)           # the rows of these environments only
        self.state.target_x_m[indices] = ends.end_x_m
        self.state.target_y_m[indices] = ends.end_y_m

    def world(self):
        """Return the current :class:`WorldState` (the simulator's own arrays, not copies)."""
        return self.state

    def kernel_args(self):
        """The state arrays in the order :func:`step_env` takes them after ``acc_cmd``."""
        st, path = self.state, self.path
        return (st.ego, st.vehicles, st.present, path.x0_m, path.length_m, path.y0_m,
                path.coeffs, st.step, st.n_lanes, st.goal_x_m, self.traffic_lanes, self.order)

    # -- dynamics -------------------------------------------------------------------------

    def step(self, ego_accel_mps2):
        """Advance every environment by one decision step with the given ego accelerations.

        Returns the episode status of each environment (``EpisodeStatus`` values, (B,) int8).
        Environments that were already done are stepped too; reset them before reading.
        """
        acc = np.ascontiguousarray(np.broadcast_to(
            np.asarray(ego_accel_mps2, dtype=np.float64), (self.batch_size,)))
        if not np.all(np.isfinite(acc)):
            raise ValueError('ego_accel_mps2 must be finite')
        _step_batch(acc, *self.kernel_args(), self.status, self._idm_args, self._mobil_args,
                    self._scen_args)
        return self.status.copy()
