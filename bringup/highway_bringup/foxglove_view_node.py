"""Node ``foxglove_view``: serves the running graph over the Foxglove WebSocket protocol.

Subscribes raw (CDR bytes) to the graph's topics (``highway_bringup.foxglove_view``'s
``FORWARDED_TOPICS``), forwards every message as received, and decodes odometry, traffic,
path, target, command and episode with the nodes' own converters into the scene, which it
sends as ``foxglove.SceneUpdate`` on ``/scene`` (with ``map`` -> ``base_link`` on ``/tf``)
at most ``scene_rate_hz`` times a second (steady clock), whenever something changed. A
message that does not deserialize or fails validation is counted as ``rejected`` on
``/diagnostics`` and logged (throttled); it is still forwarded, since the raw view is for
looking at exactly such messages. Parameters: ``host`` (default 127.0.0.1), ``port`` (8765;
0 picks a free one, logged), ``scene_rate_hz`` (30), ``scenario`` (the road drawn before the
first ``sim/episode`` names one; default oncoming), ``wait_for_client_s`` (0: join the graph at
once; > 0: join it, that is subscribe to the graph's topics, only once a Foxglove client has
subscribed to a channel or this many seconds have passed, so that a simulator that waits for
the view's subscription holds its first tick until someone is watching).

Run: ``highway-run --foxglove [PORT]``, ``python -m highway_bringup.foxglove_view_node
--ros-args -p port:=8765`` or ``ros2 run highway_bringup foxglove_view``; see
docs/visualisation.md.
"""

import math
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from highway_bringup.foxglove_view import (DEFAULT_PORT, FORWARDED_TOPICS, MAX_VEHICLES,
                                           LiveServer, SceneState)
from highway_bringup.ros_tool import message_class
from highway_ros.conversions import MessageError, ego_of_odometry, path_of_msg, target_of_msg
from highway_ros.health import Health
from highway_ros.qos import QOS
from highway_ros.runtime import main_of
from highway_ros.traffic import episode_of_msg, vehicles_of_cloud


def stamp_ns_of(header):
    """Nanoseconds of a message header's stamp."""
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


class FoxgloveView(Node):
    """The graph's topics and its scene on a Foxglove WebSocket server."""

    def __init__(self):
        super().__init__('foxglove_view')
        host = self.declare_parameter('host', '127.0.0.1').value
        port = self.declare_parameter('port', DEFAULT_PORT).value
        rate = self.declare_parameter('scene_rate_hz', 30.0).value
        scenario = self.declare_parameter('scenario', 'oncoming').value
        wait_s = self.declare_parameter('wait_for_client_s', 0.0).value
        if not rate > 0:
            raise ValueError(f'scene_rate_hz must be > 0, got {rate}')
        if not (math.isfinite(wait_s) and wait_s >= 0):
            raise ValueError(f'wait_for_client_s must be a finite number >= 0, got {wait_s}')
        self.state = SceneState(scenario)
        self.health = Health(self)
        self.server = LiveServer(host=host, port=port)
        self.decoders = {'ego/odometry': self.on_odometry, 'traffic/objects': self.on_traffic,
                         'planning/trajectory': self.on_path, 'decision/target': self.on_target,
                         'control/command': self.on_command, 'sim/episode': self.on_episode}
        self.classes = {t: message_class(n) for t, n in FORWARDED_TOPICS.items()}
        self.subs = []
        self.sent_version = -1
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / rate, self.publish_scene, clock=steady)
        self.get_logger().info(f'Foxglove WebSocket on ws://{host}:{self.server.port} '
                               '(open it in Foxglove: Open connection > Foxglove WebSocket)')
        if wait_s > 0:
            self.get_logger().info(f'waiting up to {wait_s:g} s for a Foxglove client to '
                                   'subscribe before joining the graph')
            self.wait_deadline = time.monotonic() + wait_s
            self.wait_timer = self.create_timer(0.05, self.join_when_watched, clock=steady)
        else:
            self.join_graph()

    def join_graph(self):
        """Subscribe (raw) to every forwarded topic of the graph."""
        self.subs = [self.create_subscription(self.classes[topic], topic,
                                              lambda data, t=topic: self.on_raw(t, data),
                                              QOS, raw=True)
                     for topic in FORWARDED_TOPICS]

    def join_when_watched(self):
        """Join the graph once a client has subscribed, or when the wait is over."""
        watched = self.server.watch.subscribed.is_set()
        if not watched and time.monotonic() < self.wait_deadline:
            return
        self.wait_timer.cancel()
        self.destroy_timer(self.wait_timer)
        if watched:
            self.get_logger().info('a Foxglove client subscribed; joining the graph')
        else:
            self.get_logger().warn('no Foxglove client subscribed within wait_for_client_s; '
                                   'joining the graph anyway')
        self.join_graph()

    def on_raw(self, topic, data):
        """Forward one message; decode it into the scene if the scene uses its topic."""
        self.server.forward(topic, data, time.time_ns())
        decode = self.decoders.get(topic)
        if decode is None:
            return
        try:
            msg = deserialize_message(data, self.classes[topic])
        except Exception as exc:      # rclpy raises several types for bytes that are not CDR
            self.health.reject(f'{topic}: does not deserialize ({type(exc).__name__})')
            return
        try:
            decode(msg)
        except (MessageError, ValueError) as exc:
            self.health.reject(str(exc))
            return
        self.health.ticks += topic == 'ego/odometry'

    def on_odometry(self, msg):
        x, y, vx, vy = ego_of_odometry(msg)
        self.state.set_ego(stamp_ns_of(msg.header), x, y, vx, vy)

    def on_traffic(self, msg):
        vehicles, present = vehicles_of_cloud(msg, MAX_VEHICLES)
        self.state.set_traffic(stamp_ns_of(msg.header), vehicles, present)

    def on_path(self, msg):
        path, _, _ = path_of_msg(msg)            # validates (frame, x increasing, fit)
        x, y = path.sample(41)
        self.state.set_path(stamp_ns_of(msg.header), list(zip(x[0], y[0])))

    def on_target(self, msg):
        x, y = target_of_msg(msg)
        self.state.set_target(stamp_ns_of(msg.header), x, y)

    def on_command(self, msg):
        if msg.header.frame_id != 'base_link':
            raise MessageError(f'control/command: header.frame_id is {msg.header.frame_id!r}, '
                               "expected 'base_link'")
        if not math.isfinite(msg.accel.linear.x):
            raise MessageError('control/command: accel.linear.x is not finite')
        self.state.set_command(stamp_ns_of(msg.header), msg.accel.linear.x)

    def on_episode(self, msg):
        values = episode_of_msg(msg)
        values['status_name'] = msg.message
        self.state.set_episode(values, msg.hardware_id)

    def publish_scene(self):
        """Send the scene if it changed since the last one."""
        if self.state.version != self.sent_version:
            self.sent_version = self.state.version
            self.server.publish_scene(self.state, time.time_ns())

    def destroy_node(self):
        self.server.stop()
        super().destroy_node()


def main(args=None):
    """Entry point of ``foxglove_view``."""
    return main_of(FoxgloveView, args)


if __name__ == '__main__':
    raise SystemExit(main())
