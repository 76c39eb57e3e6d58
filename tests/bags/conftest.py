"""Fixtures of the bag tests: per-test ROS domains, a synthetic graph run, process helpers."""

import math
import os
import pathlib
import shutil
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

HERE = pathlib.Path(__file__).resolve().parent
TICK_NS = 200_000_000


@pytest.fixture
def ros_env(bag_domain_id):
    """Environment for the test's ROS processes: its own domain, discovery on localhost."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(bag_domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


def console_script(name, module):
    """The installed console script ``name``, or ``python -m module`` where it is missing."""
    path = shutil.which(name, path=str(pathlib.Path(sys.executable).parent))
    return [path] if path else [sys.executable, '-m', module]


def wait_for(predicate, timeout_s, what):
    """Poll ``predicate`` until it is true; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')


def wait_line(proc, text, timeout_s):
    """Read the process's stdout until a line contains ``text``; fail after ``timeout_s``."""
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        if sel.select(timeout=0.1):
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            if text in line:
                return line
    raise AssertionError(f'no line with {text!r} within {timeout_s} s; got {seen!r}')


@pytest.fixture
def procs():
    """Started subprocesses; every one still running at the end is killed."""
    started = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)


# -- a synthetic graph run ------------------------------------------------------------------

STATUS_NAMES = {0: 'running', 1: 'completed', 2: 'collision', 3: 'off_road', 4: 'timeout'}
LEVELS = {0: 0, 1: 0, 2: 2, 3: 2, 4: 1}


def _header(msg, stamp, frame):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    msg.header.frame_id = frame


