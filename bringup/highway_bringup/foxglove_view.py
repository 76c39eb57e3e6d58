"""Core of the ``foxglove_view`` node: the graph's state as Foxglove messages, served live.

The node (:mod:`highway_bringup.foxglove_view_node`) decodes the graph's messages with the
converters the nodes use (``highway_ros.conversions``, ``highway_ros.traffic``) and hands
plain values to a :class:`SceneState`; :func:`scene_update` turns that state into a
``foxglove.SceneUpdate`` (road, cars, ego, planned path, target point, a label) and
:class:`LiveServer` serves it over the Foxglove WebSocket protocol, together with the graph's
own messages forwarded as received (``cdr`` bytes with their ``ros2msg`` schemas, the schemas
of the project's bags, so one layout serves a live run and a bag). No ROS import here.

Channels (docs/visualisation.md):

- ``/scene``: ``foxglove.SceneUpdate`` (protobuf), one per scene period while the state changes;
- ``/tf``: ``foxglove.FrameTransforms`` (protobuf), ``map`` -> ``base_link`` (the ego), so that a
  3D panel can follow the ego;
- the topics of :data:`FORWARDED_TOPICS`, under their absolute names (``/ego/odometry`` ...),
  schema ``nav_msgs/msg/Odometry`` etc., encoding ``cdr``.
"""

import math
import threading

import foxglove
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (Color, CubePrimitive, FrameTransform, FrameTransforms,
                               LinePrimitive, LinePrimitiveLineType, Point3, Pose, Quaternion,
                               SceneEntity, SceneEntityDeletion, SceneEntityDeletionType,
                               SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector3)
from foxglove.websocket import ServerListener
import numpy as np

from highway_common.scenarios import SCENARIOS
from highway_common.topics import GRAPH_TOPICS
from highway_common.world import VEH_LENGTH, VEH_VX, VEH_WIDTH, VEH_X, VEH_Y

DEFAULT_PORT = 8765
"""Port of the WebSocket server (Foxglove's default connection ws://localhost:8765)."""

SCENE_TOPIC = '/scene'
TF_TOPIC = '/tf'
MAP_FRAME = 'map'
EGO_FRAME = 'base_link'

FORWARDED_TOPICS = {topic: type_name for topic, type_name in GRAPH_TOPICS.items()
                    if topic not in ('/clock', 'viz/markers')}
"""Graph topic -> type of the messages the view forwards as received (``viz/markers`` is not
forwarded: ``/scene`` draws the same, and both at once would draw every car twice)."""

MAX_VEHICLES = 256
"""Most vehicles (slots) a ``traffic/objects`` cloud may carry for the view."""

CAR_HEIGHT_M = 1.5
EGO_LENGTH_M = 5.0
EGO_WIDTH_M = 2.0
ROAD_BEHIND_M = 100.0
ROAD_AHEAD_M = 300.0
"""The road is drawn from this far behind the ego to this far ahead [m]."""

EGO_COLOUR = (0.1, 0.4, 0.9, 1.0)
CAR_COLOUR = (0.55, 0.55, 0.55, 1.0)
ONCOMING_COLOUR = (0.9, 0.2, 0.2, 1.0)
PATH_COLOUR = (0.1, 0.9, 0.2, 1.0)
TARGET_COLOUR = (1.0, 0.8, 0.1, 1.0)
ROAD_COLOUR = (1.0, 1.0, 1.0, 1.0)


