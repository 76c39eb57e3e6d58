"""The policy's three observations of the world (paper sec. II.C), vectorised over a batch.

* ``full``: a fixed-size list of the other vehicles, relative to the ego (eq. 4):
  ``(present, (x_i - x_ego) / x_scale, (y_i - y_ego) / w, (v_i - v_ego) / v_scale)``, nearest
  first, absent slots zero. The list has ``vehicle_capacity`` slots (K): with more cars
  than K the policy sees the K nearest, with fewer the rest are absent.
  With ``list_layout='lanes'`` the slots are the road's lanes instead: ``lane_capacity``
  groups of K / ``lane_capacity`` slots, group l the cars whose y is in lane l, nearest first
  (a lane with more cars shows its nearest), so that a slot keeps its lane whatever the
  other lanes hold.
* ``limited``: the same list, but a car farther than ``view_range_m`` (150 m, Table I) along
  the road is not seen.
* ``grid``: two layers of ``lane_capacity x n_cells`` cells, the ego in the middle column:
  occupancy and velocity (``(v_i - v_ego) / v_scale``) of the other cars, per lane and 5 m
  cell. Lanes the episode's road lacks read as off-road: occupied over their whole length.

The capacities default to -1, the scenario's most cars and lanes, which are the sizes the
paper scenarios always had; a policy's capacities are part of its checkpoint, so a policy
sees the same observation on any scenario (``decision_node.evaluation.observation_params_of``).

Eq. 4 leaves the ego out of the state. The list observations append an ego block, the ego's
lateral offset from its initial lane, lateral speed, speed, and its current target relative to
it, because the keep action continues the current trajectory and the policy cannot know what
that does otherwise (``ego_features=False`` gives the paper's list). The grid marks the ego's
lanes in the occupancy layer with negative weights (docs/paper_conformance.md).
"""

from dataclasses import dataclass, replace

import numpy as np

from highway_common.jit import kernel, parallel_kernel, prange
from highway_common.world import EGO_VX, EGO_VY, EGO_X, EGO_Y, VEH_LENGTH, VEH_VX, VEH_X, VEH_Y

OBSERVATIONS = ('full', 'limited', 'grid')
"""Names of the observation kinds."""

LIST_LAYOUTS = ('nearest', 'lanes')
"""Values of ``ObservationParams.list_layout``."""

VEHICLE_FEATURES = 4
"""Features per vehicle in the list observations: present, dx, dy, dv."""

EGO_FEATURES = 5
"""Features of the ego block: lateral offset, lateral speed, speed, target dx, target dy."""

ROAD_FEATURES = 2
"""Features of the road block: the ego's distance to the right and to the left road edge, in
lane widths (``ObservationParams.road_features``)."""

TIME_FEATURES = 3
"""Features of the time block: the share of the episode's time left, whether the episode has a
distance goal, and the distance left to it in units of the distance at v_scale over the whole
time limit (``ObservationParams.time_features``)."""


POLICY_FIELDS = ('kind', 'oncoming_last', 'vehicle_capacity', 'lane_capacity', 'road_features',
                 'far_log', 'list_layout', 'time_features')
"""The :class:`ObservationParams` fields a policy brings (what its network learned): every
consumer takes them from the policy's checkpoint, not from a params file."""


