"""What the writer and the reader share: the bag's constants, records, QoS form and errors."""

from collections import namedtuple
from dataclasses import dataclass, field
import pathlib
import zlib

import yaml

BAG_VERSION = 9
"""rosbag2 metadata version written (Jazzy)."""

STORAGE_ID = 'mcap'
MCAP_PROFILE = 'ros2'
MCAP_MAGIC = b'\x89MCAP0\r\n'
ROS_DISTRO = 'jazzy'
LIBRARY = 'highway_bringup.rosbag'
COMPRESSIONS = ('none', 'zstd', 'lz4')
"""Chunk compressions the writer offers."""

DEFAULT_CHUNK_SIZE_BYTES = 768 * 1024
"""Uncompressed chunk size that closes a chunk (rosbag2's MCAP default)."""

INFINITE_NS = 2 ** 63 - 1
"""An infinite QoS duration (deadline, lifespan, lease), as rmw reports it [ns]."""

Message = namedtuple('Message', 'topic type log_time_ns publish_time_ns data')
Message.__doc__ = """A recorded message: topic, type name, log and publish time [ns], CDR bytes."""

TopicInfo = namedtuple('TopicInfo', 'name type count offered_qos_profiles')
TopicInfo.__doc__ = """A topic of a bag: name, type, message count, offered QoS (list of dicts)."""


class BagError(Exception):
    """A bag that cannot be written or read; the message is one line meant for the user."""


@dataclass
class FileIndex:
    """What the reader knows of one MCAP file before it reads a message.

    ``schemas`` and ``channels`` map record ids to mcap's records; ``counts`` maps a channel id
    to its number of messages. ``records`` is None for a complete file (messages are read
    through its summary's indexes), else the (offset, length) of every readable top-level
    record of an unfinished file (:mod:`highway_bringup.rosbag.scan`).
    """

    path: pathlib.Path
    size: int
    schemas: dict
    channels: dict
    counts: dict
    start_ns: int | None
    end_ns: int | None
    chunks: int
    compression: list
    records: list | None = field(default=None)

    @property
    def complete(self):
        """Whether the file has its summary and footer."""
        return self.records is None


def normalize_topic(name):
    """Return the absolute form of a topic name (``ego/odometry`` -> ``/ego/odometry``)."""
    name = str(name).strip()
    return name if name.startswith('/') else '/' + name


def _duration(ns):
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def qos_profile(reliability='reliable', durability='volatile', history='keep_last', depth=10,
                deadline_ns=INFINITE_NS, lifespan_ns=INFINITE_NS, liveliness='automatic',
                liveliness_lease_duration_ns=INFINITE_NS,
                avoid_ros_namespace_conventions=False):
    """Return one offered QoS profile in the form of rosbag2's metadata version 9.

    The defaults are the interface QoS of docs/interfaces.md: reliable, volatile, keep-last 10,
    infinite deadline, lifespan and lease (``INFINITE_NS``), automatic liveliness.
    """
    return {'history': str(history).lower(), 'depth': int(depth),
            'reliability': str(reliability).lower(), 'durability': str(durability).lower(),
            'deadline': _duration(deadline_ns), 'lifespan': _duration(lifespan_ns),
            'liveliness': str(liveliness).lower(),
            'liveliness_lease_duration': _duration(liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions)}


INTERFACE_QOS = qos_profile()
"""The QoS every topic of the node graph offers (docs/interfaces.md)."""


def dump_yaml(data):
    """YAML text of ``data`` in block style, keys in insertion order, no final newline."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False).rstrip('\n')


def error_text(exc):
    """One line of at most 200 characters that says what ``exc`` is about."""
    text = ' '.join(str(exc).split()) or type(exc).__name__
    return text[:200]


def read_errors():
    """The exceptions that a damaged file raises in mcap, its decompressors and struct."""
    import struct

    from mcap.exceptions import McapError

    errors = [McapError, ValueError, KeyError, IndexError, EOFError, OSError, UnicodeError,
              struct.error, zlib.error, RuntimeError, MemoryError]
    try:
        import zstandard
        errors.append(zstandard.ZstdError)
    except ImportError:
        pass
    return tuple(errors)
