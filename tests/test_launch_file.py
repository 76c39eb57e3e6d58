"""The launch file's graph for each argument set (launch is not on PyPI: its API is stubbed).

Only the project's logic is under test: which nodes and processes the launch builds and with
which parameters. That ``ros2 launch`` runs it is for a ROS install (docker/README.md).
"""

import importlib.util
import pathlib
import sys
import types

import pytest

LAUNCH_FILE = pathlib.Path(__file__).resolve().parents[1] / 'bringup' / 'launch' / \
    'highway.launch.py'


class Action:
    """Records the keyword arguments of any launch action it stands for."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


@pytest.fixture
def launch_file(monkeypatch, tmp_path):
    names = {'launch': ['LaunchDescription'],
             'launch.actions': ['DeclareLaunchArgument', 'EmitEvent', 'ExecuteProcess',
                                'OpaqueFunction', 'RegisterEventHandler'],
             'launch.event_handlers': ['OnProcessExit'], 'launch.events': ['Shutdown'],
             'launch_ros.actions': ['Node']}
    for module, classes in names.items():
        stub = types.ModuleType(module)
        for name in classes:
            setattr(stub, name, type(name, (Action,), {}))
        monkeypatch.setitem(sys.modules, module, stub)
    ament = types.ModuleType('ament_index_python.packages')
    ament.get_package_share_directory = lambda package: str(tmp_path / package)
    monkeypatch.setitem(sys.modules, 'ament_index_python.packages', ament)
    spec = importlib.util.spec_from_file_location('highway_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build(module, **given):
    description = module.generate_launch_description()
    declared = {a.args[0] for a in description.args[0]
                if type(a).__name__ == 'DeclareLaunchArgument'}
    assert set(declared) == set(module.ARGUMENTS)
    context = types.SimpleNamespace(launch_configurations={**module.ARGUMENTS, **given})
    return module.graph(context)


def nodes_of(actions):
    return {a.kwargs['name']: a.kwargs for a in actions if type(a).__name__ == 'Node'}


def test_defaults_four_nodes_in_lockstep_without_recorder(launch_file):
    actions = build(launch_file)
    nodes = nodes_of(actions)
    assert set(nodes) == {'highway_sim', 'dqn_policy', 'trajectory_planner',
                          'longitudinal_controller'}
    assert not any(type(a).__name__ == 'ExecuteProcess' for a in actions)
    sim = nodes['highway_sim']['parameters'][2]
    assert sim['episodes'] == 3 and sim['clock_mode'] == 'lockstep' and 'start_file' not in sim
    assert sim['path_grace_s'] == 0.5
    assert nodes['dqn_policy']['parameters'][2]['path_wait_s'] == 1.0
    assert nodes['longitudinal_controller']['parameters'][2] == {'trajectory_wait_s': 0.5}
    assert not any(n.get('respawn') for n in nodes.values())
    for node in nodes.values():
        assert node['parameters'][1] == {'scenario.name': 'oncoming'}


def test_record_respawn_and_realtime(launch_file):
    actions = build(launch_file, record='true', respawn='True', bag='/tmp/b',
                    clock_mode='realtime', scenario='overtake', policy='overtake-grid')
    nodes = nodes_of(actions)
    recorder = [a for a in actions if type(a).__name__ == 'ExecuteProcess']
    assert len(recorder) == 1
    cmd = recorder[0].kwargs['cmd']
    assert cmd[:3] == ['highway-record', '-o', '/tmp/b'] and '--skip-repeats' in cmd
    sim = nodes['highway_sim']['parameters'][2]
    assert sim['start_file'] == cmd[cmd.index('--ready-file') + 1] == '/tmp/b.ready'
    assert sim['start_ack_file'] == cmd[cmd.index('--ack-file') + 1] == '/tmp/b.ack'
    assert 'path_grace_s' not in sim                       # the params file's grace
    assert all(nodes[n]['respawn'] for n in ('dqn_policy', 'trajectory_planner',
                                             'longitudinal_controller'))
    assert not nodes['highway_sim'].get('respawn')     # its exit ends the launch
    policy = nodes['dqn_policy']['parameters'][2]
    assert policy == {'policy': 'overtake-grid'}           # the params file's waits
    assert nodes['longitudinal_controller']['parameters'][2] == {}


def test_a_subset_of_the_nodes_with_static_peers_waits_for_the_rest(launch_file):
    actions = build(launch_file, nodes='sim,controller', static_peers='10.0.0.2, 10.0.0.3',
                    discovery_range='localhost', wait_timeout='20', record='true')
    nodes = nodes_of(actions)
    assert set(nodes) == {'highway_sim', 'longitudinal_controller', 'graph_watch'}
    env = {'ROS_STATIC_PEERS': '10.0.0.2;10.0.0.3', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    assert all(node['additional_env'] == env for node in nodes.values())
    watch = nodes['graph_watch']['arguments']
    assert watch == ['--expect', 'dqn_policy,trajectory_planner', '--timeout', '20.0']
    assert nodes['highway_sim']['parameters'][2]['start_timeout_s'] > 20.0
    # The watch's failure ends the launch; its success (the nodes came) does not.
    handler = [a.args[0] for a in actions if type(a).__name__ == 'RegisterEventHandler'
               and a.args[0].kwargs['target_action'] is not None
               and a.args[0].kwargs['target_action'].kwargs.get('name') == 'graph_watch'][0]
    on_exit = handler.kwargs['on_exit']
    assert on_exit(types.SimpleNamespace(returncode=1), None)
    assert on_exit(types.SimpleNamespace(returncode=0), None) == []
    assert any(type(a).__name__ == 'ExecuteProcess' for a in actions)   # the sim is here


def test_without_the_simulator_the_launch_ends_when_it_leaves(launch_file):
    actions = build(launch_file, nodes='decision,planner', record='true')
    nodes = nodes_of(actions)
    assert set(nodes) == {'dqn_policy', 'trajectory_planner', 'graph_watch'}
    assert nodes['dqn_policy']['additional_env'] == {}     # the environment's discovery
    served = nodes_of(build(launch_file, nodes='decision,planner',
                            discovery_server='10.0.0.1:11811'))
    assert served['dqn_policy']['additional_env'] == {'ROS_DISCOVERY_SERVER': '10.0.0.1:11811',
                                                      'ROS_SUPER_CLIENT': 'TRUE'}
    assert nodes['graph_watch']['arguments'][-2:] == ['--until-gone', 'highway_sim']
    assert not any(type(a).__name__ == 'ExecuteProcess' for a in actions)   # no recorder here
    handlers = [a.args[0] for a in actions if type(a).__name__ == 'RegisterEventHandler']
    assert len(handlers) == 1
    assert handlers[0].kwargs['on_exit'](types.SimpleNamespace(returncode=0), None)


@pytest.mark.parametrize('given, field', [({'nodes': 'sim,gps'}, 'nodes'),
                                          ({'discovery_range': 'lan'}, 'discovery_range'),
                                          ({'static_peers': '10.0.0.2:7400'}, 'static_peers'),
                                          ({'discovery_server': '10.0.0.1'}, 'discovery_server')])
def test_bad_host_arguments_name_the_field(launch_file, given, field):
    with pytest.raises(ValueError, match=field.replace('_', '[_-]')):
        build(launch_file, **given)
