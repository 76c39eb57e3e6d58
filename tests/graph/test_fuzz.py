"""Property-based fuzzing of every node's message handling (hypothesis).

The real node classes run in this process (rclpy initialised, not spinning); their callbacks
get malformed and extreme messages. Nothing may escape a callback, and nothing non-finite may
be published. Messages that make sense must still be answered (checked in test_nodes.py).
"""

import math
import os
import struct

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, PointStamped, PoseStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry, Path
import pytest
from sensor_msgs.msg import PointCloud2, PointField

from highway_ros.stamps import stamp_of_ns

PLAUSIBLE = st.one_of(st.floats(-50.0, 400.0), st.sampled_from([0.0, 1.75, 5.25, 30.0]))
FLOATS = st.one_of(PLAUSIBLE, PLAUSIBLE, PLAUSIBLE,
                   st.floats(allow_nan=True, allow_infinity=True))
FRAMES = st.sampled_from(['map'] * 8 + ['base_link', 'odom', ''])
STAMPS = st.one_of(st.integers(0, 3).map(lambda k: k * 200_000_000),
                   st.integers(0, 3).map(lambda k: k * 200_000_000),
                   st.integers(0, 2**40))
SETTINGS = settings(max_examples=120, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


def odometries():
    def build(stamp, frame, child, x, y, qz, qw, vx, vy):
        m = Odometry()
        m.header.stamp, m.header.frame_id, m.child_frame_id = stamp_of_ns(stamp), frame, child
        m.pose.pose.position.x, m.pose.pose.position.y = x, y
        m.pose.pose.orientation.z, m.pose.pose.orientation.w = qz, qw
        m.twist.twist.linear.x, m.twist.twist.linear.y = vx, vy
        return m
    return st.builds(build, STAMPS, FRAMES, st.sampled_from(['base_link'] * 8 + ['ego', '']),
                     FLOATS, FLOATS, st.one_of(st.just(0.0), st.just(0.0), FLOATS),
                     st.one_of(st.just(1.0), st.just(1.0), FLOATS), FLOATS, FLOATS)


FIELD_NAMES = ['id', 'x', 'y', 'vx', 'vy', 'length', 'width', 'v_desired']


def clouds():
    def build(stamp, frame, n, names, datatype, values, extra, bigendian):
        m = PointCloud2()
        m.header.stamp, m.header.frame_id = stamp_of_ns(stamp), frame
        m.height, m.width = 1, n
        m.fields = [PointField(name=name, offset=8 * k, datatype=datatype, count=1)
                    for k, name in enumerate(names)]
        m.point_step = 8 * len(names)
        m.row_step = m.point_step * n
        data = b''.join(struct.pack('<d', v) for v in values[:n * len(names)])
        m.data = data + extra
        m.is_bigendian = bigendian
        return m
    names = st.one_of(st.just(FIELD_NAMES), st.just(FIELD_NAMES),
                      st.lists(st.sampled_from(FIELD_NAMES), max_size=9))
    return st.builds(build, STAMPS, FRAMES, st.integers(0, 4), names,
                     st.sampled_from([PointField.FLOAT64] * 5 + [PointField.INT32]),
                     st.lists(st.one_of(FLOATS, st.integers(0, 3).map(float)), min_size=0,
                              max_size=40),
                     st.one_of(st.just(b''), st.just(b''), st.binary(max_size=16)),
                     st.sampled_from([False] * 5 + [True]))


def paths():
    def build(stamp, frame, points):
        m = Path()
        m.header.stamp, m.header.frame_id = stamp_of_ns(stamp), frame
        poses = []
        for x, y in points:
            p = PoseStamped()
            p.pose.position.x, p.pose.position.y = x, y
            poses.append(p)
        m.poses = poses
        return m
    increasing = st.lists(st.floats(0.5, 20.0), min_size=6, max_size=21).map(
        lambda steps: [sum(steps[:k + 1]) for k in range(len(steps))])
    points = st.one_of(
        st.lists(st.tuples(FLOATS, FLOATS), max_size=25),
        st.tuples(increasing, st.lists(FLOATS, min_size=21, max_size=21)).map(
            lambda xy: list(zip(xy[0], xy[1]))))
    return st.builds(build, STAMPS, FRAMES, points)


def episodes():
    def build(name, stamp, step, status, end_x, end_y, garbage):
        values = {'stamp_ns': stamp, 'episode': 0, 'step': step, 'status': status,
                  'path_end_x_m': end_x, 'path_end_y_m': end_y, **garbage}
        return DiagnosticStatus(name=name, values=[KeyValue(key=k, value=str(v))
                                                   for k, v in values.items()])
    return st.builds(build, st.sampled_from(['highway_sim/episode'] * 5 + ['other']),
                     st.one_of(STAMPS, STAMPS, st.text(max_size=5)),
                     st.one_of(st.integers(-3, 400), st.integers(0, 3), st.text(max_size=3)),
                     st.sampled_from(['running'] * 5 + ['collision', 'nonsense']),
                     FLOATS, FLOATS,
                     st.one_of(st.just({}), st.just({}), st.dictionaries(
                         st.sampled_from(['stamp_ns', 'step', 'path_end_x_m']),
                         st.text(max_size=4), max_size=2)))


def targets():
    def build(stamp, frame, x, y):
        m = PointStamped()
        m.header.stamp, m.header.frame_id = stamp_of_ns(stamp), frame
        m.point.x, m.point.y = x, y
        return m
    return st.builds(build, STAMPS, FRAMES, FLOATS, FLOATS)


@pytest.fixture(scope='module')
def nodes_in_process():
    """The four node classes in this process, their publishers recording what they send."""
    import rclpy

    from controller_node.longitudinal_controller_node import LongitudinalControllerNode
    from decision_node.dqn_policy_node import DqnPolicyNode
    from planner_node.trajectory_planner_node import TrajectoryPlannerNode
    from sim_node.highway_sim_node import HighwaySimNode
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=230)
    import rclpy.node
    original = rclpy.node.Node.__init__

    def init(self, name, **kwargs):
        original(self, name, context=context, **kwargs)
    rclpy.node.Node.__init__ = init
    try:
        made = {'planner': TrajectoryPlannerNode(), 'controller': LongitudinalControllerNode(),
                'decision': DqnPolicyNode(), 'sim': HighwaySimNode()}
    finally:
        rclpy.node.Node.__init__ = original
    made['sim'].episodes = 0                   # run episodes until the module ends
    made['sim'].start_timeout_s = 0.0          # start ticking without a graph
    made['sim'].wait_for_graph()
    sent = []
    for node in made.values():
        for pub in node.publishers:
            pub.publish = sent.append
    yield made, sent
    for node in made.values():
        node.destroy_node()
    rclpy.shutdown(context=context)


