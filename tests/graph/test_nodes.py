"""Each node alone over real DDS, in its own process, against a scripted peer (this test)."""

import signal
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import AccelStamped, PointStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2

from controller_node.longitudinal import LongitudinalController
from decision_node.evaluation import observation_params_of
from decision_node.registry import load_policy
from highway_common.path import QuinticPath, eval_quintic
from highway_common.scenarios import get_scenario
from highway_common.world import (EGO_VX, EGO_X, EGO_Y, VEH_LENGTH, VEH_VDES, VEH_VX, VEH_WIDTH,
                                  VEH_X, VEH_Y, EpisodeStatus)
from highway_gym.actions import ActionCodec
from highway_gym.observations import observe
from highway_ros.conversions import (ego_of_odometry, odometry_msg, path_msg, path_of_msg,
                                     target_msg)
from highway_ros.stamps import ns_of_stamp
from highway_ros.traffic import cloud_msg, episode_msg, vehicles_of_cloud, world_of
from planner_node.quintic import PlannerParams, plan_batch
from sim_node.simulator import HighwaySim

DT = 200_000_000
SCENARIO = get_scenario('oncoming')


def episode(stamp, step, status=EpisodeStatus.RUNNING, path_end=(0.0, 0.0)):
    return episode_msg(stamp, 'oncoming', {'episode': 0, 'seed': 1, 'seed_episode': 0,
                                           'step': step, 'path_end_x_m': path_end[0],
                                           'path_end_y_m': path_end[1]}, status)


def connect(peer, pubs, subs, procs):
    peer.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs)
                  and all(s.get_publisher_count() >= 1 for s in subs),
                  what='the node to connect', procs=procs)


def start_controller(peer, nodes, *args):
    """The controller node (``args``: its extra arguments), connected to the peer.

    Returns the process and the peer's publishers of odometry, objects, path and episode;
    the peer collects ``control/command``.
    """
    proc = nodes.start('controller_node.longitudinal_controller_node', *args)
    pubs = [peer.publisher(Odometry, 'ego/odometry'),
            peer.publisher(PointCloud2, 'traffic/objects'),
            peer.publisher(Path, 'planning/trajectory'),
            peer.publisher(DiagnosticStatus, 'sim/episode')]
    subs = [peer.subscribe(AccelStamped, 'control/command')]
    connect(peer, pubs, subs, [proc])
    return proc, pubs


def test_planner_answers_a_target_with_a_path_meeting_its_boundary_conditions(peer, nodes):
    proc = nodes.start('planner_node.trajectory_planner_node')
    pubs = [peer.publisher(PointStamped, 'decision/target'),
            peer.publisher(Odometry, 'ego/odometry'),
            peer.publisher(DiagnosticStatus, 'sim/episode')]
    subs = [peer.subscribe(Path, 'planning/trajectory')]
    connect(peer, pubs, subs, [proc])
    target, odom, ep = pubs
    v = 30.0

    def tick(k, x, y, tx, ty):
        stamp = k * DT
        odom.publish(odometry_msg(stamp, x, y, v, 0.0))
        ep.publish(episode(stamp, k))
        target.publish(target_msg(stamp, tx, ty))
        peer.wait_for(lambda: any(ns_of_stamp(m.header.stamp) == stamp
                                  for m in peer.messages('planning/trajectory')),
                      what=f'the path of tick {k}', procs=[proc])
        return [m for m in peer.messages('planning/trajectory')
                if ns_of_stamp(m.header.stamp) == stamp][-1]

    # A lane change to the left lane, 3 s ahead, from a straight path.
    msg = tick(0, 0.0, 1.75, 3 * v, 5.25)
    path, end_x, end_y = path_of_msg(msg)
    assert end_x == 3 * v and end_y == pytest.approx(5.25, abs=1e-9)
    assert msg.poses[0].pose.position.x == 0.0 and msg.poses[0].pose.position.y == 1.75
    p = (path.x0_m[0], path.length_m[0], path.y0_m[0], path.coeffs[0])
    y0, dy0, ddy0 = eval_quintic(0.0, *p)
    y1, dy1, _ = eval_quintic(3 * v, *p)
    assert y0 == pytest.approx(1.75, abs=1e-9) and dy0 == pytest.approx(0.0, abs=1e-9)
    assert ddy0 == pytest.approx(0.0, abs=1e-9)
    assert y1 == pytest.approx(5.25, abs=1e-9) and dy1 == pytest.approx(0.0, abs=1e-9)
    expected, ok = plan_batch(0.0, 1.75, 0.0, 0.0, 3 * v, 5.25, v, params=PlannerParams())
    assert ok[0]
    np.testing.assert_allclose(path.coeffs, expected.coeffs, atol=1e-6)
    # The keep action (the current end point) keeps the path although the ego moved on.
    kept, _, _ = path_of_msg(tick(1, 6.0, 1.76, end_x, end_y))
    assert kept.x0_m[0] == 0.0
    np.testing.assert_allclose(kept.coeffs, path.coeffs, atol=1e-12)
    # An infeasible target (a lane change 2 m ahead) is rejected: the path is republished.
    rejected, _, _ = path_of_msg(tick(2, 12.0, 1.8, 14.0, 5.25))
    assert rejected.x0_m[0] == 0.0


