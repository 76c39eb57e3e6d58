"""The params YAML mirrors the core dataclasses; overrides reach the nodes; bad ones are named."""

import dataclasses
import json
import os
import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry, Path
import pytest
import yaml

from controller_node.longitudinal import ControllerParams
from highway_bringup import params_file
from highway_common.params import build, field_docs, group, read_params_file
from highway_common.scenarios import ScenarioParams, get_scenario
from highway_common.world import EpisodeStatus
from highway_gym.observations import POLICY_FIELDS, ObservationParams
from highway_gym.shield import ShieldParams
from highway_ros.conversions import odometry_msg, path_of_msg, target_msg
from highway_ros.stamps import ns_of_stamp
from highway_ros.traffic import episode_msg
from planner_node.quintic import PlannerParams
from sim_node.idm import IDMParams
from sim_node.mobil import MobilParams

SECTIONS = {('highway_sim', 'idm'): IDMParams,
            ('highway_sim', 'mobil'): MobilParams,
            ('trajectory_planner', 'planner'): PlannerParams,
            ('longitudinal_controller', 'controller'): ControllerParams,
            ('dqn_policy', 'observation'): ObservationParams,
            ('dqn_policy', 'shield'): ShieldParams}


def test_params_yaml_mirrors_the_dataclass_defaults():
    data = yaml.safe_load(params_file().read_text())
    for (node, prefix), cls in SECTIONS.items():
        section = data[node]['ros__parameters'][prefix]
        # The kind, the list order and the capacities come with the policy, not the file.
        skip = set(POLICY_FIELDS) if cls is ObservationParams else set()
        expected = {f.name: getattr(cls(), f.name) for f in dataclasses.fields(cls)
                    if f.name not in skip}
        assert section == expected, f'{node}.{prefix} differs from {cls.__name__}'
        assert build(cls, section, prefix) == cls()
    scenario = data['/**']['ros__parameters']['scenario']
    assert set(scenario) <= {f.name for f in dataclasses.fields(ScenarioParams)}
    base = get_scenario(scenario['name'])
    params = group(read_params_file(params_file(), 'highway_sim'), 'scenario')
    assert build(ScenarioParams, {k: v for k, v in params.items() if k != 'name'}, 'scenario',
                 base) == base


def test_every_field_has_a_description():
    for cls in (*SECTIONS.values(), ScenarioParams):
        docs = field_docs(cls)
        missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
        assert not missing, f'{cls.__name__} fields without a docstring: {missing}'


def test_bad_values_name_the_field():
    with pytest.raises(ValueError, match='planner.n_collocation'):
        build(PlannerParams, {'n_collocation': 2.5}, 'planner')
    with pytest.raises(ValueError, match='controller.alpha_per_s'):
        build(ControllerParams, {'alpha_per_s': True}, 'controller')
    with pytest.raises(ValueError, match='unknown parameter planner.lat_acel'):
        build(PlannerParams, {'lat_acel': 1.0}, 'planner')
    assert build(ControllerParams, {'alpha_per_s': 2}, 'controller').alpha_per_s == 2.0


def test_a_ros_args_override_takes_effect(peer, nodes):
    """With a 0.5 m/s^2 bound the planner rejects the lane change it accepts by default."""
    procs = {5: nodes.start('planner_node.trajectory_planner_node', '-r', '__ns:=/b0',
                            name='planner0'),
             0.5: nodes.start('planner_node.trajectory_planner_node', '-r', '__ns:=/b1', '-p',
                              'planner.lat_accel_max_mps2:=0.5', name='planner1')}
    outcomes = {}
    for i, bound in enumerate((5, 0.5)):
        ns = f'/b{i}/'
        pubs = [peer.publisher(PointStamped, ns + 'decision/target'),
                peer.publisher(Odometry, ns + 'ego/odometry'),
                peer.publisher(DiagnosticStatus, ns + 'sim/episode')]
        sub = peer.subscribe(Path, ns + 'planning/trajectory')
        peer.wait_for(lambda: all(p.get_subscription_count() for p in pubs)
                      and sub.get_publisher_count(), what='the planner',
                      procs=[procs[bound]])
        target, odom, ep = pubs
        odom.publish(odometry_msg(0, 0.0, 1.75, 30.0, 0.0))
        ep.publish(episode_msg(0, 'oncoming', {'episode': 0, 'step': 0},
                               EpisodeStatus.RUNNING))
        target.publish(target_msg(0, 60.0, 5.25))
        peer.wait_for(lambda: peer.messages(ns + 'planning/trajectory'), what='a path',
                      procs=[procs[bound]])
        msg = peer.messages(ns + 'planning/trajectory')[0]
        assert ns_of_stamp(msg.header.stamp) == 0
        _, _, end_y = path_of_msg(msg)
        outcomes[bound] = end_y
    assert outcomes[5] == pytest.approx(5.25, abs=1e-9)      # planned
    assert outcomes[0.5] == 1.75                              # rejected: straight path kept


