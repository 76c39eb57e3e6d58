"""Parameter dataclasses as ROS parameters, declared with their descriptions.

The dataclasses and their checks are ``highway_common.params``; this module declares them on a
node so that ``--ros-args -p prefix.field:=value`` and params files set them. No node applies
a parameter change at run time, so every parameter is declared read-only: a ``set_parameters``
call (``ros2 param set``) is refused with a reason that says so.
"""

import dataclasses

from rcl_interfaces.msg import ParameterDescriptor

from highway_common.params import build, coerce, field_docs
from highway_common.scenarios import ScenarioParams, get_scenario

READ_ONLY = ('read-only: set at start-up (params file or --ros-args -p); the node does not '
             'apply changes at run time')
"""The ``additional_constraints`` of every declared parameter."""


def descriptor_of(description):
    """The descriptor of a parameter: dynamically typed, read-only, with its description."""
    return ParameterDescriptor(description=description, dynamic_typing=True, read_only=True,
                               additional_constraints=READ_ONLY)


def declare_dataclass(node, cls, prefix, base=None, skip=()):
    """Declare every field of ``cls`` as the ROS parameter ``prefix.field``; return the instance.

    Defaults come from ``base`` (default ``cls()``), descriptions from the fields' docstrings;
    the fields in ``skip`` keep the value of ``base`` and are not declared.
    Parameters are dynamically typed so that ``-p prefix.x_m:=2`` works for a float field;
    the value is converted and checked by :func:`highway_common.params.build`, which raises
    ValueError naming the parameter. Every parameter is read-only (:func:`descriptor_of`).
    """
    base = base if base is not None else cls()
    docs = field_docs(cls)
    values = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        name = f'{prefix}.{f.name}'
        descriptor = descriptor_of(docs.get(f.name, ''))
        value = node.declare_parameter(name, getattr(base, f.name), descriptor).value
        values[f.name] = value
    return build(cls, values, prefix, base)


def declare_value(node, name, default, description):
    """Declare one plain parameter and return its value, converted like the dataclass fields."""
    descriptor = descriptor_of(description)
    value = node.declare_parameter(name, default, descriptor).value
    return coerce(value, default, name)


def declare_scenario(node):
    """Declare ``scenario.name`` and every other ScenarioParams field; return the params.

    ``scenario.name`` (overtake, oncoming, highway or mixed) picks the base scenario; the
    other ``scenario.*`` parameters override its fields (a range as a 2-item array:
    ``-p scenario.n_lanes:=[3,4]``). A mixture's variants are its base's.
    """
    name = declare_value(node, 'scenario.name', 'oncoming',
                         'Base scenario: overtake, oncoming, highway or mixed; the other '
                         'scenario.* parameters override its fields.')
    return declare_dataclass(node, ScenarioParams, 'scenario', get_scenario(name),
                             skip=('name', 'variants', 'variant_weights'))
