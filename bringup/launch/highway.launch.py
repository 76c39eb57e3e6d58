"""Launch the highway DQN graph: ``ros2 launch highway_bringup highway.launch.py``.

The same four nodes as ``highway-run`` with the shipped params file; arguments: ``scenario``
(overtake | oncoming), ``episodes``, ``seed``, ``policy`` (shipped name or checkpoint path),
``clock_mode`` (lockstep | realtime), ``record`` (true: ``highway-record`` writes the run to
the MCAP bag ``bag``, complete from tick 0: the simulator holds its first tick until the
recorder has a message of every topic), ``respawn`` (true: a node other than the simulator
that dies is started again and rejoins the running episode). The simulator ends the run after
the episodes; the launch then shuts the other nodes down.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, ExecuteProcess, OpaqueFunction,
                            RegisterEventHandler)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch_ros.actions import Node

ARGUMENTS = {'scenario': 'oncoming', 'episodes': '3', 'seed': '2000000000', 'policy': '',
             'clock_mode': 'lockstep', 'record': 'false', 'bag': 'highway_bag',
             'respawn': 'false'}
"""The launch arguments and their defaults (see the module docstring)."""


def graph(context):
    """The nodes with the arguments' values (plain values: no substitution reaches a node)."""
    arg = {name: context.launch_configurations[name] for name in ARGUMENTS}
    record = arg['record'].lower() == 'true'
    respawn = arg['respawn'].lower() == 'true'
    params = os.path.join(get_package_share_directory('highway_bringup'), 'config',
                          'highway.yaml')
    scenario = {'scenario.name': arg['scenario']}
    ready, ack = arg['bag'] + '.ready', arg['bag'] + '.ack'   # the recorder's handshake
    sim = Node(package='sim_node', executable='highway_sim', name='highway_sim', output='screen',
               parameters=[params, scenario, {
                   'episodes': int(arg['episodes']), 'seed': int(arg['seed']),
                   'clock_mode': arg['clock_mode'],
                   **({'start_file': ready, 'start_ack_file': ack} if record else {})}])
    # In lockstep the previous tick's path is on its way when a tick comes (as highway-run
    # does): waiting for it keeps the decisions independent of the machine's load.
    policy = {'policy': arg['policy'],
              'path_wait_s': 1.0 if arg['clock_mode'] == 'lockstep' else 0.02}
    common = {'output': 'screen', 'respawn': respawn, 'respawn_delay': 0.5}
    actions = [
        sim,
        Node(package='decision_node', executable='dqn_policy', name='dqn_policy', **common,
             parameters=[params, scenario, policy]),
        Node(package='planner_node', executable='trajectory_planner', name='trajectory_planner',
             **common, parameters=[params, scenario]),
        Node(package='controller_node', executable='longitudinal_controller',
             name='longitudinal_controller', **common, parameters=[params, scenario]),
        RegisterEventHandler(OnProcessExit(target_action=sim,
                                           on_exit=[EmitEvent(event=Shutdown())])),
    ]
    if record:
        actions.append(ExecuteProcess(
            cmd=['highway-record', '-o', arg['bag'], '--ready-file', ready, '--ack-file', ack,
                 '--skip-repeats'], output='screen'))
    return actions


def generate_launch_description():
    """The arguments, then the graph built from their values when the launch runs."""
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=value) for name, value in ARGUMENTS.items()),
        OpaqueFunction(function=graph)])