def tick_messages(stamp, world, path, status, scenario, episode, seed, seed_episode, speed_sum):
    """The simulator's messages of one tick (docs/interfaces.md): dict topic -> message."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import PointCloud2, PointField

    clock = Clock()
    clock.clock.sec, clock.clock.nanosec = divmod(stamp, 1_000_000_000)
    ego = world.ego[0]
    odom = Odometry()
    _header(odom, stamp, 'map')
    odom.child_frame_id = 'base_link'
    odom.pose.pose.position.x, odom.pose.pose.position.y = float(ego[0]), float(ego[1])
    yaw = math.atan2(ego[3], ego[2])
    odom.pose.pose.orientation.z, odom.pose.pose.orientation.w = math.sin(yaw / 2), \
        math.cos(yaw / 2)
    odom.twist.twist.linear.x = float(math.hypot(ego[2], ego[3]))
    present = np.flatnonzero(world.present[0])
    veh = world.vehicles[0, present]
    cloud = PointCloud2()
    _header(cloud, stamp, 'map')
    names = ('id', 'x', 'y', 'vx', 'vy', 'length', 'width', 'v_desired')
    cloud.fields = [PointField(name=n, offset=8 * i, datatype=PointField.FLOAT64, count=1)
                    for i, n in enumerate(names)]
    cloud.height, cloud.width = 1, len(present)
    cloud.is_bigendian, cloud.is_dense = False, True
    cloud.point_step, cloud.row_step = 64, 64 * len(present)
    points = np.column_stack([present.astype(float), veh[:, 0], veh[:, 1], veh[:, 2],
                              np.zeros(len(present)), veh[:, 4], veh[:, 5], veh[:, 3]])
    cloud.data = points.astype('<f8').tobytes()
    step = int(world.step[0])
    status_name = STATUS_NAMES[int(status)]
    diag = DiagnosticStatus(name='highway_sim/episode', hardware_id=scenario.name,
                            level=bytes([LEVELS[int(status)]]), message=status_name)
    values = {'stamp_ns': stamp, 'episode': episode, 'seed': seed, 'seed_episode': seed_episode,
              'step': step, 'status': status_name, 'speed_mps': float(ego[2]),
              'mean_speed_mps': speed_sum / max(step, 1), 'x_m': float(ego[0])}
    diag.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    traj = Path()
    _header(traj, stamp, 'map')
    xs = path.x0_m[0] + path.length_m[0] * np.linspace(0.0, 1.0, 21)
    ys = path.evaluate(xs[None, :])[0][0]
    for x, y in zip(xs, ys):
        pose = PoseStamped()
        _header(pose, stamp, 'map')
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.w = 1.0
        traj.poses.append(pose)
    return {'/clock': clock, '/ego/odometry': odom, '/traffic/objects': cloud,
            '/sim/episode': diag, '/planning/trajectory': traj}


TOPIC_TYPES = {'/clock': 'rosgraph_msgs/msg/Clock', '/ego/odometry': 'nav_msgs/msg/Odometry',
               '/traffic/objects': 'sensor_msgs/msg/PointCloud2',
               '/sim/episode': 'diagnostic_msgs/msg/DiagnosticStatus',
               '/planning/trajectory': 'nav_msgs/msg/Path'}


def simulate_run(bag_dir, scenario='oncoming', seed=11, episodes=2, replan_prob=0.3,
                 rng_seed=0, max_ticks=None, compression='zstd'):
    """Run the in-process simulator with random actions and write its ticks as a bag.

    Returns the per-episode reference figures computed from the simulator's own arrays
    (not from messages): status, steps, mean speed, minimum same-lane gap, maximum
    lateral acceleration as a finite difference of the ego's lateral velocity.
    """
    from rclpy.serialization import serialize_message

    from highway_bringup.rosbag import BagWriter
    from highway_gym.envs import HighwayCore

    core = HighwayCore(1, scenario)
    core.reset(seeds=[seed])
    params = core.scenario
    rng = np.random.default_rng(rng_seed)
    reference = []
    tick = 0
    log0 = 1_700_000_000_000_000_000
    with BagWriter(bag_dir, compression=compression) as writer:
        for name, type_name in TOPIC_TYPES.items():
            writer.add_topic(name, type_name)
        for k in range(episodes):
            status, speed_sum, gaps, lat, prev_vy = 0, 0.0, [], [], None
            while True:
                world = core.sim.world()
                stamp = tick * TICK_NS
                msgs = tick_messages(stamp, world, core.sim.path, status, params, k, seed,
                                     int(core.sim.episodes[0]), speed_sum)
                for i, (name, msg) in enumerate(msgs.items()):
                    writer.write(name, serialize_message(msg), log0 + stamp + i * 1000)
                ego = world.ego[0]
                lane = math.floor(ego[1] / params.lane_width_m)
                for j in np.flatnonzero(world.present[0]):
                    v = world.vehicles[0, j]
                    if math.floor(v[1] / params.lane_width_m) == lane:
                        gaps.append(abs(v[0] - ego[0]) - 0.5 * (v[4] + ego[6]))
                if prev_vy is not None:
                    lat.append(abs(ego[3] - prev_vy) / 0.2)
                prev_vy = ego[3]
                tick += 1
                if status != 0 or (max_ticks is not None and tick >= max_ticks):
                    break
                act = (rng.integers(0, core.codec.n_actions) if rng.random() < replan_prob
                       else core.codec.keep_action)
                _, _, _, info = core.step([act])
                status = int(info['status'][0])
                speed_sum += float(core.sim.state.ego[0, 2])
            reference.append({'episode': k, 'status': STATUS_NAMES[status],
                              'steps': int(core.sim.state.step[0]),
                              'avg_speed_mps': float(core.episode_stats([0])[2][0]),
                              'min_gap_m': min(gaps) if gaps else None,
                              'max_lateral_accel_mps2': max(lat) if lat else None,
                              'seed_episode': int(core.sim.episodes[0])})
            if max_ticks is not None and tick >= max_ticks:
                break
            core.reset([0])
    return reference


@pytest.fixture(scope='session')
def graph_bag(tmp_path_factory):
    """A synthetic two-episode oncoming run as a bag, and its reference figures."""
    bag = tmp_path_factory.mktemp('graph') / 'run'
    reference = simulate_run(bag)
    return bag, reference


@pytest.fixture(scope='session')
def kit():
    """The helpers above for the test modules (importlib mode: conftest is not importable)."""
    return SimpleNamespace(
        here=HERE, simulate_run=simulate_run, wait_for=wait_for, wait_line=wait_line,
        record=console_script('highway-record', 'highway_bringup.record'),
        replay=console_script('highway-replay', 'highway_bringup.replay'),
        bag=console_script('highway-bag', 'highway_bringup.bag_tools'))
