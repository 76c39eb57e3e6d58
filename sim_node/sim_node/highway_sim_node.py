"""``highway_sim``: the simulator node, the clock of the graph.

Each tick it publishes ``/clock``, ``ego/odometry``, ``traffic/objects``, ``sim/episode`` and
``viz/markers`` with one stamp; it applies the ``planning/trajectory`` and ``control/command``
of that stamp and advances 0.2 s. In lockstep mode it waits for them (and repeats the tick if
they do not come within ``tick_timeout_s``); in real time it advances on a wall timer with the
latest ones. After ``episodes`` episodes it writes a JSON summary and exits. Interfaces:
``docs/interfaces.md``.
"""

import json
import os
import pathlib
import time

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from highway_common.world import EGO_VX, EGO_VY, EGO_X, EGO_Y, EpisodeStatus
from highway_ros.conversions import MessageError, odometry_msg, path_of_msg
from highway_ros.health import Health
from highway_ros.markers import MarkerWriter
from highway_ros.parameters import declare_dataclass, declare_scenario, declare_value
from highway_ros.qos import QOS
from highway_ros.runtime import main_of
from highway_ros.stamps import ns_of_stamp
from highway_ros.timers import cancel_timer, steady_timer
from highway_ros.traffic import STATUS_NAMES, cloud_msg, episode_msg

from .idm import IDMParams
from .mobil import MobilParams
from .render import filmstrip, label, render_frame, save_png
from .runs import (DT_NS, MAX_ACCEL_MPS2, MAX_PATH_OFFSET_M, PARAMETERS, TickAnswers,
                   episode_result, path_leaves_road, path_offset_m, same_path, summarize)
from .simulator import HighwaySim


