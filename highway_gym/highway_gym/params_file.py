"""The node graph's params YAML read by the in-process tools (one file for both modes).

``bringup/config/highway.yaml`` is a ROS params file: the scenario in the ``/**`` section,
the planner, controller, observation and shield fields in their nodes' sections. This module
turns it into the core dataclasses, so that ``highway-evaluate --params-file`` runs the
policies in-process with exactly what the nodes would use. No ROS import.
"""

from dataclasses import replace

from controller_node.longitudinal import ControllerParams
from highway_common.params import build, group, read_params_file
from highway_common.scenarios import ScenarioParams, get_scenario
from planner_node.quintic import PlannerParams

from .observations import ObservationParams
from .shield import ShieldParams

SECTIONS = {'planner': ('trajectory_planner', PlannerParams),
            'controller': ('longitudinal_controller', ControllerParams),
            'observation': ('dqn_policy', ObservationParams),
            'shield': ('dqn_policy', ShieldParams)}
"""prefix -> (node section, dataclass) of the fields the in-process tools take."""


def load_params_file(path, scenario=None, observation='full'):
    """Return the core dataclasses of a params YAML, by prefix.

    Keys: 'scenario' (ScenarioParams), 'planner', 'controller', 'observation', 'shield'.
    ``scenario`` (a name) replaces the file's ``scenario.name``; ``observation`` is the kind of
    the policy (the file holds the other observation fields). Raises ValueError naming the
    file or the bad parameter.
    """
    common = read_params_file(path)
    scen = group(common, 'scenario')
    base = get_scenario(scenario or scen.pop('name', 'oncoming'))
    scen.pop('name', None)
    out = {'scenario': build(ScenarioParams, scen, 'scenario', base)}
    for prefix, (node, cls) in SECTIONS.items():
        values = group(read_params_file(path, node), prefix)
        base = replace(cls(), kind=observation) if cls is ObservationParams else None
        out[prefix] = build(cls, values, prefix, base)
    return out
