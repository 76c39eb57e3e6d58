"""Message definitions of a bag: the ``ros2msg`` schema text and the RIHS01 hash of a type.

The schema text comes from rosbags' typestore of ROS 2 Jazzy (``generate_msgdef(type,
ros_version=2)``, what ``rosbags.rosbag2.Writer`` writes). A type the store lacks (a user's
package recorded with ``--all``), or whose installed definition is not the store's (their
RIHS01 hashes differ), is parsed from the installed ``<pkg>/msg/<Type>.msg`` files
(AMENT_PREFIX_PATH, then sys.prefix) with rosbags' ``.msg`` parser instead, so that the schema
always describes the bytes that the installed rclpy serializes.

How the text differs from rosbag2's, which copies the ``.msg`` files verbatim: no comments and
no default values, constants before the fields, dependencies named ``MSG: pkg/Type`` (rosbag2:
``pkg/msg/Type``), each once, depth first in field order. Fields, types, array bounds and
constants are the same, so the readers that parse the text (rosbags' AnyReader, mcap_ros2,
Foxglove) decode the same messages; the tests read every bag with the first two.

The ``type_description_hash`` of ``metadata.yaml`` is the hash that rosidl generated with the
installed type (``<pkg>/msg/<Type>.json``), as rosbag2 writes it; rosbags' ``hash_rihs01``
only where no ``.json`` is installed. rosbags hashes a ``char`` field as rosidl type 13, not as
the uint8 (3) that rosidl makes of it, so its hash is wrong for ``std_msgs/Char``,
``rmw_dds_common/Gid`` and the few types that hold one; the graph's types hash alike.
"""

import functools
import json
import os
import pathlib
import sys

from .common import BagError, error_text


def share_dirs():
    """Directories searched for ``<pkg>/msg/<Type>.msg``: AMENT_PREFIX_PATH, then sys.prefix."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    dirs = []
    for prefix in prefixes:
        share = pathlib.Path(prefix) / 'share'
        if share.is_dir() and share not in dirs:
            dirs.append(share)
    return dirs


def full_type_name(type_name):
    """Return ``pkg/msg/Type`` of ``pkg/msg/Type`` or ``pkg/Type``; BagError if malformed."""
    parts = str(type_name).split('/')
    if len(parts) == 3 and parts[1] == 'msg' and all(parts):
        return str(type_name)
    if len(parts) == 2 and all(parts):
        return f'{parts[0]}/msg/{parts[1]}'
    raise BagError(f'malformed message type name {type_name!r} (expected pkg/msg/Type)')


def _interface_file(type_name, suffix):
    pkg, _, name = full_type_name(type_name).split('/')
    for share in share_dirs():
        path = share / pkg / 'msg' / f'{name}{suffix}'
        if path.is_file():
            return path
    return None


def msg_file_text(type_name):
    """Return the text of the installed ``.msg`` file of ``type_name``; BagError if absent."""
    path = _interface_file(type_name, '.msg')
    if path is None:
        raise BagError(f'no .msg definition of {type_name} under '
                       f'{", ".join(str(d) for d in share_dirs())} (set AMENT_PREFIX_PATH)')
    return path.read_text()


def installed_hash(type_name):
    """Return the RIHS01 hash of ``type_name`` from its installed ``.json``, or ``''``."""
    path = _interface_file(type_name, '.json')
    if path is None:
        return ''
    try:
        hashes = json.loads(path.read_text()).get('type_hashes', [])
    except (OSError, ValueError):
        return ''
    name = full_type_name(type_name)
    return next((str(item.get('hash_string', '')) for item in hashes
                 if item.get('type_name') == name), '')


@functools.cache
def _jazzy_store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@functools.cache
def _installed_store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.EMPTY)


def _referenced_types(desc):
    """The message types a rosbags field description refers to (``pkg/msg/Type``)."""
    from rosbags.typesys.base import Nodetype

    kind, arg = desc
    if kind == Nodetype.NAME:
        yield arg
    elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        yield from _referenced_types(arg[0])


def _register_installed(store, type_name):
    """Parse the ``.msg`` files of ``type_name`` and of every type it uses into ``store``."""
    from rosbags.typesys import TypesysError, get_types_from_msg

    pending, parsed = [type_name], {}
    while pending:
        name = pending.pop()
        if name in parsed or name in store.fielddefs:
            continue
        try:
            types = get_types_from_msg(msg_file_text(name), name)
        except TypesysError as exc:
            raise BagError(f'cannot parse the .msg definition of {name}: '
                           f'{error_text(exc)}') from None
        parsed.update(types)
        pending.extend(dep for _, fields in types.values() for _, desc in fields
                       for dep in _referenced_types(desc))
    store.register(parsed)


def typestore_for(type_name):
    """Return a rosbags typestore that holds the installed definition of ``type_name``."""
    name = full_type_name(type_name)
    store = _jazzy_store()
    if name in store.fielddefs and installed_hash(name) in ('', store.hash_rihs01(name)):
        return store
    store = _installed_store()
    if name not in store.fielddefs:
        _register_installed(store, name)
    return store


def message_definition(type_name):
    """Return the ``ros2msg`` schema text of ``type_name``: its fields, then each dependency.

    Every type it depends on (recursively, each once) follows the type's own fields after a
    line of 80 ``=`` and a line ``MSG: pkg/Type``; see the module docstring.
    """
    name = full_type_name(type_name)
    return typestore_for(name).generate_msgdef(name, ros_version=2)[0]


def type_description_hash(type_name):
    """Return the RIHS01 type hash of ``type_name`` (``RIHS01_`` and 64 hex digits)."""
    name = full_type_name(type_name)
    return installed_hash(name) or typestore_for(name).hash_rihs01(name)
