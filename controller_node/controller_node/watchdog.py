"""The controller's watchdog on the trajectory: which lane targets a tick is commanded with.

The node keeps the end points of the recent valid paths by stamp. A tick is commanded with its
own path, else with the latest path of the last ``stale_after_ticks`` ticks; once that is
older (or there is none) the path is stale and the fallback keeps to the lane the ego is in
*and* to the lane of the last path, whichever asks for less acceleration, never above zero
(the node clips it). No ROS import.
"""

import enum
import math


class PathSource(enum.Enum):
    """Where the targets of a tick come from."""

    TICK = 'tick'
    """The path of the tick itself."""

    LATE = 'late'
    """The latest recent path: the tick's own is late."""

    STALE = 'stale'
    """None is recent: lane keeping, in the ego's lane and the last path's."""


def lane_targets(paths, stamp_ns, stale_ns, ego_x_m, ego_y_m, lane_width_m, n_lanes):
    """Return ``(targets, source)``: the end points (x, y) [m] to command the tick towards.

    ``paths`` maps stamps [ns] to the end points of valid paths; a path is recent when it is
    at most ``stale_ns`` older than the tick (``stamp_ns``), strictly. The fallback's own lane
    is the ego's lane, clipped to the road's ``n_lanes`` lanes of ``lane_width_m``.
    """
    if stamp_ns in paths:
        return [paths[stamp_ns]], PathSource.TICK
    recent = [t for t in paths if stamp_ns - stale_ns < t <= stamp_ns]
    if recent:
        return [paths[max(recent)]], PathSource.LATE
    lane = min(max(math.floor(ego_y_m / lane_width_m), 0), n_lanes - 1)
    targets = [(ego_x_m, (lane + 0.5) * lane_width_m)]
    older = [t for t in paths if t <= stamp_ns]
    if older:
        targets.append(paths[max(older)])
    return targets, PathSource.STALE