def test_a_bad_parameter_stops_the_node_with_one_line_naming_it(domain_id):
    result = subprocess.run(
        [sys.executable, '-m', 'controller_node.longitudinal_controller_node', '--ros-args',
         '-p', 'controller.alpha_per_s:=-1.0'], capture_output=True, text=True, timeout=120,
        env={**os.environ, 'ROS_DOMAIN_ID': str(domain_id)})
    assert result.returncode == 2
    assert 'controller.alpha_per_s' in result.stderr and 'Traceback' not in result.stderr


def test_the_in_process_evaluator_reads_the_same_params_file(tmp_path, capsys):
    """highway-evaluate --params-file runs with the nodes' parameters (here: the shield on)."""
    from decision_node.evaluate import main as evaluate
    runs = {}
    for name, flags in (('file', ['--params-file', str(params_file())]),
                        ('shield', ['--shield']), ('plain', []),
                        ('file-off', ['--params-file', str(params_file()), '--no-shield'])):
        out = tmp_path / f'{name}.json'
        assert evaluate(['oncoming-full', '--episodes', '30', '--json-file', str(out),
                         *flags]) == 0
        runs[name] = json.loads(out.read_text())[0]
    assert runs['file'] == {**runs['shield'], 'shield_source': 'params file'}
    assert runs['shield']['shield_source'] == 'flag'
    assert (runs['plain']['shield'], runs['plain']['shield_source']) == (False, 'default')
    assert (runs['file-off']['shield'], runs['file-off']['shield_source']) == (False, 'flag')
    bad = tmp_path / 'bad.yaml'
    bad.write_text(params_file().read_text().replace('lat_accel_max_mps2: 5.0',
                                                     'lat_accel_max_mps2: fast'))
    assert evaluate(['oncoming-full', '--episodes', '2', '--params-file', str(bad)]) == 2
    assert 'planner.lat_accel_max_mps2 must be float' in capsys.readouterr().err


def test_parameters_are_read_only_at_run_time(peer, nodes):
    """A set_parameters call (ros2 param set) is refused with a reason; use_sim_time is not."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, SetParameters
    proc = nodes.start('planner_node.trajectory_planner_node')
    client = peer.node.create_client(SetParameters, '/trajectory_planner/set_parameters')
    describe = peer.node.create_client(DescribeParameters,
                                       '/trajectory_planner/describe_parameters')
    peer.wait_for(lambda: client.service_is_ready() and describe.service_is_ready(),
                  what='the planner', procs=[proc])
    value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.5)
    request = SetParameters.Request(parameters=[
        Parameter(name='planner.lat_accel_max_mps2', value=value),
        Parameter(name='use_sim_time', value=ParameterValue(
            type=ParameterType.PARAMETER_BOOL, bool_value=True))])
    future = client.call_async(request)
    peer.wait_for(future.done, what='the set_parameters answer', procs=[proc])
    refused, sim_time = future.result().results
    assert not refused.successful and 'read-only' in refused.reason, refused.reason
    assert sim_time.successful                # declared by rclpy, settable (launch sets it)
    future = describe.call_async(DescribeParameters.Request(
        names=['planner.lat_accel_max_mps2', 'solver', 'scenario.name']))
    peer.wait_for(future.done, what='the descriptors', procs=[proc])
    for descriptor in future.result().descriptors:
        assert descriptor.read_only and 'run time' in descriptor.additional_constraints
