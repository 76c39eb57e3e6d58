"""The simulator's ``viz/markers``: boxes for the cars, lane lines and the planned path."""

from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from highway_common.world import (EGO_LENGTH, EGO_WIDTH, EGO_X, EGO_Y, VEH_LENGTH, VEH_VX,
                                  VEH_WIDTH, VEH_X, VEH_Y)

from .conversions import MAP_FRAME
from .stamps import stamp_of_ns


class MarkerWriter:
    """visualization_msgs/MarkerArray of a world: cars as cubes, lane lines, the path.

    The marker objects are built once and updated in place each tick (building them costs
    about a millisecond). Absent vehicles are sent with action DELETE.
    """

    def __init__(self, n_vehicles, lane_width_m, n_lanes):
        self.lane_width_m, self.n_lanes = lane_width_m, n_lanes
        self.cars = [self._marker('ego', 0, Marker.CUBE, (0.1, 0.4, 0.9))]
        self.cars += [self._marker('vehicles', j, Marker.CUBE, (0.5, 0.5, 0.5))
                      for j in range(n_vehicles)]
        self.lines = self._marker('road', 0, Marker.LINE_LIST, (1.0, 1.0, 1.0))
        self.lines.scale.x = 0.15
        self.lines.points = [Point() for _ in range(2 * (n_lanes + 1))]
        for lane in range(n_lanes + 1):
            self.lines.points[2 * lane].y = self.lines.points[2 * lane + 1].y = (
                lane * lane_width_m)
        self.path = self._marker('path', 0, Marker.LINE_STRIP, (0.1, 0.9, 0.2))
        self.path.scale.x = 0.3
        self.msg = MarkerArray(markers=[*self.cars, self.lines, self.path])

    @staticmethod
    def _marker(ns, ident, kind, colour):
        m = Marker(ns=ns, id=ident, type=kind, action=Marker.ADD)
        m.header.frame_id = MAP_FRAME
        m.pose.orientation.w = 1.0
        m.color.r, m.color.g, m.color.b = colour
        m.color.a = 1.0
        m.scale.z = 1.5
        m.pose.position.z = 0.75
        return m

    def update(self, stamp_ns, world, path_x, path_y):
        """Return the MarkerArray of environment 0 of ``world`` and the sampled path."""
        stamp = stamp_of_ns(stamp_ns)
        ego = world.ego[0]
        rows = [(ego[EGO_X], ego[EGO_Y], ego[EGO_LENGTH], ego[EGO_WIDTH], True, 1.0)]
        for j in range(world.n_vehicles):
            v = world.vehicles[0, j]
            rows.append((v[VEH_X], v[VEH_Y], v[VEH_LENGTH], v[VEH_WIDTH],
                         bool(world.present[0, j]), v[VEH_VX]))
        for m, (x, y, length, width, present, vx) in zip(self.cars, rows):
            m.header.stamp = stamp
            m.action = Marker.ADD if present else Marker.DELETE
            m.pose.position.x, m.pose.position.y = float(x), float(y)
            m.scale.x, m.scale.y = float(max(length, 0.1)), float(max(width, 0.1))
            if m.ns == 'vehicles':
                m.color.r = 0.9 if vx < 0 else 0.5            # oncoming cars in red
        self.lines.header.stamp = self.path.header.stamp = stamp
        x0, x1 = float(ego[EGO_X]) - 100.0, float(ego[EGO_X]) + 300.0
        for k, point in enumerate(self.lines.points):
            point.x = x0 if k % 2 == 0 else x1
        if len(self.path.points) != len(path_x):
            self.path.points = [Point(z=0.05) for _ in path_x]
        for point, x, y in zip(self.path.points, path_x, path_y):
            point.x, point.y = float(x), float(y)
        return self.msg
