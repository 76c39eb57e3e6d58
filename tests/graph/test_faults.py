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
from highway_common.world import EpisodeStatus
from highway_ros.conversions import odometry_msg, path_msg
from highway_ros.stamps import ns_of_stamp
from highway_ros.traffic import cloud_msg, episode_msg, world_of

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


def test_stale_trajectory_fallback_engages_within_two_ticks(peer, nodes):
    """Paths for ticks 0 and 1 only: tick 2 uses the latest path (1 tick old); from tick 3 on
    (2 ticks old) the controller falls back: lane keeping, no acceleration."""
    proc = nodes.start('controller_node.longitudinal_controller_node')
    pubs = [peer.publisher(Odometry, 'ego/odometry'),
            peer.publisher(PointCloud2, 'traffic/objects'),
            peer.publisher(Path, 'planning/trajectory'),
            peer.publisher(DiagnosticStatus, 'sim/episode')]
    sub = peer.subscribe(AccelStamped, 'control/command')
    peer.wait_for(lambda: all(p.get_subscription_count() for p in pubs)
                  and sub.get_publisher_count(), what='the controller', procs=[proc])
    odom, objects, path_pub, episodes = pubs
    n = SCENARIO.n_vehicles
    vehicles, present = np.zeros((n, 6)), np.zeros(n, dtype=bool)
    ego = (0.0, 1.75, 25.0, 0.0)                    # below the speed limit, free road
    world = world_of(ego, vehicles, present, (1.0, 1.75), SCENARIO.vehicle_length_m,
                     SCENARIO.vehicle_width_m)
    normal = LongitudinalController().command(world, SCENARIO.v_max_mps,
                                              SCENARIO.lane_width_m)[0]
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