def test_controller_brakes_behind_a_slow_car_and_matches_the_core(peer, nodes):
    proc, (odom, objects, path, episodes) = start_controller(peer, nodes)
    vehicles = np.zeros((SCENARIO.n_vehicles, 6))
    present = np.zeros(SCENARIO.n_vehicles, dtype=bool)
    vehicles[0, [VEH_X, VEH_Y, VEH_VX, VEH_VDES, VEH_LENGTH, VEH_WIDTH]] = 25, 1.75, 15, 15, 5, 2
    commands = []
    for k, slow_car in enumerate((True, False)):
        present[0] = slow_car
        stamp = k * DT
        odom.publish(odometry_msg(stamp, 0.0, 1.75, 30.0, 0.0))
        objects.publish(cloud_msg(stamp, vehicles, present))
        path.publish(path_msg(stamp, QuinticPath.straight(0.0, 1.75)))
        episodes.publish(episode(stamp, k))
        peer.wait_for(lambda: len(peer.messages('control/command')) > k,
                      what=f'the command of tick {k}', procs=[proc])
        msg = peer.messages('control/command')[k]
        assert ns_of_stamp(msg.header.stamp) == stamp and msg.header.frame_id == 'base_link'
        world = world_of((0.0, 1.75, 30.0, 0.0), vehicles, present, (1.0, 1.75),
                         SCENARIO.vehicle_length_m, SCENARIO.vehicle_width_m)
        core = LongitudinalController().command(world, SCENARIO.v_max_mps,
                                                SCENARIO.lane_width_m)[0]
        assert msg.accel.linear.x == pytest.approx(core, abs=1e-12)
        commands.append(msg.accel.linear.x)
    brake, free = commands
    assert brake < -1.0                 # 15 m behind a car 15 m/s slower: brake
    assert free > 0.0                   # free road below the speed limit: accelerate


def test_controller_waits_on_for_the_path_when_its_tick_is_sent_again(peer, nodes):
    # The simulator sends a tick again when nothing answered it (at start-up a node may miss
    # the first one). A repeat of the tick the controller is waiting on must not end the wait:
    # the command comes on the tick's path, not as a fallback made without it (which the
    # simulator, holding the path already, would apply).
    proc, (odom, objects, path, episodes) = start_controller(peer, nodes, '-p',
                                                             'trajectory_wait_s:=10.0')
    vehicles = np.zeros((SCENARIO.n_vehicles, 6))
    present = np.zeros(SCENARIO.n_vehicles, dtype=bool)
    for _ in range(2):                                  # the tick, then its repeat
        odom.publish(odometry_msg(0, 0.0, 1.75, 30.0, 0.0))
        objects.publish(cloud_msg(0, vehicles, present))
        episodes.publish(episode(0, 0))
        time.sleep(0.5)
    assert peer.messages('control/command') == []       # still waiting for the path
    path.publish(path_msg(0, QuinticPath.straight(0.0, 1.75)))
    peer.wait_for(lambda: peer.messages('control/command'), what='the command of tick 0',
                  procs=[proc])
    time.sleep(0.3)
    commands = peer.messages('control/command')
    world = world_of((0.0, 1.75, 30.0, 0.0), vehicles, present, (1.0, 1.75),
                     SCENARIO.vehicle_length_m, SCENARIO.vehicle_width_m)
    core = LongitudinalController().command(world, SCENARIO.v_max_mps, SCENARIO.lane_width_m)[0]
    assert core > 0.0                                   # a free road: it speeds up
    assert [m.accel.linear.x for m in commands] == [pytest.approx(core, abs=1e-12)]


