"""The policy's three observations of the world (paper sec. II.C), vectorised over a batch.

* ``full``: a fixed-size list of every other vehicle, relative to the ego (eq. 4):
  ``(present, (x_i - x_ego) / x_scale, (y_i - y_ego) / w, (v_i - v_ego) / v_scale)``, nearest
  first, absent slots zero.
* ``limited``: the same list, but a car farther than ``view_range_m`` (150 m, Table I) along
  the road is not seen.
* ``grid``: two layers of ``n_lanes x n_cells`` cells, the ego in the middle column: occupancy
  and velocity (``(v_i - v_ego) / v_scale``) of the other cars, per lane and 5 m cell.

Eq. 4 leaves the ego out of the state. The list observations append an ego block, the ego's
lateral offset from its initial lane, lateral speed, speed, and its current target relative to
it, because the keep action continues the current trajectory and the policy cannot know what
that does otherwise (``ego_features=False`` gives the paper's list). The grid marks the ego's
lanes in the occupancy layer with negative weights (docs/paper_conformance.md).
"""

from dataclasses import dataclass

import numpy as np

from highway_common.jit import kernel
from highway_common.world import EGO_VX, EGO_VY, EGO_X, EGO_Y, VEH_LENGTH, VEH_VX, VEH_X, VEH_Y

OBSERVATIONS = ('full', 'limited', 'grid')
"""Names of the observation kinds."""

VEHICLE_FEATURES = 4
"""Features per vehicle in the list observations: present, dx, dy, dv."""

EGO_FEATURES = 5
"""Features of the ego block: lateral offset, lateral speed, speed, target dx, target dy."""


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

    def __post_init__(self):
        if self.kind not in OBSERVATIONS:
            raise ValueError(f'ObservationParams.kind must be one of {OBSERVATIONS}, '
                             f'got {self.kind!r}')
        for name in ('view_range_m', 'x_scale_m', 'v_scale_mps', 'vy_scale_mps', 'grid_cell_m'):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f'ObservationParams.{name} must be finite and > 0, got {value}')

    @property
    def grid_cells(self):
        """Number of cells along the road (odd, so that the ego sits in the middle one)."""
        half = int(np.ceil(self.view_range_m / self.grid_cell_m - 0.5))
        return 2 * half + 1

    def shape(self, n_vehicles, n_lanes):
        """Shape of one observation."""
        if self.kind == 'grid':
            return (2, n_lanes, self.grid_cells)
        return (n_vehicles * VEHICLE_FEATURES + (EGO_FEATURES if self.ego_features else 0),)


def observe(world, params, n_lanes, lane_width_m, ego_lane, out=None):
    """Return the observations of a batch of worlds, float32 of shape (B, *params.shape(...)).

    ``world`` is a ``highway_common.world.WorldState``; ``ego_lane`` is the lane index the ego
    started in (its offset from that lane is in the ego block). ``out`` may be a preallocated
    array of that shape.
    """
    shape = (world.batch_size, *params.shape(world.n_vehicles, n_lanes))
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32:
        raise ValueError(f'out must be float32 of shape {shape}, got {out.dtype} {out.shape}')
    if params.kind == 'grid':
        _grid(world.ego, world.vehicles, world.present, n_lanes, float(lane_width_m),
              float(params.view_range_m), float(params.grid_cell_m), float(params.v_scale_mps),
              out)
    else:
        _vehicle_list(world.ego, world.vehicles, world.present, world.target_x_m,
                      world.target_y_m, params.kind == 'limited', float(params.view_range_m),
                      float(params.x_scale_m), float(params.v_scale_mps),
                      float(params.vy_scale_mps), float(lane_width_m),
                      float((ego_lane + 0.5) * lane_width_m), params.ego_features,
                      params.oncoming_last, out)
    return out


@kernel
def _vehicle_list(ego, veh, present, target_x, target_y, limited, view_range, x_scale,
                  v_scale, vy_scale, lane_w, lane_y, ego_features, oncoming_last, out):
    n = veh.shape[1]
    key = np.empty(n)
    for b in range(ego.shape[0]):
        ex, ey, ev = ego[b, EGO_X], ego[b, EGO_Y], ego[b, EGO_VX]
        for j in range(n):
            dx = veh[b, j, VEH_X] - ex
            seen = present[b, j] and (not limited or abs(dx) <= view_range)
            key[j] = abs(dx) if seen else np.inf
            if seen and oncoming_last and veh[b, j, VEH_VX] < 0.0:
                key[j] += 1e9                           # after every same-direction car
        order = np.argsort(key, kind='mergesort')       # nearest first, stable
        for k in range(n):
            j = order[k]
            base = VEHICLE_FEATURES * k
            if key[j] < np.inf:
                out[b, base] = 1.0
                out[b, base + 1] = (veh[b, j, VEH_X] - ex) / x_scale
                out[b, base + 2] = (veh[b, j, VEH_Y] - ey) / lane_w
                out[b, base + 3] = (veh[b, j, VEH_VX] - ev) / v_scale
            else:
                for f in range(VEHICLE_FEATURES):
                    out[b, base + f] = 0.0
        if ego_features:
            base = VEHICLE_FEATURES * n
            out[b, base] = (ey - lane_y) / lane_w
            out[b, base + 1] = ego[b, EGO_VY] / vy_scale
            out[b, base + 2] = ev / v_scale
            out[b, base + 3] = min(max(target_x[b] - ex, 0.0), x_scale) / x_scale
            out[b, base + 4] = (target_y[b] - ey) / lane_w


@kernel
def _grid(ego, veh, present, n_lanes, lane_w, view_range, cell, v_scale, out):
    n = veh.shape[1]
    cells = out.shape[3]
    centre = cells // 2
    out[:] = 0.0
    for b in range(ego.shape[0]):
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
        # The ego: negative occupancy in the lanes it covers, weighted by its lateral overlap.
        for lane in range(n_lanes):
            w = 1.0 - abs(ey - (lane + 0.5) * lane_w) / lane_w
            out[b, 0, lane, centre] = -max(w, 0.0)