def valid_tick(kinds):
    """Strategy: the messages of one well-formed tick (stamp 0..3) for the given kinds."""
    from highway_common.path import QuinticPath
    from highway_common.scenarios import get_scenario
    from highway_common.world import EpisodeStatus
    from highway_ros.conversions import odometry_msg, path_msg, target_msg
    from highway_ros.traffic import cloud_msg, episode_msg
    from sim_node.simulator import HighwaySim
    sim = HighwaySim(get_scenario('oncoming'), 1)

    def build(k, seed, step, y, v, tx):
        stamp = k * 200_000_000
        sim.reset([0], [seed])
        st_ = sim.state
        made = {'odometry': odometry_msg(stamp, 0.0, y, v, 0.0),
                'objects': cloud_msg(stamp, st_.vehicles[0], st_.present[0]),
                'episode': episode_msg(stamp, 'oncoming', {
                    'episode': 0, 'step': step, 'path_end_x_m': 1.0, 'path_end_y_m': y},
                    EpisodeStatus.RUNNING),
                'target': target_msg(stamp, tx, 5.25),
                'path': path_msg(stamp, QuinticPath.straight(0.0, y))}
        return [(kind, made[kind]) for kind in kinds]
    return st.builds(build, st.integers(0, 3), st.integers(0, 1000), st.integers(0, 5),
                     st.floats(0.5, 6.5), st.floats(0.0, 40.0), st.floats(-10.0, 300.0))


def fuzz_lists(**strategies):
    """Random (kind, message) pairs of the given kinds with a well-formed tick of those kinds
    mixed in, in any order."""
    random_messages = st.one_of(*(st.tuples(st.just(kind), strategy)
                                  for kind, strategy in strategies.items()))
    return st.tuples(st.lists(random_messages, max_size=6),
                     valid_tick(tuple(strategies))).flatmap(
        lambda parts: st.permutations(parts[0] + parts[1]))


