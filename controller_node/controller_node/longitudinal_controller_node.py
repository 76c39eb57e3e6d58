"""``longitudinal_controller``: eq. 10 as a node, with a watchdog on the trajectory.

Per tick (matched by stamp): ``ego/odometry`` and ``traffic/objects`` in, with the
``planning/trajectory`` of the same stamp; ``control/command`` (geometry_msgs/AccelStamped)
out. The target lane is the end of the tick's path. If that path does not come within
``trajectory_wait_s`` the controller commands with the latest valid path; once that is older
than ``stale_after_ticks`` ticks (or there is none) it falls back to following the car in
front in the lane the ego is in *and* in the lane of the last path, whichever asks for less
acceleration, never above zero (it holds its speed or slows, as it cannot know where the
ego will be steered), and reports the fallback on ``/diagnostics``. It keeps a safe distance
whatever the other nodes do. Interfaces: ``docs/interfaces.md``.
"""

import math

from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from highway_ros.conversions import EGO_FRAME, MessageError, ego_of_odometry, path_of_msg
from highway_ros.health import Health
from highway_ros.parameters import declare_dataclass, declare_scenario, declare_value
from highway_ros.qos import QOS
from highway_ros.runtime import main_of
from highway_ros.stamps import ns_of_stamp, stamp_of_ns
from highway_ros.ticks import TickInputs, TickSync, answered_before
from highway_ros.traffic import vehicles_of_cloud, world_of

from .longitudinal import ControllerParams, LongitudinalController
from .watchdog import PathSource, lane_targets

DT_NS = 200_000_000


class LongitudinalControllerNode(TickInputs, Node):
    """The controller as a node; see the module docstring."""

    def __init__(self):
        super().__init__('longitudinal_controller')
        # 1. Parameters.
        self.params = declare_dataclass(self, ControllerParams, 'controller')
        self.scenario = declare_scenario(self)
        self.wait_s = declare_value(self, 'trajectory_wait_s', 0.05,
                                    'Wait this long [s, wall] for the path of a tick before '
                                    'commanding with the latest one.')
        self.stale_ticks = declare_value(self, 'stale_after_ticks', 2,
                                         'A path this many ticks old is stale: fall back to '
                                         'lane keeping without acceleration.')
        if not self.wait_s >= 0 or self.stale_ticks < 0:
            raise ValueError('trajectory_wait_s and stale_after_ticks must be >= 0')
        # 2. The core and the watchdog's state.
        self.core = LongitudinalController(self.params)
        n = self.scenario.n_vehicles                 # compile (load) the kernels before a tick
        self.command((0.0, 1.75, 30.0, 0.0), np.zeros((n, 6)), np.zeros(n, bool), (1.0, 1.75))
        self.paths = {}               # stamp -> end point of a valid path
        self.pending = None           # (stamp, tick) waiting for its path
        self.timer = None
        self.last_stamp = -1
        self.last_msg = None
        self.fallbacks = 0
        self.health = Health(self)
        # 3. Topics.
        self.sync = TickSync(('odometry', 'objects'))
        self.pub_cmd = self.create_publisher(AccelStamped, 'control/command', QOS)
        self.create_subscription(Odometry, 'ego/odometry',
                                 lambda m: self.on_msg('odometry', m, m.header.stamp), QOS)
        self.create_subscription(PointCloud2, 'traffic/objects',
                                 lambda m: self.on_msg('objects', m, m.header.stamp), QOS)
        self.create_subscription(Path, 'planning/trajectory', self.on_path, QOS)

    def on_path(self, msg):
        """Keep the end point of each valid path; complete a tick waiting for it."""
        try:
            _, end_x, end_y = path_of_msg(msg)
        except MessageError as exc:
            self.health.reject(exc)
            return
        stamp = ns_of_stamp(msg.header.stamp)
        self.paths[stamp] = (end_x, end_y)
        for old in sorted(self.paths)[:-8]:
            del self.paths[old]
        if self.pending is not None and self.pending[0] == stamp:
            self.complete()

    def on_tick(self, stamp, tick):
        """Command now if the tick's path is in, else wait for it (at most trajectory_wait_s)."""
        if answered_before(self, stamp, self.pub_cmd):
            return
        if self.pending is not None:
            self.complete()                              # a newer tick: do not wait longer
        self.pending = (stamp, tick)
        if stamp in self.paths:
            self.complete()
        elif self.timer is None:
            self.timer = self.create_timer(self.wait_s, self.complete,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))

    def complete(self):
        """1. validate, 2. pick the path (or the fallback), 3. eq. 10, 4. publish."""
        self.cancel_wait()
        if self.pending is None:
            return
        stamp, tick = self.pending
        self.pending = None
        # 1. Take the tick's messages and validate them.
        s = self.scenario
        try:
            ego = ego_of_odometry(tick['odometry'])
            vehicles, present = vehicles_of_cloud(tick['objects'], s.n_vehicles)
        except MessageError as exc:
            self.health.reject(exc)
            return
        # 2. The lane targets: the tick's path, the latest recent one, or the fallback.
        targets, source = lane_targets(self.paths, stamp, self.stale_ticks * DT_NS, ego[0],
                                       ego[1], s.lane_width_m, s.n_lanes)
        self.report(source)
        # 3. Eq. 10 towards each target; the smallest command wins.
        accel = min(self.command(ego, vehicles, present, target) for target in targets)
        if source is PathSource.STALE:
            accel = min(accel, 0.0)         # fallback: follow, but never speed up blind
        if not math.isfinite(accel):           # extreme inputs: never send a non-finite command
            self.health.reject(f'eq. 10 gave {accel} for this tick; braking instead')
            accel = -self.params.decel_max_mps2
        # 4. Publish.
        self.publish_command(stamp, accel)

    def cancel_wait(self):
        """Stop waiting for the path of the pending tick."""
        if self.timer is not None:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = None

    def report(self, source):
        """Set the health from where the tick's targets come (a ``PathSource``)."""
        if source is PathSource.TICK:
            self.health.set(0, 'ok')
        elif source is PathSource.LATE:
            self.health.set(1, 'trajectory late: using the latest one')
        else:
            self.fallbacks += 1
            self.health.set(1, f'trajectory stale ({self.stale_ticks} ticks): lane keeping')

    def publish_command(self, stamp, accel):
        """Publish the command of a tick (and keep it, for a repeated tick)."""
        msg = AccelStamped()
        msg.header.stamp = stamp_of_ns(stamp)
        msg.header.frame_id = EGO_FRAME
        msg.accel.linear.x = accel
        self.last_stamp, self.last_msg = stamp, msg
        self.health.ticks += 1
        self.health.values['fallback_ticks'] = self.fallbacks
        self.pub_cmd.publish(msg)

    def command(self, ego, vehicles, present, target_xy):
        """Eq. 10 for one target lane (the core, on the world rebuilt from the messages)."""
        s = self.scenario
        world = world_of(ego, vehicles, present, target_xy, s.vehicle_length_m,
                         s.vehicle_width_m)
        return float(self.core.command(world, s.v_max_mps, s.lane_width_m)[0])


def main(args=None):
    """Entry point of ``longitudinal_controller``."""
    raise SystemExit(main_of(LongitudinalControllerNode, args))


if __name__ == '__main__':
    main()
