"""Faults in a real graph: a node killed mid-episode, the stale-trajectory fallback."""

import json
import os
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2

from controller_node.longitudinal import LongitudinalController
from highway_common.path import QuinticPath
from highway_common.scenarios import get_scenario
from highway_common.world import EGO_VX, EpisodeStatus
from highway_ros.conversions import ego_of_odometry, odometry_msg, path_msg
from highway_ros.stamps import ns_of_stamp
from highway_ros.traffic import cloud_msg, episode_msg, world_of
from sim_node.simulator import HighwaySim

DT = 200_000_000
SCENARIO = get_scenario('oncoming')


@pytest.mark.flaky(reruns=2, reruns_delay=5)  # races on 2 busy cores: 3 fails in a row = a bug
@pytest.mark.parametrize('victim', ['trajectory_planner', 'dqn_policy'])
def test_node_killed_mid_episode_no_collision_and_the_episode_goes_on(tmp_path, domain_id,
                                                                      victim):
    """The planner or the decision node is killed (SIGKILL) and respawned by highway-run."""
    out = tmp_path / 'run'
    runner = subprocess.Popen(
        [sys.executable, '-m', 'highway_bringup.run', '--out', str(out), '--domain-id',
         str(domain_id), '--no-record', '--no-filmstrip', '--episodes', '1', '--seed',
         '2000000000', '--policy', 'oncoming-full', '--respawn', '1'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    decisions = out / 'decisions.jsonl'
    deadline = time.monotonic() + 120
    while not (decisions.exists() and len(decisions.read_text().splitlines()) > 40):
        assert runner.poll() is None and time.monotonic() < deadline, 'the run did not start'
        time.sleep(0.02)
    pid = json.loads((out / 'logs' / 'pids.json').read_text())[victim]
    os.kill(pid, signal.SIGKILL)
    stdout, stderr = runner.communicate(timeout=300)
    assert runner.returncode == 0, stderr
    assert f'node {victim} exited with status -9; restarting it' in stderr
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['respawns'] == {victim: 1}
    episode = summary['results'][0]
    missed = episode['missed_path_steps']
    assert len(missed) >= 2, 'the outage did not reach the simulator'
    assert episode['status'] in ('completed', 'timeout')          # no collision
    assert episode['steps'] > max(missed) + 10                     # it went on after the outage
    # After the respawn the paths reach the simulator again.
    assert len(missed) < episode['steps'] - 41


def _controller_on_a_free_road(peer, nodes):
    """The controller node linked to the peer; an ego below the speed limit on a free road.

    Returns (process, its four input publishers, (ego, vehicles, present), the command of the
    core on a straight path in the ego's lane).
    """
    proc = nodes.start('controller_node.longitudinal_controller_node')
    pubs = [peer.publisher(Odometry, 'ego/odometry'),
            peer.publisher(PointCloud2, 'traffic/objects'),
            peer.publisher(Path, 'planning/trajectory'),
            peer.publisher(DiagnosticStatus, 'sim/episode')]
    sub = peer.subscribe(AccelStamped, 'control/command')
    peer.wait_for(lambda: all(p.get_subscription_count() for p in pubs)
                  and sub.get_publisher_count(), what='the controller', procs=[proc])
    n = SCENARIO.n_vehicles
    vehicles, present = np.zeros((n, 6)), np.zeros(n, dtype=bool)
    ego = (0.0, 1.75, 25.0, 0.0)
    world = world_of(ego, vehicles, present, (1.0, 1.75), SCENARIO.vehicle_length_m,
                     SCENARIO.vehicle_width_m)
    normal = LongitudinalController().command(world, SCENARIO.v_max_mps,
                                              SCENARIO.lane_width_m)[0]
    return proc, pubs, (ego, vehicles, present), normal


def test_stale_trajectory_fallback_engages_within_two_ticks(peer, nodes):
    """Paths for ticks 0 and 1 only: tick 2 uses the latest path (1 tick old); from tick 3 on
    (2 ticks old) the controller falls back: lane keeping, no acceleration."""
    proc, (odom, objects, path_pub, episodes), (ego, vehicles, present), normal = \
        _controller_on_a_free_road(peer, nodes)
    assert normal > 0.5
    commands = []
    for k in range(6):
        stamp = k * DT
        if k < 2:
            path_pub.publish(path_msg(stamp, QuinticPath.straight(0.0, 1.75)))
        odom.publish(odometry_msg(stamp, *ego))
        objects.publish(cloud_msg(stamp, vehicles, present))
        episodes.publish(episode_msg(stamp, 'oncoming', {'episode': 0, 'step': k},
                                     EpisodeStatus.RUNNING))
        peer.wait_for(lambda: len(peer.messages('control/command')) > k,
                      what=f'the command of tick {k}', procs=[proc])
        msg = peer.messages('control/command')[k]
        assert ns_of_stamp(msg.header.stamp) == stamp and np.isfinite(msg.accel.linear.x)
        commands.append(msg.accel.linear.x)
    assert commands[:3] == pytest.approx([normal] * 3, abs=1e-12)
    assert commands[3:] == [0.0, 0.0, 0.0]


def test_a_tick_answered_without_its_path_is_answered_anew_when_repeated(peer, nodes):
    """At start-up the simulator repeats tick 0 until the planner's first path is in: the
    controller's command made without that path (the fallback) must not be replayed."""
    proc, (odom, objects, path_pub, episodes), (ego, vehicles, present), normal = \
        _controller_on_a_free_road(peer, nodes)

    def tick_zero():
        odom.publish(odometry_msg(0, *ego))
        objects.publish(cloud_msg(0, vehicles, present))
        episodes.publish(episode_msg(0, 'oncoming', {'episode': 0, 'step': 0},
                                     EpisodeStatus.RUNNING))

    tick_zero()                                     # no path: the fallback, no acceleration
    peer.wait_for(lambda: peer.messages('control/command'), what='the first command',
                  procs=[proc])
    path_pub.publish(path_msg(0, QuinticPath.straight(0.0, 1.75)))
    tick_zero()                                     # the tick again, its path now in
    peer.wait_for(lambda: len(peer.messages('control/command')) > 1,
                  what="the repeated tick's command", procs=[proc])
    first, second = (m.accel.linear.x for m in peer.messages('control/command')[:2])
    assert first == 0.0 and normal > 0.5
    assert second == pytest.approx(normal, abs=1e-12)


def _simulator_linked_to_peer(peer, nodes, seed, *params):
    """The simulator node (oncoming, one episode) with the peer as its only other node.

    Returns (process, odometry_of(stamp), command(stamp, accel), path publisher).
    """
    proc = nodes.start('sim_node.highway_sim_node', '-p', 'scenario.name:=oncoming',
                       '-p', f'seed:={seed}', '-p', 'episodes:=1', '-p', 'min_subscribers:=1',
                       *params)
    subs = [peer.subscribe(Odometry, 'ego/odometry'),
            peer.subscribe(PointCloud2, 'traffic/objects'),
            peer.subscribe(DiagnosticStatus, 'sim/episode')]
    cmd_pub = peer.publisher(AccelStamped, 'control/command')
    path_pub = peer.publisher(Path, 'planning/trajectory')
    peer.wait_for(lambda: all(s.get_publisher_count() for s in subs)
                  and cmd_pub.get_subscription_count() and path_pub.get_subscription_count(),
                  what='the simulator', procs=[proc])

    def odometry_of(stamp):
        return [m for m in peer.messages('ego/odometry') if ns_of_stamp(m.header.stamp) == stamp]

    def command(stamp, accel):
        msg = AccelStamped()
        msg.header.frame_id = 'base_link'
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.accel.linear.x = accel
        cmd_pub.publish(msg)

    return proc, odometry_of, command, path_pub


def test_the_first_tick_repeated_for_want_of_a_path_takes_a_new_command(peer, nodes):
    """A command of tick 0 without its path (no planner yet) is not kept: the simulator
    publishes the tick again and advances with the command that comes with the path."""
    seed = 7
    proc, odometry_of, command, path_pub = _simulator_linked_to_peer(peer, nodes, seed)
    peer.wait_for(lambda: odometry_of(0), what='tick 0', procs=[proc])
    command(0, -3.0)                               # no path follows
    peer.wait_for(lambda: len(odometry_of(0)) > 1, what='tick 0 again', procs=[proc])
    x, y, _, _ = ego_of_odometry(odometry_of(0)[0])
    path = QuinticPath.straight(x, y)
    path_pub.publish(path_msg(0, path))
    command(0, 1.0)
    peer.wait_for(lambda: odometry_of(DT), what='tick 1', procs=[proc])
    vx = ego_of_odometry(odometry_of(DT)[0])[2]
    speeds = {}
    for accel in (-3.0, 1.0):
        sim = HighwaySim(SCENARIO, 1)
        sim.reset([0], [seed])
        sim.set_paths([0], path)
        sim.step(accel)
        speeds[accel] = sim.state.ego[0, EGO_VX]
    assert abs(speeds[1.0] - speeds[-3.0]) > 0.1
    assert vx == pytest.approx(speeds[1.0], abs=1e-9)


def test_a_command_that_came_before_its_path_is_asked_for_again(peer, nodes):
    """In lockstep a command that comes before its tick's path may have been made without it
    (the controller's wait ran out): the simulator does not apply it with that path but
    publishes the tick again and advances with the command that answers the repeat."""
    seed = 7
    proc, odometry_of, command, path_pub = _simulator_linked_to_peer(
        peer, nodes, seed, '-p', 'path_grace_s:=5.0')      # the path below is never late

    peer.wait_for(lambda: odometry_of(0), what='tick 0', procs=[proc])
    x, y, _, _ = ego_of_odometry(odometry_of(0)[0])
    path = QuinticPath.straight(x, y)
    path_pub.publish(path_msg(0, path))
    time.sleep(0.2)
    command(0, 0.0)                                # tick 0 as usual: the path came first
    peer.wait_for(lambda: odometry_of(DT), what='tick 1', procs=[proc])
    command(DT, -3.0)                              # tick 1: the command first, then the path
    time.sleep(0.2)
    path_pub.publish(path_msg(DT, path))
    peer.wait_for(lambda: len(odometry_of(DT)) > 1, what='tick 1 again', procs=[proc])
    assert not odometry_of(2 * DT)
    command(DT, 1.0)                               # the answer to the repeated tick
    peer.wait_for(lambda: odometry_of(2 * DT), what='tick 2', procs=[proc])
    vx = ego_of_odometry(odometry_of(2 * DT)[0])[2]
    speeds = {}
    for accel in (-3.0, 1.0):
        sim = HighwaySim(SCENARIO, 1)
        sim.reset([0], [seed])
        for a in (0.0, accel):
            sim.set_paths([0], path)
            sim.step(a)
        speeds[accel] = sim.state.ego[0, EGO_VX]
    assert abs(speeds[1.0] - speeds[-3.0]) > 0.1
    assert vx == pytest.approx(speeds[1.0], abs=1e-9)
