"""A hand-written overtaking rule: the baseline the learned policy has to beat.

It reads the world directly (not an observation) and picks the same actions a policy picks:
pull out when a slow car is close ahead and the passing lane is free for as long as the pass
takes, return once every slow car is passed, and abort to the own lane when an oncoming car
gets close. It shows that the scenarios can be solved with the action set and gives the demo a
sensible driver before a trained policy exists.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RuleParams:
    """Thresholds of the rule."""

    pull_out_gap_m: float = 70.0
    """Pull out when the car ahead in the own lane is closer than this [m]."""

    pass_margin_m: float = 15.0
    """Return when the ego's rear is this far ahead of every slow car's front [m]."""

    oncoming_margin_s: float = 4.0
    """Time an oncoming car must stay away beyond the estimated end of the pass [s]."""

    abort_ttc_s: float = 6.0
    """Abort an overtake when an oncoming car would meet the ego within this time [s]."""

    distance_factor: int = 3
    """Distance factor d of the lane-change targets (a 3.5 m change over 3 s needs ~2.2 m/s^2
    of lateral acceleration)."""


class RuleBasedPolicy:
    """Overtake-and-return rule for a batch of worlds."""

    def __init__(self, scenario, codec, params=RuleParams()):
        self.scenario = scenario
        self.codec = codec
        self.params = params

    def act(self, world):
        """Return (B,) actions for a ``WorldState`` batch."""
        s, p = self.scenario, self.params
        w = s.lane_width_m
        onc = s.high('n_oncoming') > 0 and s.oncoming_lane >= 0
        home, passing = s.ego_lane, s.oncoming_lane if onc else min(s.ego_lane + 1,
                                                                    s.max_lanes - 1)
        ex, ev = world.ego_x_m[:, None], world.ego_vx_mps[:, None]
        target_lane = np.floor(world.target_y_m / w).astype(int)
        veh_lane = np.floor(world.y_m / w).astype(int)
        forward = world.present & (world.vx_mps >= 0.0)
        oncoming = world.present & (world.vx_mps < 0.0)
        dx = world.x_m - ex
        gap = dx - 0.5 * (world.length_m + world.ego_length_m[:, None])
        # Slow cars still to pass; the pass covers the nearest one and those close behind it.
        to_pass = forward & (world.x_m + 0.5 * world.length_m + p.pass_margin_m
                             > ex - 0.5 * world.ego_length_m[:, None])
        lead_dx = np.where(to_pass, dx, np.inf).min(axis=1, keepdims=True)
        group = to_pass & (dx < lead_dx + p.pull_out_gap_m)
        closing = np.maximum(ev - np.where(group, world.vx_mps, 0.0), 1.0)
        pass_time = np.where(group, (dx + world.length_m + p.pass_margin_m) / closing, 0.0)
        pass_time = pass_time.max(axis=1) + p.distance_factor
        # Oncoming cars: time until they meet the ego (closing speed ev + |v|).
        meet = np.where(oncoming & (dx > 0.0), dx / (ev - world.vx_mps), np.inf).min(axis=1)
        ahead_home = forward & (veh_lane == home) & (gap > -world.length_m)
        lead_gap = np.where(ahead_home, gap, np.inf).min(axis=1)
        lane_busy = (forward & (veh_lane == passing) & (dx > -30.0) & (dx < 60.0)).any(axis=1)
        passing_free = (~lane_busy) & (meet > pass_time + p.oncoming_margin_s)
        # Back home once no slow car is beside the ego or within the pull-out gap ahead.
        home_free = ~(forward & (veh_lane == home)
                      & (dx > -(world.length_m + p.pass_margin_m))
                      & (dx < p.pull_out_gap_m)).any(axis=1)

        keep = self.codec.keep_action
        actions = np.full(world.batch_size, keep, dtype=np.int64)
        pull_out = (target_lane == home) & (lead_gap < p.pull_out_gap_m) & passing_free
        go_home = (target_lane == passing) & (home_free | (meet < p.abort_ttc_s))
        d = p.distance_factor
        actions[pull_out] = self.codec.encode(passing, d)
        actions[go_home] = self.codec.encode(home, d)
        return actions
