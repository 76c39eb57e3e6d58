"""Parameter dataclasses as ROS parameters and YAML: documentation, typing, errors by name.

Every core has one frozen dataclass of parameters with a docstring under each field. This
module reads those docstrings (so that a node can declare each field as a ROS parameter with
its description), builds a dataclass from plain values with a type check that names the bad
field, and reads the project's ROS-format params YAML (``highway_bringup/config/highway.yaml``)
for the in-process tools, so that nodes and CLIs share one file. No ROS import.
"""

import ast
import dataclasses
import functools
import inspect
import math
import pathlib
import textwrap

import yaml


@functools.cache
def field_docs(cls):
    """Return {field name: docstring} of a dataclass whose fields carry attribute docstrings."""
    docs = {}
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return docs
    body = ast.parse(source).body[0].body
    for node, following in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)):
            docs[node.target.id] = ' '.join(following.value.value.split())
    return docs


def coerce(value, default, name):
    """Return ``value`` converted to the type of ``default``, or raise naming ``name``.

    Integers are accepted for float fields (YAML and ``-p x:=2`` give ints); bools are never
    taken for numbers, and floats for int fields only when integral.
    """
    kind = type(default)
    if kind is bool:
        if isinstance(value, bool):
            return value
    elif kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif kind is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = float(value)
            if math.isfinite(value):
                return value
            raise ValueError(f'{name} must be finite, got {value!r}')
    elif kind is str:
        if isinstance(value, str):
            return value
    else:
        return value
    raise ValueError(f'{name} must be {kind.__name__}, got {value!r} ({type(value).__name__})')


def build(cls, values, prefix, base=None):
    """Build ``cls`` from ``base`` (default: its defaults) with ``values`` (a dict) applied.

    Unknown keys and wrongly typed values raise ValueError naming ``prefix.key``; so do the
    dataclass's own checks (``__post_init__``).
    """
    base = base if base is not None else cls()
    known = {f.name for f in dataclasses.fields(cls)}
    changes = {}
    for key, value in (values or {}).items():
        if key not in known:
            raise ValueError(f'unknown parameter {prefix}.{key}; known: '
                             f'{", ".join(sorted(known))}')
        default = getattr(base, key)
        if key in getattr(cls, 'RANGE_FIELDS', ()) and isinstance(value, (list, tuple)):
            # A range (low, high): each bound has the field's type.
            scalar = default[0] if isinstance(default, tuple) else default
            changes[key] = tuple(coerce(v, scalar, f'{prefix}.{key}') for v in value)
        elif isinstance(default, tuple) and not isinstance(value, (list, tuple)):
            changes[key] = coerce(value, default[0], f'{prefix}.{key}')
        else:
            changes[key] = coerce(value, default, f'{prefix}.{key}')
    try:
        return dataclasses.replace(base, **changes)
    except (TypeError, ValueError) as exc:
        # The dataclass names its fields Class.field; the user knows them as prefix.field.
        raise ValueError(str(exc).replace(f'{cls.__name__}.', f'{prefix}.')) from None


def flatten(mapping, prefix=''):
    """Flatten nested dicts to dotted keys, as ROS does with a params YAML."""
    out = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def read_params_file(path, node_name=None):
    """Return the dotted parameters of a ROS params YAML that apply to ``node_name``.

    The ``/**`` section applies to every node; a section named after the node (with or
    without a leading slash) overrides it. ``node_name=None`` returns ``/**`` only.
    """
    path = pathlib.Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f'cannot read params file {path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise ValueError(f'params file {path} is not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise ValueError(f'params file {path} must map node names to ros__parameters')
    sections = ['/**'] + ([node_name, '/' + node_name] if node_name else [])
    params = {}
    for section in sections:
        block = data.get(section)
        if block is None:
            continue
        if not isinstance(block, dict) or not isinstance(block.get('ros__parameters'), dict):
            raise ValueError(f'params file {path}: section {section!r} needs ros__parameters')
        params.update(flatten(block['ros__parameters']))
    return params


def group(params, prefix):
    """Return the sub-dict of dotted ``params`` under ``prefix.`` with the prefix removed."""
    head = prefix + '.'
    return {k[len(head):]: v for k, v in params.items() if k.startswith(head)}
