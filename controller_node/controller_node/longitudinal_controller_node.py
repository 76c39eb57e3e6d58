"""``longitudinal_controller``: eq. 10 as a node.

Per tick (matched by stamp): ``ego/odometry``, ``traffic/objects`` and ``planning/trajectory``
in, ``control/command`` (geometry_msgs/AccelStamped) out. The target lane is the end of the
path of the tick. Interfaces: ``docs/interfaces.md``.
"""

from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry, Path
from planner_node.ros_common import (EGO_FRAME, QOS, MessageError, TickSync,
                                     declare_dataclass, declare_value, ego_of_odometry,
                                     main_of, ns_of_stamp, path_of_msg, stamp_of_ns)
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from sim_node.ros_messages import vehicles_of_cloud, world_of
from sim_node.scenario import ScenarioParams, get_scenario

from .longitudinal import ControllerParams, LongitudinalController


class LongitudinalControllerNode(Node):
    """The controller as a node; see the module docstring."""

    def __init__(self):
        super().__init__('longitudinal_controller')
        # 1. Parameters.
        self.params = declare_dataclass(self, ControllerParams, 'controller')
        name = declare_value(self, 'scenario.name', 'oncoming',
                             'Base scenario, overtake or oncoming; the other scenario.* '
                             'parameters override its fields.')
        self.scenario = declare_dataclass(self, ScenarioParams, 'scenario', get_scenario(name),
                                          skip=('name',))
        # 2. The core.
        self.core = LongitudinalController(self.params)
        self.last_stamp = -1
        self.last_msg = None
        # 3. Topics.
        self.sync = TickSync(('odometry', 'objects', 'path'))
        self.pub_cmd = self.create_publisher(AccelStamped, 'control/command', QOS)
        for topic, kind, name in (('ego/odometry', Odometry, 'odometry'),
                                  ('traffic/objects', PointCloud2, 'objects'),
                                  ('planning/trajectory', Path, 'path')):
            self.create_subscription(kind, topic, self._collector(name), QOS)

    def _collector(self, name):
        def callback(msg):
            stamp = ns_of_stamp(msg.header.stamp)
            tick = self.sync.add(name, stamp, msg)
            if tick is not None:
                self.on_tick(stamp, tick)
        return callback

    def on_tick(self, stamp, tick):
        """1. validate, 2. rebuild the world, 3. eq. 10, 4. publish."""
        if stamp == self.last_stamp and self.last_msg is not None:
            self.pub_cmd.publish(self.last_msg)
            return
        if stamp < self.last_stamp:
            self.get_logger().warn('time went backwards; tick ignored', throttle_duration_sec=1.0)
            return
        s = self.scenario
        try:
            ego = ego_of_odometry(tick['odometry'])
            vehicles, present = vehicles_of_cloud(tick['objects'], s.n_vehicles)
            _, end_x, end_y = path_of_msg(tick['path'])
        except MessageError as exc:
            self.get_logger().warn(f'rejected tick: {exc}', throttle_duration_sec=1.0)
            return
        world = world_of(ego, vehicles, present, (end_x, end_y), s.vehicle_length_m,
                         s.vehicle_width_m)
        accel = float(self.core.command(world, s.v_max_mps, s.lane_width_m)[0])
        msg = AccelStamped()
        msg.header.stamp = stamp_of_ns(stamp)
        msg.header.frame_id = EGO_FRAME
        msg.accel.linear.x = accel
        self.last_stamp, self.last_msg = stamp, msg
        self.pub_cmd.publish(msg)


def main(args=None):
    """Entry point of ``longitudinal_controller``."""
    raise SystemExit(main_of(LongitudinalControllerNode, args))


if __name__ == '__main__':
    main()