class HighwaySimNode(Node):
    """The simulator as a node; see the module docstring."""

    def __init__(self):
        super().__init__('highway_sim')
        # 1. Parameters (docs/interfaces.md; defaults from the core dataclasses).
        self.scenario = declare_scenario(self)
        self.idm = declare_dataclass(self, IDMParams, 'idm')
        self.mobil = declare_dataclass(self, MobilParams, 'mobil')
        for name, default, description in PARAMETERS:
            setattr(self, name, declare_value(self, name, default, description))
        if self.clock_mode not in ('lockstep', 'realtime'):
            raise ValueError(f"clock_mode must be 'lockstep' or 'realtime', "
                             f'got {self.clock_mode!r}')
        if self.episodes < 0:
            raise ValueError(f'episodes must be >= 0, got {self.episodes}')
        if not self.realtime_factor > 0 or not self.tick_timeout_s > 0:
            raise ValueError('realtime_factor and tick_timeout_s must be > 0')

        # 2. The core: a batch of one environment.
        self.sim = HighwaySim(self.scenario, 1, self.idm, self.mobil)
        self.markers = MarkerWriter(self.scenario.n_vehicles, self.scenario.lane_width_m,
                                    self.scenario.max_lanes)
        self.episode = 0
        self.reset_episode()
        self.tick = 0
        self.speed_sum = 0.0
        self.results = []
        self.latest_path = None
        self.latest_accel = 0.0
        self.started = None
        self.last_publish = None
        self.tick_latency_s = []
        self.done = False
        self.exit_code = 0
        self.grace_timer = None
        self.ack_timer = None
        self.first_path_seen = False
        self.ending = False
        self.paths_missed = 0
        self.missed_steps = []        # steps of this episode that had no path from the planner
        self.health = Health(self)
        self.health.values['ticks_asked_again'] = 0   # commands that came before their path
        self.answers = TickAnswers(self.health, DT_NS)       # the tick's path and command
        self.paths, self.commands = self.answers.paths, self.answers.commands

        # 3. Topics.
        self.frames = []
        self.frame_ticks = set()
        self.pub_clock = self.create_publisher(Clock, '/clock', QOS)
        self.pub_odom = self.create_publisher(Odometry, 'ego/odometry', QOS)
        self.pub_objects = self.create_publisher(PointCloud2, 'traffic/objects', QOS)
        self.pub_episode = self.create_publisher(DiagnosticStatus, 'sim/episode', QOS)
        self.pub_markers = self.create_publisher(MarkerArray, 'viz/markers', QOS)
        self.sub_path = self.create_subscription(Path, 'planning/trajectory', self.on_path, QOS)
        self.sub_cmd = self.create_subscription(AccelStamped, 'control/command',
                                                self.on_command, QOS)
        self.created = time.monotonic()
        self.wait_timer = self.create_timer(0.01, self.wait_for_graph)
        self.step_timer = None

    def reset_episode(self):
        """Start episode ``self.episode`` (episode 0 of seed ``seed + episode``)."""
        self.sim.reset([0], [self.seed + self.episode])
        st = self.sim.state
        self.path_end = (float(st.target_x_m[0]), float(st.target_y_m[0]))

    # -- start --------------------------------------------------------------------------

    def wait_for_graph(self):
        """Start the first tick once the graph is connected (or the deadline passed)."""
        # Every link of the tick must be up: the simulator's own topics (matched counts) and
        # the decision -> planner link (seen in the graph; its matching happens alongside).
        # Every node that reads the odometry reads the episode too, and all but the planner
        # the objects: a node that misses one of them misses the first tick (sent again
        # after tick_timeout_s).
        n = self.min_subscribers
        ready = (self.pub_odom.get_subscription_count() >= n
                 and self.pub_objects.get_subscription_count() >= (n - 1 if n >= 3 else n)
                 and self.pub_episode.get_subscription_count() >= n
                 and self.sub_cmd.get_publisher_count() >= 1
                 and self.sub_path.get_publisher_count() >= 1
                 and (self.min_subscribers < 3
                      or (self.count_publishers('decision/target') >= 1
                          and self.count_subscribers('decision/target') >= 1))
                 and (not self.start_file or os.path.exists(self.start_file)))
        late = time.monotonic() - self.created > self.start_timeout_s
        if not (ready or late):
            return
        if late and not ready:
            self.get_logger().warn('graph not connected before start_timeout_s; starting anyway')
        self.wait_timer.cancel()
        self.started = time.monotonic()
        self.started_unix = time.time()
        self.publish_tick()
        if self.clock_mode == 'lockstep':
            self.step_timer = self.create_timer(self.tick_timeout_s, self.on_tick_timeout)
        else:
            self.step_timer = self.create_timer(0.2 / self.realtime_factor, self.on_realtime_timer)

    # -- inputs -------------------------------------------------------------------------

    def on_path(self, msg):
        """Keep the path of a tick (lockstep) or the latest path (real time)."""
        # 1. Take the path of this tick and check that the ego can follow it from where it is.
        stamp = ns_of_stamp(msg.header.stamp)
        if not self.answers.is_current('planning/trajectory', stamp, self.current_stamp()):
            return
        try:
            path, end_x, end_y = path_of_msg(msg)
            self.check_path(path)
        except MessageError as exc:
            self.health.reject(exc)
            return
        # 2. Keep it; in lockstep it may complete the current tick.
        self.first_path_seen = True
        path = (path, (end_x, end_y))
        if self.answers.take('planning/trajectory', self.paths, stamp, path, same_path):
            self.latest_path = path
            self.try_advance()

    def check_path(self, path):
        """Raise MessageError for a path the ego cannot follow from where it is.

        The ego follows its path exactly, so a path must stay on the road (within half a lane
        of its edges) and pass within ``MAX_PATH_OFFSET_M`` of the ego laterally.
        """
        if path_leaves_road(path, self.scenario):
            raise MessageError('planning/trajectory: poses[].pose.position.y leave the road')
        if path_offset_m(path, self.sim.state.ego[0]) > MAX_PATH_OFFSET_M:
            raise MessageError('planning/trajectory: the path does not pass through the ego '
                               f'(more than {MAX_PATH_OFFSET_M} m away laterally)')

    def on_command(self, msg):
        """Keep the command of a tick (lockstep) or the latest command (real time)."""
        accel = msg.accel.linear.x
        if msg.header.frame_id != 'base_link' or not abs(accel) <= MAX_ACCEL_MPS2:
            self.health.reject('control/command: frame_id must be base_link and '
                               f'|accel.linear.x| <= {MAX_ACCEL_MPS2} m/s^2')
            return
        stamp = ns_of_stamp(msg.header.stamp)
        if (self.answers.is_current('control/command', stamp, self.current_stamp())
                and self.answers.take('control/command', self.commands, stamp, float(accel))):
            if stamp not in self.paths:
                self.answers.commands_first.add(stamp)
            self.latest_accel = float(accel)
            self.try_advance()

    # -- ticks --------------------------------------------------------------------------

    @property
    def stamp_ns(self):
        """Stamp of the current tick."""
        return self.tick * DT_NS

    def current_stamp(self):
        """Stamp of the tick that answers are for: the current one, None before the first."""
        return self.stamp_ns if self.started is not None else None

    def ask_again(self, stamp):
        """Forget the tick's command and publish the tick again: the nodes answer again."""
        self.cancel_grace()
        self.answers.forget_command(stamp)
        self.publish_tick()

    def try_advance(self, give_up_on_path=False):
        """Lockstep: advance once both the path and the command of this tick are in.

        Without a path within ``path_grace_s`` of the command, advance on the current path;
        but until the planner's first path of the run has come, send the tick again instead
        (at start-up an endpoint may not be matched yet, which is not an outage). A command
        that came before the tick's path is not applied with it: the tick is sent again
        and the controller's answer to it taken instead.
        """
        stamp = self.stamp_ns
        if (self.clock_mode != 'lockstep' or self.started is None or self.done or self.ending
                or stamp not in self.commands or self.holding_first_tick()):
            return                     # (before the first tick nothing is answered)
        if give_up_on_path and stamp not in self.paths and not self.first_path_seen:
            self.ask_again(stamp)      # made without a path; the planner joins the repeat
            return
        if stamp in self.paths and stamp in self.answers.commands_first:
            # The command came first: the controller may have made it without this path
            # (its wait ran out). Ask again; it answers on the path, or repeats its answer.
            self.health.values['ticks_asked_again'] += 1
            self.ask_again(stamp)
            return
        if stamp not in self.paths and not give_up_on_path:
            if self.grace_timer is None:
                self.grace_timer = self.create_timer(
                    self.path_grace_s, lambda: self.try_advance(give_up_on_path=True),
                    clock=RosClock(clock_type=ClockType.STEADY_TIME))
            return
        self.cancel_grace()
        self.tick_latency_s.append(time.perf_counter() - self.last_publish)
        if stamp not in self.paths:
            self.paths_missed += 1
            self.missed_steps.append(int(self.sim.state.step[0]))
            self.health.set(1, 'no path for a tick: the current path is kept')
        else:
            self.health.set(0, 'ok')
        self.advance(self.paths.pop(stamp, None), self.commands.pop(stamp))
        if self.step_timer is not None:
            self.step_timer.reset()

    def holding_first_tick(self):
        """Whether the run's first tick waits for the recorder's acknowledgement.

        Until every publisher has matched the recorder (which the simulator cannot see), a
        message may miss the bag; the tick is published again meanwhile and the nodes repeat
        their answers, which the recorder takes once and for all.
        """
        if (self.tick != 0 or not self.start_ack_file or os.path.exists(self.start_ack_file)
                or time.monotonic() - self.started > self.start_timeout_s):
            if self.ack_timer is not None:
                self.started = time.monotonic()   # the run's wall time counts from here on
            self.ack_timer = cancel_timer(self, self.ack_timer)
            return False
        if self.ack_timer is None:
            self.ack_timer = steady_timer(self, self.tick_timeout_s / 4, self.repeat_first_tick)
        return True

    def repeat_first_tick(self):
        """Publish the first tick again while the recorder is not complete; then go on."""
        if self.holding_first_tick():
            self.publish_tick()
        else:
            self.try_advance()

    def cancel_grace(self):
        """Stop waiting for a path."""
        if self.grace_timer is not None:
            self.grace_timer.cancel()
            self.destroy_timer(self.grace_timer)
            self.grace_timer = None

    def on_tick_timeout(self):
        """Lockstep: nothing came for the current tick; send it again."""
        if not (self.done or self.ending):
            self.get_logger().warn(f'tick {self.tick} not answered in {self.tick_timeout_s} s; '
                                   'repeating it', throttle_duration_sec=5.0)
            self.publish_tick()

    def on_realtime_timer(self):
        """Real time: advance with the latest path and command."""
        if not (self.done or self.ending):
            self.advance(self.latest_path, self.latest_accel)

    def advance(self, path, accel):
        """Apply the path and the command, step 0.2 s, publish the next tick.

        ``path`` is (QuinticPath, end point as received) or None to keep the current path.
        """
        self.answers.clear()                    # what came for the tick that ends now
        if path is not None:
            self.sim.set_paths([0], path[0])
            self.path_end = path[1]
        status = int(self.sim.step(accel)[0])
        self.health.ticks += 1
        self.health.values.update(episode=self.episode, paths_missed=self.paths_missed)
        self.speed_sum += float(self.sim.state.ego[0, EGO_VX])
        self.tick += 1
        if status == EpisodeStatus.RUNNING:
            self.publish_tick()
            return
        self.publish_tick(status)              # the tick that ends the episode
        self.finish_episode(status)

    def finish_episode(self, status):
        """Record the episode; start the next one or end the run."""
        result = episode_result(self.episode, self.seed + self.episode, STATUS_NAMES[status],
                                self.sim.state, self.speed_sum, self.missed_steps)
        self.results.append(result)
        self.get_logger().info(f"episode {self.episode}: {result['status']} after "
                               f"{result['steps']} steps")
        if self.frames:
            path = pathlib.Path(self.filmstrip_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            save_png(filmstrip(self.frames), path)
            self.frames = []
        self.episode += 1
        self.missed_steps = []
        self.speed_sum = 0.0
        self.latest_path = None
        self.latest_accel = 0.0
        if self.episodes and self.episode >= self.episodes:
            self.end_run()
            return
        self.reset_episode()
        self.tick += 1
        self.publish_tick()

    def publish_tick(self, status=EpisodeStatus.RUNNING):
        """Publish the current state with the current stamp."""
        stamp = self.stamp_ns
        world = self.sim.world()
        ego = world.ego[0]
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(stamp, 1_000_000_000)
        self.pub_clock.publish(clock)
        self.pub_odom.publish(odometry_msg(stamp, ego[EGO_X], ego[EGO_Y], ego[EGO_VX],
                                           ego[EGO_VY]))
        self.pub_objects.publish(cloud_msg(stamp, world.vehicles[0], world.present[0]))
        steps = int(world.step[0])
        values = {'episode': self.episode, 'seed': self.seed + self.episode,
                  'seed_episode': 0, 'step': steps, 'speed_mps': float(ego[EGO_VX]),
                  'path_end_x_m': self.path_end[0], 'path_end_y_m': self.path_end[1],
                  'mean_speed_mps': self.speed_sum / max(steps, 1), 'x_m': float(ego[EGO_X]),
                  'n_lanes': int(world.n_lanes[0]), 'goal_x_m': float(world.goal_x_m[0])}
        self.pub_episode.publish(episode_msg(stamp, self.scenario.name, values, status))
        if self.publish_markers:
            px, py = self.sim.path.sample(11)
            self.pub_markers.publish(self.markers.update(stamp, world, px[0], py[0]))
        framed = self.frame_ticks
        if (self.filmstrip_path and self.episode == 0 and steps % 20 == 0 or (
                self.frames and status != EpisodeStatus.RUNNING)) and stamp not in framed:
            framed.add(stamp)                  # a tick published again is drawn once
            frame = render_frame(world, self.scenario, self.sim.path, 0)
            self.frames.append(label(frame, f'episode 0, t = {steps * self.scenario.dt_s:.1f} s'
                                     f' ({STATUS_NAMES[status]})'))
        self.last_publish = time.perf_counter()

    def end_run(self):
        """Write the summary and let main() return."""
        self.ending = True
        self.cancel_grace()
        wall = time.monotonic() - (self.started or time.monotonic())
        summary = summarize(self.results, wall, self.tick * DT_NS / 1e9, self.tick_latency_s)
        summary.update(scenario=self.scenario.name, clock_mode=self.clock_mode,
                       seed=self.seed, started_unix_s=getattr(self, 'started_unix', 0.0),
                       ended_unix_s=time.time())
        if self.summary_path:
            path = pathlib.Path(self.summary_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(summary, indent=2) + '\n')
        self.get_logger().info(
            f"{summary['episodes']} episodes: {summary['completion_pct']:.0f} % completed, "
            f"{summary['collision_pct']:.0f} % collisions, real-time factor "
            f"{summary['realtime_factor']:.1f}")
        # Give the last tick's messages a moment to leave before the node goes away.
        if self.step_timer is not None:
            self.step_timer.cancel()
        self.create_timer(0.2, self._set_done)

    def _set_done(self):
        self.done = True


def main(args=None):
    """Entry point of ``highway_sim``."""
    raise SystemExit(main_of(HighwaySimNode, args))


if __name__ == '__main__':
    main()