def timestamp_of_ns(stamp_ns):
    """Return the foxglove Timestamp of a stamp in nanoseconds."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def _colour(rgba):
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a)


def _yaw_quaternion(yaw):
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))


def _box(x, y, yaw, length, width, rgba):
    pose = Pose(position=Vector3(x=float(x), y=float(y), z=0.5 * CAR_HEIGHT_M),
                orientation=_yaw_quaternion(yaw))
    return CubePrimitive(pose=pose, size=Vector3(x=max(float(length), 0.1),
                                                 y=max(float(width), 0.1), z=CAR_HEIGHT_M),
                         color=_colour(rgba))


class SceneState:
    """What the scene shows: the latest ego, traffic, path, target and episode of the graph.

    Every setter takes values already validated by the node (the converters raise
    ``MessageError`` on bad input, and nothing reaches the state then). ``version`` counts the
    changes, so that a caller publishes a scene only when something changed.
    """

    def __init__(self, scenario='oncoming'):
        self.set_scenario(scenario)
        self.stamp_ns = 0
        self.ego = None                 # (x, y, vx, vy) in map [m, m/s]
        self.vehicles = np.zeros((0, 6))
        self.present = np.zeros(0, dtype=bool)
        self.path_xy = None             # (n, 2) samples of the path being planned
        self.target_xy = None
        self.episode = {}
        self.accel_mps2 = None
        self.version = 0

    def set_scenario(self, name):
        """Take the road (lanes, lane width) of the scenario ``name``; ValueError if unknown."""
        if name not in SCENARIOS:
            raise ValueError(f'unknown scenario {name!r}; known: {sorted(SCENARIOS)}')
        self.scenario = SCENARIOS[name]

    def _touch(self, stamp_ns):
        self.stamp_ns = max(self.stamp_ns, int(stamp_ns))
        self.version += 1

    def set_ego(self, stamp_ns, x, y, vx, vy):
        self.ego = (float(x), float(y), float(vx), float(vy))
        self._touch(stamp_ns)

    def set_traffic(self, stamp_ns, vehicles, present):
        self.vehicles, self.present = np.asarray(vehicles), np.asarray(present, dtype=bool)
        self._touch(stamp_ns)

    def set_path(self, stamp_ns, xy):
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 2:
            raise ValueError(f'path samples must be (n >= 2, 2), got shape {xy.shape}')
        self.path_xy = xy
        self._touch(stamp_ns)

    def set_target(self, stamp_ns, x, y):
        self.target_xy = (float(x), float(y))
        self._touch(stamp_ns)

    def set_episode(self, values, scenario=None):
        """Take the values of a ``sim/episode`` message (``episode_of_msg``) and its scenario."""
        if scenario and scenario != self.scenario.name and scenario in SCENARIOS:
            self.set_scenario(scenario)
        self.episode = dict(values)
        self._touch(values.get('stamp_ns', self.stamp_ns))

    def set_command(self, stamp_ns, accel_mps2):
        self.accel_mps2 = float(accel_mps2)
        self._touch(stamp_ns)


def road_entity(state, stamp):
    """The lane lines (edges and lane boundaries) around the ego, as one LINE_LIST entity."""
    x_ego = state.ego[0] if state.ego is not None else 0.0
    x0, x1 = x_ego - ROAD_BEHIND_M, x_ego + ROAD_AHEAD_M
    points = []
    for lane in range(state.scenario.max_lanes + 1):
        y = lane * state.scenario.lane_width_m
        points += [Point3(x=x0, y=y, z=0.0), Point3(x=x1, y=y, z=0.0)]
    line = LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=0.15, points=points,
                         color=_colour(ROAD_COLOUR))
    return SceneEntity(timestamp=stamp, frame_id=MAP_FRAME, id='road', lines=[line])


def scene_update(state):
    """Return the ``foxglove.SceneUpdate`` of ``state``: every entity, after deleting all.

    Entities (frame ``map``): ``road`` (lane lines), ``ego`` (blue box, with a label of
    speed, commanded acceleration and episode status), ``vehicle/<slot>`` (grey boxes, red for
    oncoming cars), ``path`` (the planned path, green) and ``target`` (the decision's target
    point). What the state does not have yet is left out.
    """
    stamp = timestamp_of_ns(state.stamp_ns)
    entities = [road_entity(state, stamp)]
    if state.ego is not None:
        x, y, vx, vy = state.ego
        yaw = math.atan2(vy, vx) if (vx or vy) else 0.0
        ep = state.episode
        label = f'{math.hypot(vx, vy) * 3.6:.0f} km/h'
        if state.accel_mps2 is not None:
            label += f', {state.accel_mps2:+.1f} m/s²'
        if ep:
            label += f"\nepisode {ep.get('episode', '?')} step {ep.get('step', '?')}: " \
                     f"{ep.get('status_name', ep.get('status', '?'))}"
        text = TextPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=CAR_HEIGHT_M + 2.0),
                                       orientation=_yaw_quaternion(0.0)),
                             billboard=True, font_size=14.0, scale_invariant=True,
                             color=_colour(ROAD_COLOUR), text=label)
        entities.append(SceneEntity(
            timestamp=stamp, frame_id=MAP_FRAME, id='ego',
            cubes=[_box(x, y, yaw, EGO_LENGTH_M, EGO_WIDTH_M, EGO_COLOUR)], texts=[text]))
    for slot in np.flatnonzero(state.present):
        v = state.vehicles[slot]
        oncoming = v[VEH_VX] < 0
        entities.append(SceneEntity(
            timestamp=stamp, frame_id=MAP_FRAME, id=f'vehicle/{int(slot)}',
            cubes=[_box(v[VEH_X], v[VEH_Y], math.pi if oncoming else 0.0, v[VEH_LENGTH],
                        v[VEH_WIDTH], ONCOMING_COLOUR if oncoming else CAR_COLOUR)]))
    if state.path_xy is not None:
        points = [Point3(x=float(px), y=float(py), z=0.05) for px, py in state.path_xy]
        entities.append(SceneEntity(timestamp=stamp, frame_id=MAP_FRAME, id='path', lines=[
            LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.3, points=points,
                          color=_colour(PATH_COLOUR))]))
    if state.target_xy is not None:
        tx, ty = state.target_xy
        entities.append(SceneEntity(timestamp=stamp, frame_id=MAP_FRAME, id='target', spheres=[
            SpherePrimitive(pose=Pose(position=Vector3(x=tx, y=ty, z=0.5),
                                      orientation=_yaw_quaternion(0.0)),
                            size=Vector3(x=1.0, y=1.0, z=1.0), color=_colour(TARGET_COLOUR))]))
    deletion = SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.All)
    return SceneUpdate(deletions=[deletion], entities=entities)


def ego_transform(state):
    """``foxglove.FrameTransforms`` with ``map`` -> ``base_link`` of the ego (None: no ego)."""
    if state.ego is None:
        return None
    x, y, vx, vy = state.ego
    yaw = math.atan2(vy, vx) if (vx or vy) else 0.0
    tf = FrameTransform(timestamp=timestamp_of_ns(state.stamp_ns), parent_frame_id=MAP_FRAME,
                        child_frame_id=EGO_FRAME, translation=Vector3(x=x, y=y, z=0.0),
                        rotation=_yaw_quaternion(yaw))
    return FrameTransforms(transforms=[tf])


def foxglove_topic(topic):
    """The absolute name a graph topic has on the server (and in the bags): ``/ego/odometry``."""
    return topic if topic.startswith('/') else '/' + topic


class SubscribeWatch(ServerListener):
    """Notes (``subscribed``, a ``threading.Event``) when a client first subscribes to a channel.

    The SDK calls it from its own thread.
    """

    def __init__(self):
        self.subscribed = threading.Event()

    def on_subscribe(self, client, channel):
        self.subscribed.set()


class LiveServer:
    """The Foxglove WebSocket server of the view: the scene, the ego frame, forwarded topics.

    ``schemas``: type name -> ``ros2msg`` schema text of each forwarded type (default: the
    text the project's bags carry, ``highway_bringup.rosbag.msgdefs``). ``watch``: the
    :class:`SubscribeWatch` of the server (``watch.subscribed`` is set once a client has
    subscribed to a channel). A port that cannot be bound raises ValueError naming it.
    """

    def __init__(self, host='127.0.0.1', port=DEFAULT_PORT, schemas=None, name='highway_dqn'):
        if not 0 <= int(port) <= 65535:
            raise ValueError(f'port must be 0..65535, got {port}')
        if schemas is None:
            from highway_bringup.rosbag.msgdefs import message_definition
            schemas = {t: message_definition(t) for t in FORWARDED_TOPICS.values()}
        self.context = foxglove.Context()
        self.scene = SceneUpdateChannel(SCENE_TOPIC, context=self.context)
        self.tf = FrameTransformsChannel(TF_TOPIC, context=self.context)
        self.forwarded = {}
        for topic, type_name in FORWARDED_TOPICS.items():
            schema = foxglove.Schema(name=type_name, encoding='ros2msg',
                                     data=schemas[type_name].encode())
            self.forwarded[topic] = foxglove.Channel(foxglove_topic(topic), schema=schema,
                                                     message_encoding='cdr',
                                                     context=self.context)
        self.watch = SubscribeWatch()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=int(port),
                                                context=self.context,
                                                server_listener=self.watch)
        except Exception as exc:   # the SDK raises its own error types (port in use ...)
            raise ValueError(f'cannot serve Foxglove WebSocket on {host}:{port}: {exc}') from None
        self.port = self.server.port
        self.published_scenes = 0

    def forward(self, topic, data, log_time_ns=None):
        """Send the CDR bytes of one message of a graph topic as received."""
        self.forwarded[topic].log(bytes(data), log_time=log_time_ns)

    def publish_scene(self, state, log_time_ns=None):
        """Send the scene of ``state`` (and the ego's frame)."""
        self.scene.log(scene_update(state), log_time=log_time_ns)
        tf = ego_transform(state)
        if tf is not None:
            self.tf.log(tf, log_time=log_time_ns)
        self.published_scenes += 1

    def stop(self):
        """Stop the server (clients are disconnected)."""
        self.server.stop()
