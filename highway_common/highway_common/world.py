"""The world snapshot every core reads: the ego and the other vehicles of a batch.

State is packed in three arrays so that compiled kernels take few arguments and read memory
in order: ``ego`` (B, 8), ``vehicles`` (B, N, 6) and ``present`` (B, N). The column constants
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

# Columns of ``vehicles`` (B, N, 6).
VEH_X = 0
VEH_Y = 1
VEH_VX = 2
VEH_VDES = 3
VEH_LENGTH = 4
VEH_WIDTH = 5
VEH_COLUMNS = 6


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
    ``vehicles`` (B, N, 6): x, y [m], vx [m/s] (negative: oncoming), desired speed [m/s],
    length, width [m]. ``present`` (B, N): which slots hold a vehicle. ``target_x_m`` and
    ``target_y_m`` (B,): the end of the ego's current path. ``step`` (B,): decision steps
    since the episode began.
    """

    ego: np.ndarray
    vehicles: np.ndarray
    present: np.ndarray
    target_x_m: np.ndarray
    target_y_m: np.ndarray
    step: np.ndarray

    @classmethod
    def empty(cls, batch_size, n_vehicles):
        """A zeroed world of ``batch_size`` environments with ``n_vehicles`` slots."""
        return cls(ego=np.zeros((batch_size, EGO_COLUMNS)),
                   vehicles=np.zeros((batch_size, n_vehicles, VEH_COLUMNS)),
                   present=np.zeros((batch_size, n_vehicles), dtype=bool),
                   target_x_m=np.zeros(batch_size), target_y_m=np.zeros(batch_size),
                   step=np.zeros(batch_size, dtype=np.int64))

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
