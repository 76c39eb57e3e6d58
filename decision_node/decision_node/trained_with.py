"""What a policy file says about how it was trained, read without torch (for ``highway-run``).

``highway-run`` starts the planner and the simulator as separate nodes; for a policy trained
with another path end or traffic model it passes them those parameters. Reading them from the
file's safetensors header (JSON) needs no torch and no numba, so starting a run costs nothing
extra.
"""

import json
import pathlib

POLICY_DIR = pathlib.Path(__file__).resolve().parent / 'policies'
"""Where the shipped policies live: ``<scenario>-<observation>.safetensors`` + ``.json``."""

NODE_PARAMETERS = {'end_condition': ('trajectory_planner', 'planner.end_condition'),
                   'traffic_model': ('highway_sim', 'idm.model')}
"""Training-config field -> (node, ROS parameter) that must match it."""


def training_config(name_or_path):
    """The training config (a dict) of a shipped policy name or checkpoint path; {} if none.

    A file that cannot be read gives {}: the ``dqn_policy`` node that loads it reports why.
    """
    path = pathlib.Path(name_or_path)
    if path.suffix != '.safetensors' and not path.exists():
        path = POLICY_DIR / f'{name_or_path}.safetensors'
    try:
        with open(path, 'rb') as f:
            header = json.loads(f.read(int.from_bytes(f.read(8), 'little')))
        config = json.loads(header.get('__metadata__', {}).get('config', '{}'))
    except (OSError, ValueError, AttributeError, OverflowError, MemoryError):
        return {}
    return config if isinstance(config, dict) else {}


def trained_node_parameters(name_or_path):
    """``{node: {parameter: value}}`` for the fields the policy's config sets.

    A field the config lacks (an older checkpoint) gives no parameter, so the node keeps its
    default, today's behaviour. ``''`` (the node's default policy, a shipped one, all trained
    with the defaults) gives none either.
    """
    out = {node: {} for node, _ in NODE_PARAMETERS.values()}
    config = training_config(name_or_path) if name_or_path else {}
    for key, (node, parameter) in NODE_PARAMETERS.items():
        if key in config:
            out[node][parameter] = config[key]
    return out
