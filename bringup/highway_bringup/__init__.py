"""Bringup of the highway DQN graph: params file, launch file, runner, recorder and player."""

import os
import pathlib

PACKAGE = 'highway_bringup'
LOCKSTEP_WAITS = {'dqn_policy': {'path_wait_s': 1.0},
                  'longitudinal_controller': {'trajectory_wait_s': 0.5},
                  'highway_sim': {'path_grace_s': 0.5}}
"""The nodes' waits for a path in lockstep [s, wall], over the real-time ones (20, 50, 50 ms).

Lockstep reproduces the in-process episode only if no answer comes too late: the previous
tick's path (which the decision node's shield waits for) was published before the tick
existed, the tick's own path (which the controller waits for) follows the tick's decision and
solve, and the simulator applies a command only with the tick's path (which may reach it after
the command). A real-time wait would let a load spike pick the action, the command or the path
the ego follows; a node that is down still costs no more than these per tick (highway-run and
the launch file apply them).
"""


def share_dir():
    """The package's share folder: the colcon/ament install, else the source tree."""
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        candidate = pathlib.Path(prefix) / 'share' / PACKAGE
        if (candidate / 'config' / 'highway.yaml').is_file():
            return candidate
    return pathlib.Path(__file__).resolve().parents[1]


def params_file():
    """Path of the shipped params YAML (``config/highway.yaml``)."""
    return share_dir() / 'config' / 'highway.yaml'
