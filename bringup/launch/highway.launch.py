"""Launch the highway DQN graph: ``ros2 launch highway_bringup highway.launch.py``.

The same four nodes as ``highway-run`` with the shipped params file; arguments: ``scenario``
(overtake | oncoming), ``episodes``, ``seed``, ``policy`` (shipped name or checkpoint path),
``clock_mode`` (lockstep | realtime), ``record`` (true: ``highway-record`` writes the run to
the MCAP bag ``bag``, complete from tick 0: the simulator holds its first tick until the
recorder has a message of every topic), ``respawn`` (true: a node other than the simulator
that dies is started again and rejoins the running episode). The simulator ends the run after
the episodes; the launch then shuts the other nodes down.

Across hosts (docs/deployment.md): ``nodes`` (comma separated: sim, decision, planner,
controller, or all) starts a subset here; ``graph_watch`` then waits ``wait_timeout`` seconds
for the others on the graph and ends the launch naming the missing ones, and where the
simulator runs elsewhere it ends the launch once the simulator has left the graph.
``discovery_range`` (subnet, localhost, off, system_default), ``static_peers`` (addresses,
``;`` separated) and ``discovery_server`` (``ADDRESS:PORT``) set
``ROS_AUTOMATIC_DISCOVERY_RANGE``, ``ROS_STATIC_PEERS`` and ``ROS_DISCOVERY_SERVER`` (with
``ROS_SUPER_CLIENT``) of every process (empty: the environment's); every host exports the same
``ROS_DOMAIN_ID``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, ExecuteProcess, OpaqueFunction,
                            RegisterEventHandler)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch_ros.actions import Node

from highway_bringup import LOCKSTEP_WAITS
from highway_bringup.hosts import (DISCOVERY_RANGES, NODE_NAMES, SPLIT_START_MARGIN_S,
                                   parse_discovery_server, parse_nodes, parse_static_peers)

ARGUMENTS = {'scenario': 'oncoming', 'episodes': '3', 'seed': '2000000000', 'policy': '',
             'clock_mode': 'lockstep', 'record': 'false', 'bag': 'highway_bag',
             'respawn': 'false', 'nodes': 'all', 'wait_timeout': '60.0',
             'discovery_range': '', 'static_peers': '', 'discovery_server': ''}
"""The launch arguments and their defaults (see the module docstring)."""


def discovery_env(arg):
    """The discovery variables the arguments set (empty: leave the environment's)."""
    env = {}
    if arg['discovery_range']:
        if arg['discovery_range'].lower() not in DISCOVERY_RANGES:
            raise ValueError(f"discovery_range must be one of {', '.join(DISCOVERY_RANGES)}, "
                             f"got {arg['discovery_range']!r}")
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = arg['discovery_range'].upper()
    if arg['static_peers']:
        env['ROS_STATIC_PEERS'] = parse_static_peers(arg['static_peers'])
    if arg['discovery_server']:
        # Super client: the simulator checks the decision -> planner link on the graph.
        env['ROS_DISCOVERY_SERVER'] = parse_discovery_server(arg['discovery_server'])
        env['ROS_SUPER_CLIENT'] = 'TRUE'
    return env


def watch_remote(local, wait_timeout_s, env):
    """The watch of the nodes started elsewhere, and the handler that ends the launch."""
    remote = [name for name in NODE_NAMES if name not in local]
    sim_here = 'highway_sim' in local
    watch = Node(package='highway_bringup', executable='graph_watch', name='graph_watch',
                 output='screen', additional_env=env,
                 arguments=['--expect', ','.join(remote), '--timeout', str(wait_timeout_s),
                            *([] if sim_here else ['--until-gone', 'highway_sim'])])

    def on_exit(event, context):
        # Missing nodes end the launch; so does the simulator's leaving (the watch's success
        # where the simulator runs elsewhere).
        return [EmitEvent(event=Shutdown())] if event.returncode != 0 or not sim_here else []
    return [watch, RegisterEventHandler(OnProcessExit(target_action=watch, on_exit=on_exit))]


def graph(context):
    """The nodes with the arguments' values (plain values: no substitution reaches a node)."""
    arg = {name: context.launch_configurations[name] for name in ARGUMENTS}
    local = parse_nodes(arg['nodes'])
    env = discovery_env(arg)
    record = arg['record'].lower() == 'true' and 'highway_sim' in local   # the sim's handshake
    respawn = arg['respawn'].lower() == 'true'
    params = os.path.join(get_package_share_directory('highway_bringup'), 'config',
                          'highway.yaml')
    scenario = {'scenario.name': arg['scenario']}
    ready, ack = arg['bag'] + '.ready', arg['bag'] + '.ack'   # the recorder's handshake
    sim_values = {'episodes': int(arg['episodes']), 'seed': int(arg['seed']),
                  'clock_mode': arg['clock_mode'],
                  **({'start_file': ready, 'start_ack_file': ack} if record else {})}
    if len(local) < len(NODE_NAMES):
        sim_values['start_timeout_s'] = float(arg['wait_timeout']) + SPLIT_START_MARGIN_S
    # In lockstep the nodes wait longer for a path (as highway-run does): the machine's load
    # then decides no action and no command.
    lockstep = LOCKSTEP_WAITS if arg['clock_mode'] == 'lockstep' else {}
    sim_values.update(lockstep.get('highway_sim', {}))
    policy = {'policy': arg['policy'], **lockstep.get('dqn_policy', {})}
    controller = lockstep.get('longitudinal_controller', {})
    common = {'output': 'screen', 'respawn': respawn, 'respawn_delay': 0.5,
              'additional_env': env}
    nodes = {
        'highway_sim': Node(package='sim_node', executable='highway_sim', name='highway_sim',
                            output='screen', additional_env=env,
                            parameters=[params, scenario, sim_values]),
        'dqn_policy': Node(package='decision_node', executable='dqn_policy', name='dqn_policy',
                           **common, parameters=[params, scenario, policy]),
        'trajectory_planner': Node(package='planner_node', executable='trajectory_planner',
                                   name='trajectory_planner', **common,
                                   parameters=[params, scenario]),
        'longitudinal_controller': Node(package='controller_node',
                                        executable='longitudinal_controller',
                                        name='longitudinal_controller', **common,
                                        parameters=[params, scenario, controller]),
    }
    actions = [nodes[name] for name in local]
    if 'highway_sim' in local:
        actions.append(RegisterEventHandler(OnProcessExit(
            target_action=nodes['highway_sim'], on_exit=[EmitEvent(event=Shutdown())])))
    if len(local) < len(NODE_NAMES):
        actions += watch_remote(local, float(arg['wait_timeout']), env)
    if record:
        actions.append(ExecuteProcess(
            cmd=['highway-record', '-o', arg['bag'], '--ready-file', ready, '--ack-file', ack,
                 '--skip-repeats'], output='screen', additional_env=env))
    return actions


def generate_launch_description():
    """The arguments, then the graph built from their values when the launch runs."""
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=value) for name, value in ARGUMENTS.items()),
        OpaqueFunction(function=graph)])
