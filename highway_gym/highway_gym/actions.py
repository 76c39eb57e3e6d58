"""The action codec of the paper (eqs. 5-7): an integer action to a target point.

There are ``n_lanes * d_max + 1`` actions (eq. 5). Action ``a < n_lanes * d_max`` is the target
point in lane ``a // d_max`` at the distance factor ``d = a % d_max + 1`` (eq. 7): the target
lies ``v_ego * d`` metres ahead of the ego, on the lane centre ``(lane + 1/2) * w`` (eq. 6).
The last action, ``n_lanes * d_max``, keeps the current trajectory.

Eq. 6 of the paper writes ``round(a / D_max)``; that would put a = 3 (d = 4) of D_max = 5 in
lane 1, so the lane index is the integer division ``a // d_max`` (docs/paper_conformance.md).
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ActionCodec:
    """Encode and decode the discrete actions for a road of ``n_lanes`` lanes."""

    n_lanes: int = 2
    """L_max of eq. 5: number of lanes a target can lie in."""

    d_max: int = 5
    """D_max of eq. 5: number of distance factors d = 1 .. d_max [s of travel at v_ego]."""

    def __post_init__(self):
        for name in ('n_lanes', 'd_max'):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f'ActionCodec.{name} must be a positive integer, got {value!r}')

    @property
    def n_actions(self):
        """Size of the action space, ``n_lanes * d_max + 1``."""
        return self.n_lanes * self.d_max + 1

    @property
    def keep_action(self):
        """The action that keeps the current trajectory."""
        return self.n_lanes * self.d_max

    def encode(self, lane, d):
        """Return the action of the target in lane index ``lane`` at distance factor ``d``."""
        lane, d = np.asarray(lane), np.asarray(d)
        if np.any((lane < 0) | (lane >= self.n_lanes)) or np.any((d < 1) | (d > self.d_max)):
            raise ValueError(f'lane must be in [0, {self.n_lanes}) and d in [1, {self.d_max}]')
        return lane * self.d_max + (d - 1)

    def decode(self, action):
        """Return ``(lane, d, keep)`` for integer action(s) ``action``.

        ``lane`` is the lane index (eq. 6 without the width), ``d`` the distance factor (eq. 7),
        ``keep`` whether it is the keep-trajectory action (then lane and d are -1 and 0).
        """
        a = np.asarray(action)
        if not np.issubdtype(a.dtype, np.integer):
            if np.any(a != np.round(a)):
                raise ValueError(f'actions must be integers, got {action!r}')
            a = a.astype(np.int64)
        if np.any((a < 0) | (a >= self.n_actions)):
            raise ValueError(f'actions must be in [0, {self.n_actions}), got {action!r}')
        keep = a == self.keep_action
        lane = np.where(keep, -1, a // self.d_max)
        d = np.where(keep, 0, a % self.d_max + 1)
        return lane, d, keep

    def target(self, action, ego_x_m, ego_vx_mps, lane_width_m):
        """Return ``(x_T, y_T, keep)``: the target point [m] of each action (eq. 6, 7).

        ``x_T = x_ego + v_ego * d`` and ``y_T = (lane + 1/2) * lane_width_m``; for the keep action
        both are NaN and ``keep`` is True.
        """
        lane, d, keep = self.decode(action)
        x_t = np.where(keep, np.nan, ego_x_m + ego_vx_mps * d)
        y_t = np.where(keep, np.nan, (lane + 0.5) * lane_width_m)
        return x_t, y_t, keep
