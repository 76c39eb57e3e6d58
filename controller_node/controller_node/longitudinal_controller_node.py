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

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from highway_common.world import EpisodeStatus
from highway_ros.conversions import EGO_FRAME, MessageBounds, ego_of_odometry
from highway_ros.health import Health
from highway_ros.parameters import declare_dataclass, declare_scenario, declare_value
from highway_ros.qos import QOS
from highway_ros.runtime import main_of
from highway_ros.stamps import stamp_of_ns
from highway_ros.ticks import TickInputs, answered_before
from highway_ros.timers import cancel_timer, steady_timer
from highway_ros.traffic import episode_of_msg, vehicles_of_cloud, world_of

from .longitudinal import ControllerParams, LongitudinalController
from .watchdog import PathSource, lane_targets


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
        self.paths = {}               # stamp -> (path, end point) of a valid path
        self.pending = None           # (stamp, tick) waiting for its path
        self.timer = None
        self.last_stamp = -1
        self.last_msg = None
        self.fallbacks = 0
        self.health = Health(self)
        # 3. Topics: each message is checked and decoded when it arrives (highway_ros.ticks).
        bounds = MessageBounds.for_scenario(self.scenario)
        self.pub_cmd = self.create_publisher(AccelStamped, 'control/command', QOS)
        self.subscribe_ticks({
            'odometry': (Odometry, 'ego/odometry', lambda m: ego_of_odometry(m, bounds)),
            'objects': (PointCloud2, 'traffic/objects',
                        lambda m: vehicles_of_cloud(m, n, bounds, self.scenario.lane_width_m)),
            'episode': (DiagnosticStatus, 'sim/episode', episode_of_msg),
        })
        self.create_subscription(Path, 'planning/trajectory', self.on_path, QOS)

    def on_path(self, msg):
        """Keep each valid path by stamp; complete a tick waiting for it."""
        stamp = self.receive_path(msg)
        if stamp is not None and self.pending is not None and self.pending[0] == stamp:
            self.complete()

    def on_tick(self, stamp, tick):
        """Command now if the tick's path is in, else wait for it (at most trajectory_wait_s)."""
        if answered_before(self, stamp, self.pub_cmd):
            return
        if tick['episode']['status'] != EpisodeStatus.RUNNING:
            return                         # an episode's last tick: nothing to command
        if self.pending is not None and stamp < self.pending[0]:
            self.health.reject('time went backwards; tick ignored')
            return
        if self.pending is not None and stamp > self.pending[0]:
            self.complete()                              # a newer tick: do not wait longer
        # The same tick sent again (nothing answered it in time) keeps the wait for its path:
        # a fallback made now would be applied by a simulator that has the path already.
        self.pending = (stamp, tick)
        if stamp in self.paths:
            self.complete()
        elif self.timer is None:
            self.timer = steady_timer(self, self.wait_s, self.complete)

    def complete(self):
        """1. take the inputs, 2. pick the path (or the fallback), 3. eq. 10, 4. publish."""
        self.cancel_wait()
        if self.pending is None:
            return
        stamp, tick = self.pending
        self.pending = None
        # 1. Take the tick's inputs (validated when they arrived).
        s = self.scenario
        ego = tick['odometry']
        vehicles, present = tick['objects']
        # 2. The lane targets: the tick's path, the latest recent one, or the fallback.
        stale_ns = self.stale_ticks * self.window.dt_ns
        ends = {t: end for t, (_, end) in self.paths.items()}
        targets, source = lane_targets(ends, stamp, stale_ns, ego[0], ego[1],
                                       s.lane_width_m, s.max_lanes)
        self.report(source)
        # 3. Eq. 10 towards each target; the smallest command wins.
        accel = min(self.command(ego, vehicles, present, target) for target in targets)
        if source is PathSource.STALE:
            accel = min(accel, 0.0)         # fallback: follow, but never speed up blind
        if not math.isfinite(accel):           # extreme inputs: never send a non-finite command
            self.health.reject(f'eq. 10 gave {accel} for this tick; braking instead')
            accel = -self.params.decel_max_mps2
        # 4. Publish.
        self.publish_command(stamp, accel, source)

    def cancel_wait(self):
        """Stop waiting for the path of the pending tick."""
        self.timer = cancel_timer(self, self.timer)

    def report(self, source):
        """Set the health from where the tick's targets come (a ``PathSource``)."""
        if source is PathSource.TICK:
            self.health.set(0, 'ok')
        elif source is PathSource.LATE:
            self.health.set(1, 'trajectory late: using the latest one')
        else:
            self.fallbacks += 1
            self.health.set(1, f'trajectory stale ({self.stale_ticks} ticks): lane keeping')

    def publish_command(self, stamp, accel, source):
        """Publish the command of a tick; keep it for a repeat of the tick if made on its path.

        One made without the tick's path is made again when the tick is repeated: the path
        may have come since (at start-up the simulator repeats its first tick until the
        planner's first path is in).
        """
        msg = AccelStamped()
        msg.header.stamp = stamp_of_ns(stamp)
        msg.header.frame_id = EGO_FRAME
        msg.accel.linear.x = accel
        self.last_stamp = stamp
        self.last_msg = msg if source is PathSource.TICK else None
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
