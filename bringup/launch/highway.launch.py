"""Launch the highway DQN graph: ``ros2 launch highway_bringup highway.launch.py``.

The same four nodes as ``highway-run`` with the shipped params file; arguments: ``scenario``
(overtake | oncoming), ``episodes``, ``seed``, ``policy`` (shipped name or checkpoint path),
``clock_mode`` (lockstep | realtime). The simulator ends the run after the episodes; the
launch then shuts the other nodes down.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    """The four nodes, their parameters, and shutdown when the simulator is done."""
    params = os.path.join(get_package_share_directory('highway_bringup'), 'config',
                          'highway.yaml')
    args = [DeclareLaunchArgument('scenario', default_value='oncoming'),
            DeclareLaunchArgument('episodes', default_value='3'),
            DeclareLaunchArgument('seed', default_value='2000000000'),
            DeclareLaunchArgument('policy', default_value=''),
            DeclareLaunchArgument('clock_mode', default_value='lockstep')]
    scenario = {'scenario.name': LaunchConfiguration('scenario')}
    sim = Node(package='sim_node', executable='highway_sim', name='highway_sim', output='screen',
               parameters=[params, scenario, {'episodes': LaunchConfiguration('episodes'),
                                              'seed': LaunchConfiguration('seed'),
                                              'clock_mode': LaunchConfiguration('clock_mode')}])
    nodes = [
        sim,
        Node(package='decision_node', executable='dqn_policy', name='dqn_policy',
             output='screen', parameters=[params, scenario,
                                          {'policy': LaunchConfiguration('policy')}]),
        Node(package='planner_node', executable='trajectory_planner',
             name='trajectory_planner', output='screen', parameters=[params, scenario]),
        Node(package='controller_node', executable='longitudinal_controller',
             name='longitudinal_controller', output='screen', parameters=[params, scenario]),
    ]
    done = RegisterEventHandler(OnProcessExit(target_action=sim,
                                              on_exit=[EmitEvent(event=Shutdown())]))
    return LaunchDescription([*args, *nodes, done])