def fresh(node):
    """Forget what earlier examples left in a node (stamps, pending ticks)."""
    for name in ('last_stamp',):
        if hasattr(node, name):
            setattr(node, name, -1)
    if hasattr(node, 'sync'):
        node.sync.clear()
    if hasattr(node, 'paths') and isinstance(node.paths, dict):
        node.paths.clear()


def feed(node, msgs):
    """Hand ``(kind, message)`` pairs to a fresh node's callbacks, as its subscriptions do."""
    fresh(node)
    for kind, msg in msgs:
        if kind == 'episode':
            node.on_episode(msg)
        elif kind == 'path' and hasattr(node, 'on_path'):
            node.on_path(msg)
        else:
            node.on_msg(kind, msg, msg.header.stamp)


COUNTS = {}
"""Messages published per type over the whole module: the fuzzing must reach the cores."""


def assert_finite(sent):
    for msg in sent:
        COUNTS[type(msg).__name__] = COUNTS.get(type(msg).__name__, 0) + 1
    for msg in sent:
        if isinstance(msg, AccelStamped):
            assert math.isfinite(msg.accel.linear.x), msg
        elif isinstance(msg, PointStamped):
            assert math.isfinite(msg.point.x) and math.isfinite(msg.point.y), msg
        elif isinstance(msg, Path):
            for p in msg.poses:
                assert math.isfinite(p.pose.position.x) and math.isfinite(p.pose.position.y)
        elif isinstance(msg, Odometry):
            assert all(math.isfinite(v) for v in (msg.pose.pose.position.x,
                                                   msg.pose.pose.position.y,
                                                   msg.twist.twist.linear.x))
    sent.clear()


@SETTINGS
@given(fuzz_lists(target=targets(), odometry=odometries(), episode=episodes()))
def test_planner_survives_any_messages(nodes_in_process, msgs):
    made, sent = nodes_in_process
    feed(made['planner'], msgs)
    assert_finite(sent)


@SETTINGS
@given(fuzz_lists(odometry=odometries(), objects=clouds(), episode=episodes(), path=paths()))
def test_controller_survives_any_messages(nodes_in_process, msgs):
    made, sent = nodes_in_process
    node = made['controller']
    feed(node, msgs)
    node.complete()                 # as if the wait for the path had timed out
    assert_finite(sent)


@SETTINGS
@given(fuzz_lists(odometry=odometries(), objects=clouds(), episode=episodes()))
def test_decision_survives_any_messages(nodes_in_process, msgs):
    made, sent = nodes_in_process
    node = made['decision']
    feed(node, msgs)
    node.resume()                   # as if the wait for the path had timed out (shield)
    assert_finite(sent)


@SETTINGS
@given(st.lists(st.one_of(st.tuples(st.just('path'), paths()),
                          st.tuples(st.just('command'), st.builds(
                              lambda stamp, frame, a: _accel(stamp, frame, a),
                              STAMPS, FRAMES, FLOATS))), min_size=1, max_size=8))
def test_simulator_survives_any_messages(nodes_in_process, msgs):
    from highway_common.path import QuinticPath
    from highway_ros.conversions import path_msg
    made, sent = nodes_in_process
    node = made['sim']
    for kind, msg in msgs:
        (node.on_path if kind == 'path' else node.on_command)(msg)
        node.try_advance(give_up_on_path=True)
    # Then a well-formed tick: it must be taken, whatever came before.
    x, y = node.sim.state.ego[0, 0], node.sim.state.ego[0, 1]
    tick = node.tick
    node.on_path(path_msg(node.stamp_ns, QuinticPath.straight(x, y)))
    node.on_command(_accel(node.stamp_ns, 'base_link', 0.5))
    assert node.tick > tick
    assert_finite(sent)


def _accel(stamp, frame, a):
    m = AccelStamped()
    m.header.stamp, m.header.frame_id = stamp_of_ns(stamp), frame
    m.accel.linear.x = a
    return m


def test_the_fuzzing_reached_every_core():
    """Runs last: enough messages made sense to be answered by every node."""
    for kind in ('Path', 'AccelStamped', 'PointStamped', 'Odometry'):
        assert COUNTS.get(kind, 0) >= 10, COUNTS
