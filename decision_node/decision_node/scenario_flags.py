"""The scenario flags of the command lines: ``--scenario-config FILE`` and ``--scenario-set``.

``highway-train``, ``highway-evaluate`` and the benches read a scenario file the same way: a
YAML mapping of ScenarioParams fields (ranges as ``[low, high]``, variants as a list of
mappings); a file that cannot be read or is not a mapping ends the command with a usage error
naming the file.
"""

import yaml


def read_scenario_config(parser, path):
    """The ScenarioParams fields of a ``--scenario-config`` file (None without one)."""
    if path is None:
        return None
    try:
        overrides = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        parser.error(f'{path}: {exc}')
    if not isinstance(overrides, dict):
        parser.error(f'{path}: expected a mapping of ScenarioParams fields')
    return overrides


def scenario_overrides(parser, args, loaded):
    """The scenario fields of ``--config``, then ``--scenario-config``, then ``--scenario-set``.

    ``loaded`` is the ``scenario_overrides`` of the ``--config`` file; each ``--scenario-set
    FIELD=VALUE`` reads VALUE as YAML.
    """
    overrides = dict(loaded or {})
    overrides.update(read_scenario_config(parser, args.scenario_config) or {})
    for item in args.scenario_set:
        key, sep, value = item.partition('=')
        if not sep or not key:
            parser.error(f'--scenario-set {item!r}: expected FIELD=VALUE')
        try:
            overrides[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            parser.error(f'--scenario-set {item!r}: {exc}')
    return overrides
