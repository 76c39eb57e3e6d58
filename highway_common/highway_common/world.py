"""The world snapshot every core reads: the ego and the other vehicles of a batch.

State is packed in three arrays so that compiled kernels take few arguments and read memory
in order: ``ego`` (B, 8), ``vehicles`` (B, N, 8) and ``present`` (B, N), with the road of each
episode beside them (``n_lanes`` and ``goal_x_m``, (B,)): scenarios may draw their lane count
and goal per episode. The column constants
below name the columns; the properties of :class:`WorldState` give named views. The
simulator owns these arrays in the in-process mode; the node graph fills the same structure
from messages, so observations, reward and controller run the same code in both modes.
"""

from dataclasses import dataclass, fields
from enum import IntEnum

import numpy as np

# Columns of ``ego`` (B, 8). Road frame: x along the road, y lateral, metres and seconds.
EGO_X = 0
EGO_Y = 1
EGO_VX = 2
EGO_VY = 3
EGO_AX = 4
EGO_AY = 5
EGO_LENGTH = 6
EGO_WIDTH = 7
EGO_COLUMNS = 8

# Columns of ``vehicles`` (B, N, 8).
VEH_X = 0
VEH_Y = 1
VEH_VX = 2
VEH_VDES = 3
VEH_LENGTH = 4
VEH_WIDTH = 5
VEH_VY = 6
VEH_TARGET_Y = 7
VEH_COLUMNS = 8

NO_GOAL = np.inf
"""``goal_x_m`` of an episode without a distance goal (it completes by passing, sec. III)."""


class EpisodeStatus(IntEnum):
    """Status of an episode after a step (the simulator decides it; every reader names it)."""

    RUNNING = 0
    COMPLETED = 1
    COLLISION = 2
    OFF_ROAD = 3
    TIMEOUT = 4


@dataclass
class WorldState:
    """A batch of B worlds with N other-vehicle slots each (float64, road frame).

    ``ego`` (B, 8): x, y [m], vx, vy [m/s], ax, ay [m/s^2], length, width [m].
    ``vehicles`` (B, N, 8): x, y [m], vx [m/s] (negative: oncoming), desired speed [m/s],
    length, width [m], lateral speed [m/s] and the y of the lane centre the car keeps or
    changes to [m]. ``present`` (B, N): which slots hold a vehicle. ``target_x_m`` and
    ``target_y_m`` (B,): the end of the ego's current path. ``step`` (B,): decision steps
    since the episode began. ``n_lanes`` (B,): lanes of each episode's road (lane i has its
    centre at (i + 1/2) * lane width); ``goal_x_m`` (B,): the x the ego must reach, or
    ``NO_GOAL`` (+inf) where the episode completes by passing the slow cars.
    """

    ego: np.ndarray
    vehicles: np.ndarray
    present: np.ndarray
    target_x_m: np.ndarray
    target_y_m: np.ndarray
    step: np.ndarray
    n_lanes: np.ndarray
    goal_x_m: np.ndarray

    @classmethod
    def empty(cls, batch_size, n_vehicles, n_lanes=2):
        """A zeroed world of ``batch_size`` environments with ``n_vehicles`` slots.

        Every episode's road has ``n_lanes`` lanes and no distance goal.
        """
        return cls(ego=np.zeros((batch_size, EGO_COLUMNS)),
                   vehicles=np.zeros((batch_size, n_vehicles, VEH_COLUMNS)),
                   present=np.zeros((batch_size, n_vehicles), dtype=bool),
                   target_x_m=np.zeros(batch_size), target_y_m=np.zeros(batch_size),
                   step=np.zeros(batch_size, dtype=np.int64),
                   n_lanes=np.full(batch_size, int(n_lanes), dtype=np.int64),
                   goal_x_m=np.full(batch_size, NO_GOAL))

    @property
    def batch_size(self):
        """Number of environments B."""
        return self.ego.shape[0]

    @property
    def n_vehicles(self):
        """Number of vehicle slots N."""
        return self.vehicles.shape[1]

    def take(self, indices):
        """Return the sub-batch ``indices`` (copies)."""
        return WorldState(**{f.name: getattr(self, f.name)[indices] for f in fields(self)})

    ego_x_m = property(lambda self: self.ego[:, EGO_X], doc='(B,) ego x [m].')
    ego_y_m = property(lambda self: self.ego[:, EGO_Y], doc='(B,) ego y [m].')
    ego_vx_mps = property(lambda self: self.ego[:, EGO_VX], doc='(B,) ego speed [m/s].')
    ego_vy_mps = property(lambda self: self.ego[:, EGO_VY], doc='(B,) lateral speed [m/s].')
    ego_ax_mps2 = property(lambda self: self.ego[:, EGO_AX], doc='(B,) accel. [m/s^2].')
    ego_ay_mps2 = property(lambda self: self.ego[:, EGO_AY], doc='(B,) lat. acc. [m/s^2].')
    ego_length_m = property(lambda self: self.ego[:, EGO_LENGTH], doc='(B,) length [m].')
    ego_width_m = property(lambda self: self.ego[:, EGO_WIDTH], doc='(B,) width [m].')
    x_m = property(lambda self: self.vehicles[:, :, VEH_X], doc='(B, N) x [m].')
    y_m = property(lambda self: self.vehicles[:, :, VEH_Y], doc='(B, N) y [m].')
    vx_mps = property(lambda self: self.vehicles[:, :, VEH_VX], doc='(B, N) speed [m/s].')
    v_desired_mps = property(lambda self: self.vehicles[:, :, VEH_VDES],
                             doc='(B, N) desired speed [m/s].')
    length_m = property(lambda self: self.vehicles[:, :, VEH_LENGTH], doc='(B, N) [m].')
    width_m = property(lambda self: self.vehicles[:, :, VEH_WIDTH], doc='(B, N) [m].')
    vy_mps = property(lambda self: self.vehicles[:, :, VEH_VY], doc='(B, N) lat. speed [m/s].')
    lane_target_y_m = property(lambda self: self.vehicles[:, :, VEH_TARGET_Y],
                               doc='(B, N) y of the lane centre each car heads for [m].')
