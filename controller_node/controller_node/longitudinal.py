"""Longitudinal controller of the ego vehicle (paper eq. 10), for a batch of environments.

The paper's controller keeps a safety distance ``d_s`` to the car in front and its speed::

    acc_x = alpha * (v_front - v) + 0.25 * alpha**2 * (dist - d_s)        (eq. 10)

With ``e = dist - d_s`` this is ``e'' + alpha e' + alpha**2 / 4 e = 0`` for a front car at
constant speed and a constant ``d_s``: a critically damped second-order system, which is why
the ego settles on the safety distance without overshooting into the car ahead. Like the IDM
it is inspired by, the free-road term ``alpha * (v_max - v)`` is taken as well and the smaller
of the two commands wins, so the ego cruises at ``v_max`` until a slower car is close.

The safety distance is time-gap based, ``d_s = standstill_gap_m + time_gap_s * v``, and
``dist`` is the bumper-to-bumper gap. The time gap adds damping: the poles then solve
``l**2 + (alpha + alpha**2 T / 4) l + alpha**2 / 4 = 0``, -1 and -0.25 per second with the
defaults, an overdamped approach (4 s time constant) that never undershoots ``d_s``.
The per-environment functions are compiled with numba
and shared by the node, the batch API below and the fused training step; this module imports
no ROS package.
"""

from dataclasses import dataclass, fields
import math

import numpy as np

from highway_common.jit import float_fields, kernel
from highway_common.world import EGO_LENGTH, EGO_VX, EGO_X, EGO_Y, VEH_LENGTH, VEH_VX, VEH_X, VEH_Y


@dataclass(frozen=True)
class ControllerParams:
    """Parameters of the longitudinal controller (one source of truth for node and training)."""

    alpha_per_s: float = 1.0
    """Gain alpha of eq. 10 [1/s]; with a constant d_s the gap error has a double pole at
    -alpha/2 (see the module docstring for the time-gap case)."""

    standstill_gap_m: float = 5.0
    """Safety distance at standstill, bumper to bumper [m]."""

    time_gap_s: float = 1.0
    """Time gap added to the safety distance per m/s of ego speed [s]."""

    accel_max_mps2: float = 2.0
    """Largest commanded acceleration [m/s^2] (comfortable highway acceleration)."""

    decel_max_mps2: float = 8.0
    """Largest commanded deceleration, a positive number [m/s^2] (emergency braking)."""

    lane_capture_m: float = 1.0
    """A car counts as in a lane when its centre is within half a lane width plus this [m]."""

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'ControllerParams.{f.name} must be a finite number, '
                                 f'got {value!r}')
        for name in ('alpha_per_s', 'accel_max_mps2', 'decel_max_mps2'):
            value = getattr(self, name)
            if value <= 0.0:
                raise ValueError(f'ControllerParams.{name} must be > 0, got {value}')
        for name in ('standstill_gap_m', 'time_gap_s', 'lane_capture_m'):
            value = getattr(self, name)
            if value < 0.0:
                raise ValueError(f'ControllerParams.{name} must be >= 0, got {value}')

    def safety_distance_m(self, v_mps):
        """Return the safety distance d_s [m] for ego speed ``v_mps`` [m/s]."""
        return self.standstill_gap_m + self.time_gap_s * np.asarray(v_mps)

    def kernel_args(self):
        """The fields as a float tuple, in declaration order, for the compiled functions."""
        return float_fields(self)


@kernel
def front_vehicle(ego_x_m, ego_y_m, target_y_m, ego_length_m, half_corridor_m,
                  x_m, y_m, vx_mps, length_m, present):
    """Gap [m] to and speed [m/s] of the car to follow, for one environment.

    The car to follow is the nearest present car ahead whose centre is within
    ``half_corridor_m`` of the ego's lateral position or of its target lane, and which moves
    the same way or stands (``vx >= 0``, the simulator's convention): eq. 10 keeps a distance
    to traffic moving the same way and stops behind a stopped car; avoiding oncoming cars
    (``vx < 0``) is the decision layer's job. Vehicle arrays have shape (N,). The gap is
    bumper to bumper; it is +inf (and the speed 0) where there is no such car.
    """
    best = np.inf
    v_front = 0.0
    ego_front = ego_x_m + 0.5 * ego_length_m
    for j in range(x_m.shape[0]):
        if not present[j] or vx_mps[j] < 0.0 or x_m[j] <= ego_x_m:
            continue
        if (abs(y_m[j] - ego_y_m) >= half_corridor_m
                and abs(y_m[j] - target_y_m) >= half_corridor_m):
            continue
        gap = x_m[j] - 0.5 * length_m[j] - ego_front
        if gap < best:
            best = gap
            v_front = vx_mps[j]
    return best, v_front


@kernel
def eq10_accel(v_mps, v_max_mps, gap_m, v_front_mps, params):
    """Commanded acceleration [m/s^2]: min(free road, eq. 10), clipped to the limits.

    ``params`` is ``ControllerParams.kernel_args()``; ``gap_m`` is +inf on a free road.
    """
    alpha, s0, time_gap, a_max, b_max, _ = params
    acc = alpha * (v_max_mps - v_mps)
    if gap_m < np.inf:
        d_s = s0 + time_gap * v_mps
        follow = alpha * (v_front_mps - v_mps) + 0.25 * alpha * alpha * (gap_m - d_s)
        acc = min(acc, follow)
    return min(max(acc, -b_max), a_max)


@kernel
def _command_batch(ego, vehicles, present, target_y_m, v_max_mps, lane_width_m, params,
                   out):
    half_corridor = 0.5 * lane_width_m + params[5]
    for b in range(ego.shape[0]):
        veh = vehicles[b]
        gap, v_front = front_vehicle(ego[b, EGO_X], ego[b, EGO_Y], target_y_m[b],
                                     ego[b, EGO_LENGTH], half_corridor, veh[:, VEH_X],
                                     veh[:, VEH_Y], veh[:, VEH_VX], veh[:, VEH_LENGTH],
                                     present[b])
        out[b] = eq10_accel(ego[b, EGO_VX], v_max_mps, gap, v_front, params)
    return out


class LongitudinalController:
    """Core of the controller node: one call per tick, from a world snapshot to commands."""

    def __init__(self, params=ControllerParams()):
        self.params = params
        self._args = params.kernel_args()

    def command(self, world, v_max_mps, lane_width_m):
        """Return the acceleration command [m/s^2], shape (B,), for a ``WorldState`` batch.

        The target lane is the end of each environment's current path (``world.target_y_m``).
        """
        out = np.empty(world.batch_size)
        return _command_batch(world.ego, world.vehicles, world.present, world.target_y_m,
                              float(v_max_mps), float(lane_width_m), self._args, out)