def test_policy_answers_an_observation_with_the_in_process_agents_action(peer, nodes):
    proc = nodes.start('decision_node.dqn_policy_node', '-p', 'policy:=oncoming-full', '-p',
                       'shield.enabled:=false')
    pubs = [peer.publisher(Odometry, 'ego/odometry'),
            peer.publisher(PointCloud2, 'traffic/objects'),
            peer.publisher(DiagnosticStatus, 'sim/episode')]
    subs = [peer.subscribe(PointStamped, 'decision/target')]
    connect(peer, pubs, subs, [proc])
    odom, objects, ep = pubs
    policy, _, kind = load_policy('oncoming-full')
    codec = ActionCodec(SCENARIO.n_lanes, 5)
    obs_params = observation_params_of(policy, kind)
    sim = HighwaySim(SCENARIO, 1)
    answered = 0
    for k, seed in enumerate((11, 12, 13)):
        sim.reset([0], [seed])
        st = sim.state
        st.ego[0, EGO_X] += 3.0 * k
        x, y, v = st.ego[0, EGO_X], st.ego[0, EGO_Y], st.ego[0, EGO_VX]
        # The current target (reported by the simulator): the end of the initial straight
        # path, then the end of a lane change.
        for stamp, step, current in ((2 * k * DT, 0, (x + 1.0, y)),
                                     ((2 * k + 1) * DT, 4, (x + 80.0, 5.25))):
            odom.publish(odometry_msg(stamp, x, y, v, 0.0))
            objects.publish(cloud_msg(stamp, st.vehicles[0], st.present[0]))
            ep.publish(episode(stamp, step, path_end=current))
            answered += 1
            peer.wait_for(lambda: len(peer.messages('decision/target')) >= answered,
                          what=f'the target of stamp {stamp}', procs=[proc])
            msg = peer.messages('decision/target')[-1]
            assert ns_of_stamp(msg.header.stamp) == stamp
            world = world_of((x, y, v, 0.0), st.vehicles[0], st.present[0], current,
                             SCENARIO.vehicle_length_m, SCENARIO.vehicle_width_m, step)
            action = int(policy.act(observe(world, obs_params, SCENARIO.n_lanes,
                                            SCENARIO.lane_width_m, SCENARIO.ego_lane))[0])
            if action == codec.keep_action:
                expected = current
            else:
                tx, ty, _ = codec.target(action, x, v, SCENARIO.lane_width_m)
                expected = (float(tx), float(ty))
            assert (msg.point.x, msg.point.y) == expected


def test_a_stopped_node_reports_what_it_rejected_since_its_last_report(peer, nodes):
    """The last /diagnostics of a node comes as it exits, with its complete counts."""
    proc = nodes.start('planner_node.trajectory_planner_node')
    odom = peer.publisher(Odometry, 'ego/odometry')
    sub = peer.subscribe(DiagnosticArray, '/diagnostics')
    connect(peer, [odom], [sub], [proc])

    def reports():
        return [{kv.key: kv.value for kv in s.values}
                for m in peer.messages('/diagnostics') for s in m.status
                if s.name == 'trajectory_planner']
    peer.wait_for(lambda: reports(), what='a first report', procs=[proc])
    seen = len(reports())
    peer.wait_for(lambda: len(reports()) > seen, what='a second report', procs=[proc])
    # Just after a periodic report: one bad message, then SIGINT as soon as it is rejected,
    # well within the second before the next periodic report.
    odom.publish(odometry_msg(DT, float('nan'), 1.75, 30.0, 0.0))
    peer.wait_for(lambda: 'rejected' in proc.log_path.read_text(), what='the rejection',
                  procs=[proc])
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20) == 0
    assert int(reports()[-1]['rejected']) == 1, reports()[-3:]


def test_the_cloud_and_odometry_conversions_round_trip():
    sim = HighwaySim(SCENARIO, 1)
    sim.reset([0], [5])
    st = sim.state
    st.present[0, 1] = False
    vehicles, present = vehicles_of_cloud(cloud_msg(0, st.vehicles[0], st.present[0]),
                                          SCENARIO.n_vehicles)
    assert np.array_equal(present, st.present[0])
    cols = [VEH_X, VEH_Y, VEH_VX, VEH_LENGTH, VEH_WIDTH]
    assert np.array_equal(vehicles[present][:, cols], st.vehicles[0][present][:, cols])
    x, y, vx, vy = ego_of_odometry(odometry_msg(0, 12.5, 2.0, 31.0, 0.7))
    assert (x, y) == (12.5, 2.0)
    assert vx == pytest.approx(31.0, abs=1e-12) and vy == pytest.approx(0.7, abs=1e-12)