@dataclass(frozen=True)
class ObservationParams:
    """How the world is encoded for the policy."""

    kind: str = 'full'
    """One of 'full', 'limited', 'grid'."""

    view_range_m: float = 150.0
    """Largest |x_i - x_ego| a car is seen at with the limited view and the grid [m]."""

    x_scale_m: float = 150.0
    """Longitudinal distances are divided by this [m]."""

    v_scale_mps: float = 120.0 / 3.6
    """Speeds are divided by this [m/s]."""

    vy_scale_mps: float = 2.0
    """The ego's lateral speed is divided by this [m/s]."""

    grid_cell_m: float = 5.0
    """Length of a grid cell along the road [m]."""

    ego_features: bool = True
    """Append the ego block to the list observations (False: the paper's eq. 4 list only)."""

    oncoming_last: bool = False
    """List order: False sorts every seen car nearest first; True puts the same-direction
    cars first and the oncoming cars (negative speed) after them, each group nearest first,
    so that a slot holds one kind of car while the cars pass each other."""

    vehicle_capacity: int = -1
    """K, slots of the list observations: the K nearest seen cars; -1: the scenario's most
    cars (the paper scenarios' sizes)."""

    lane_capacity: int = -1
    """Lanes of the grid and of the action codec (eq. 5's L); lanes an episode lacks read as
    off-road and their targets are infeasible; -1: the scenario's most lanes."""

    far_log: bool = False
    """List observations: a car's distance along the road beyond ``x_scale_m`` grows with its
    log, ``sign(d) (1 + ln |d|)`` for ``d = dx / x_scale_m`` with ``|d| > 1`` (linear within,
    continuous at the edge), so that cars a kilometre away read a few units, not tens."""

    road_features: bool = False
    """Append the road block to the list observations: the ego's distance to each road edge
    in lane widths (a road whose lane count varies per episode)."""

    time_features: bool = False
    """Append the time block to the list observations (after the road block): the share of the
    time limit left, and the distance left to the episode's goal, if it has one, so that a
    policy can see a time-out coming (the time limit is part of the task)."""

    list_layout: str = 'nearest'
    """List observations: 'nearest' fills the K slots with the K nearest seen cars; 'lanes'
    gives each of the ``lane_capacity`` lanes K / lane_capacity slots, filled with the
    nearest seen cars whose y is in that lane (K must be a multiple of the lanes)."""

    def __post_init__(self):
        if self.kind not in OBSERVATIONS:
            raise ValueError(f'ObservationParams.kind must be one of {OBSERVATIONS}, '
                             f'got {self.kind!r}')
        for name in ('view_range_m', 'x_scale_m', 'v_scale_mps', 'vy_scale_mps', 'grid_cell_m'):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f'ObservationParams.{name} must be finite and > 0, got {value}')
        for name in ('vehicle_capacity', 'lane_capacity'):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or (value < 1 and value != -1):
                raise ValueError(f'ObservationParams.{name} must be an integer >= 1 (or -1: '
                                 f"the scenario's), got {value!r}")
        if self.list_layout not in LIST_LAYOUTS:
            raise ValueError(f'ObservationParams.list_layout must be one of {LIST_LAYOUTS}, '
                             f'got {self.list_layout!r}')
        if self.list_layout == 'lanes' and self.kind != 'grid' \
                and min(self.vehicle_capacity, self.lane_capacity) > 0 \
                and self.vehicle_capacity % self.lane_capacity:
            raise ValueError(f'ObservationParams.vehicle_capacity={self.vehicle_capacity} must '
                             f'be a multiple of lane_capacity={self.lane_capacity} with '
                             "list_layout 'lanes' (the same slots for every lane)")

    def resolved(self, n_vehicles, n_lanes):
        """These parameters with the -1 capacities replaced by ``n_vehicles`` and ``n_lanes``.

        A road without cars (``n_vehicles`` 0) gets one vehicle slot, always empty.
        """
        lanes = self.lane_capacity if self.lane_capacity > 0 else int(n_lanes)
        cars = self.vehicle_capacity if self.vehicle_capacity > 0 else max(int(n_vehicles), 1)
        if self.list_layout == 'lanes' and self.vehicle_capacity < 0:
            cars = -(-cars // lanes) * lanes          # the scenario's cars, in whole lanes
        return replace(self, vehicle_capacity=cars, lane_capacity=lanes)

    @property
    def grid_cells(self):
        """Number of cells along the road (odd, so that the ego sits in the middle one)."""
        half = int(np.ceil(self.view_range_m / self.grid_cell_m - 0.5))
        return 2 * half + 1

    def shape(self, n_vehicles, n_lanes):
        """Shape of one observation (``n_vehicles``, ``n_lanes``: where a capacity is -1)."""
        p = self.resolved(n_vehicles, n_lanes)
        if self.kind == 'grid':
            return (2, p.lane_capacity, self.grid_cells)
        return (p.vehicle_capacity * VEHICLE_FEATURES + self.list_blocks_size,)

    @property
    def list_blocks_size(self):
        """Features of a list observation after its vehicle slots (ego, road, time blocks)."""
        return ((EGO_FEATURES if self.ego_features else 0)
                + (ROAD_FEATURES if self.road_features else 0)
                + (TIME_FEATURES if self.time_features else 0))


def observe(world, params, n_lanes, lane_width_m, ego_lane, out=None, parallel=False,
            order=None, time_limit=None):
    """Return the observations of a batch of worlds, float32 of shape (B, *params.shape(...)).

    ``world`` is a ``highway_common.world.WorldState`` (each episode's lane count is its
    ``n_lanes``); ``n_lanes`` is the lane capacity where ``params.lane_capacity`` is -1, and
    the world's vehicle slots are the capacity where ``vehicle_capacity`` is. ``ego_lane`` is
    the lane index the ego started in (its offset from that lane is in the ego block).
    ``out`` may be a preallocated array of that shape. ``parallel`` spreads the environments
    over the cores (large batches; each is computed as in the serial kernel, bit for bit).
    ``order`` (B, N) int64, each row a permutation of the vehicle slots, is a cache that a
    caller observing the same batch step after step may keep: the list views sort the cars
    from it (the last step's order makes sorting cheap) and leave this step's there; the
    observation is the same whatever the rows hold. ``time_limit`` (max_steps, dt_s), the
    episodes' time limit in decision steps and the step [s], is needed by the time block.
    """
    params = params.resolved(world.n_vehicles, n_lanes)
    shape = (world.batch_size, *params.shape(world.n_vehicles, n_lanes))
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32:
        raise ValueError(f'out must be float32 of shape {shape}, got {out.dtype} {out.shape}')
    if params.kind == 'grid':
        grid = _grid_parallel if parallel else _grid
        grid(world.ego, world.vehicles, world.present, world.n_lanes, float(lane_width_m),
             float(params.view_range_m), float(params.grid_cell_m), float(params.v_scale_mps),
             out)
    else:
        n = world.n_vehicles
        if order is None:
            order = np.empty((world.batch_size, n), dtype=np.int64)
            order[:] = np.arange(n)
        elif order.shape != (world.batch_size, n) or order.dtype != np.int64:
            raise ValueError(f'order must be int64 of shape {(world.batch_size, n)}, got '
                             f'{order.dtype} {order.shape}')
        if params.time_features and time_limit is None:
            raise ValueError('ObservationParams.time_features needs the time_limit '
                             '(max_steps, dt_s) of the episodes')
        max_steps, dt = time_limit if time_limit is not None else (1, 1.0)
        vehicle_list = _vehicle_list_parallel if parallel else _vehicle_list
        vehicle_list(world.ego, world.vehicles, world.present, world.target_x_m,
                     world.target_y_m, (params.kind == 'limited', float(params.view_range_m),
                                        float(params.x_scale_m), float(params.v_scale_mps),
                                        float(params.vy_scale_mps), float(lane_width_m),
                                        float((ego_lane + 0.5) * lane_width_m),
                                        params.ego_features, params.oncoming_last,
                                        params.vehicle_capacity, params.road_features,
                                        params.far_log, params.list_layout == 'lanes',
                                        params.lane_capacity, params.time_features,
                                        int(max_steps),
                                        float(params.v_scale_mps * dt * max_steps)),
                     world.n_lanes, world.step, world.goal_x_m, order, out)
    return out


@kernel
def _vehicle_list_env(b, ego, veh, present, target_x, target_y, opts, n_lanes, steps, goal_x,
                      key, order, out):
    """The list observation of environment ``b`` (``key``: scratch of N).

    ``order`` (N,) is a permutation of the slots; it leaves sorted nearest first.
    """
    (limited, view_range, x_scale, v_scale, vy_scale, lane_w, lane_y, ego_features,
     oncoming_last, capacity, road_features, far_log, by_lane, lane_capacity, time_features,
     max_steps, goal_scale) = opts
    n = veh.shape[1]
    ex, ey, ev = ego[b, EGO_X], ego[b, EGO_Y], ego[b, EGO_VX]
    for j in range(n):
        dx = veh[b, j, VEH_X] - ex
        seen = present[b, j] and (not limited or abs(dx) <= view_range)
        key[j] = abs(dx) if seen else np.inf
        if seen and oncoming_last and veh[b, j, VEH_VX] < 0.0:
            key[j] += 1e9                           # after every same-direction car
    # Nearest first, equal keys in slot order: an insertion sort by (key, slot), whose
    # result does not depend on the order it starts from.
    for q in range(1, n):
        j = order[q]
        k = q
        while k > 0 and (key[order[k - 1]] > key[j]
                         or (key[order[k - 1]] == key[j] and order[k - 1] > j)):
            order[k] = order[k - 1]
            k -= 1
        order[k] = j
    for f in range(VEHICLE_FEATURES * capacity):
        out[b, f] = 0.0
    if by_lane:
        per_lane = capacity // lane_capacity
        for lane in range(lane_capacity):          # each lane's nearest, in its own slots
            k = lane * per_lane
            for q in range(n):
                j = order[q]
                if key[j] == np.inf or k == (lane + 1) * per_lane:
                    break
                if int(np.floor(veh[b, j, VEH_Y] / lane_w)) == lane:
                    _vehicle_slot(b, j, k, ex, ey, ev, veh, x_scale, v_scale, lane_w,
                                  far_log, out)
                    k += 1
    else:
        for k in range(min(capacity, n)):
            j = order[k]
            if key[j] < np.inf:
                _vehicle_slot(b, j, k, ex, ey, ev, veh, x_scale, v_scale, lane_w, far_log,
                              out)
    _ego_road_time(b, VEHICLE_FEATURES * capacity, ego, target_x, target_y, n_lanes, steps,
                   goal_x, opts, out)


@kernel
def _ego_road_time(b, base, ego, target_x, target_y, n_lanes, steps, goal_x, opts, out):
    """The ego, road and time blocks of environment ``b``'s list, from index ``base`` on."""
    (_, _, x_scale, v_scale, vy_scale, lane_w, lane_y, ego_features, _, _, road_features, _,
     _, _, time_features, max_steps, goal_scale) = opts
    ex, ey, ev = ego[b, EGO_X], ego[b, EGO_Y], ego[b, EGO_VX]
    if ego_features:
        out[b, base] = (ey - lane_y) / lane_w
        out[b, base + 1] = ego[b, EGO_VY] / vy_scale
        out[b, base + 2] = ev / v_scale
        out[b, base + 3] = min(max(target_x[b] - ex, 0.0), x_scale) / x_scale
        out[b, base + 4] = (target_y[b] - ey) / lane_w
        base += EGO_FEATURES
    if road_features:
        out[b, base] = ey / lane_w
        out[b, base + 1] = (n_lanes[b] * lane_w - ey) / lane_w
        base += ROAD_FEATURES
    if time_features:
        out[b, base] = max(max_steps - steps[b], 0) / max_steps
        has_goal = goal_x[b] < np.inf
        out[b, base + 1] = 1.0 if has_goal else 0.0
        out[b, base + 2] = max(goal_x[b] - ex, 0.0) / goal_scale if has_goal else 0.0


@kernel
def _vehicle_slot(b, j, k, ex, ey, ev, veh, x_scale, v_scale, lane_w, far_log, out):
    """Car ``j`` of environment ``b`` into list slot ``k``: present, dx, dy, dv."""
    base = VEHICLE_FEATURES * k
    out[b, base] = 1.0
    d = (veh[b, j, VEH_X] - ex) / x_scale
    if far_log and abs(d) > 1.0:
        d = np.sign(d) * (1.0 + np.log(abs(d)))
    out[b, base + 1] = d
    out[b, base + 2] = (veh[b, j, VEH_Y] - ey) / lane_w
    out[b, base + 3] = (veh[b, j, VEH_VX] - ev) / v_scale


@kernel
def _vehicle_list(ego, veh, present, target_x, target_y, opts, n_lanes, steps, goal_x, order,
                  out):
    key = np.empty(max(veh.shape[1], 1))
    for b in range(ego.shape[0]):
        _vehicle_list_env(b, ego, veh, present, target_x, target_y, opts, n_lanes, steps,
                          goal_x, key, order[b], out)


@parallel_kernel
def _vehicle_list_parallel(ego, veh, present, target_x, target_y, opts, n_lanes, steps, goal_x,
                           order, out):
    for b in prange(ego.shape[0]):
        key = np.empty(max(veh.shape[1], 1))
        _vehicle_list_env(b, ego, veh, present, target_x, target_y, opts, n_lanes, steps,
                          goal_x, key, order[b], out)


@kernel
def _grid_env(b, ego, veh, present, road_lanes, lane_w, view_range, cell, v_scale, out):
    """The grid observation of environment ``b``."""
    n = veh.shape[1]
    n_lanes = out.shape[2]
    cells = out.shape[3]
    centre = cells // 2
    out[b] = 0.0
    ex, ey, ev = ego[b, EGO_X], ego[b, EGO_Y], ego[b, EGO_VX]
    for j in range(n):
        dx = veh[b, j, VEH_X] - ex
        lane = int(np.floor(veh[b, j, VEH_Y] / lane_w))
        if not present[b, j] or abs(dx) > view_range or lane < 0 or lane >= n_lanes:
            continue
        # The car covers the cells from its rear to its front bumper.
        half = 0.5 * veh[b, j, VEH_LENGTH]
        first = int(np.floor((dx - half) / cell + 0.5)) + centre
        last = int(np.floor((dx + half) / cell + 0.5)) + centre
        dv = (veh[b, j, VEH_VX] - ev) / v_scale
        for c in range(max(first, 0), min(last, cells - 1) + 1):
            out[b, 0, lane, c] = 1.0
            out[b, 1, lane, c] = dv
    # Lanes this episode's road lacks: off-road, occupied from end to end.
    for lane in range(road_lanes[b], n_lanes):
        for c in range(cells):
            out[b, 0, lane, c] = 1.0
    # The ego: negative occupancy in the lanes it covers, weighted by its lateral overlap.
    for lane in range(min(road_lanes[b], n_lanes)):
        w = 1.0 - abs(ey - (lane + 0.5) * lane_w) / lane_w
        out[b, 0, lane, centre] = -max(w, 0.0)


@kernel
def _grid(ego, veh, present, road_lanes, lane_w, view_range, cell, v_scale, out):
    for b in range(ego.shape[0]):
        _grid_env(b, ego, veh, present, road_lanes, lane_w, view_range, cell, v_scale, out)


@parallel_kernel
def _grid_parallel(ego, veh, present, road_lanes, lane_w, view_range, cell, v_scale, out):
    for b in prange(ego.shape[0]):
        _grid_env(b, ego, veh, present, road_lanes, lane_w, view_range, cell, v_scale, out)
