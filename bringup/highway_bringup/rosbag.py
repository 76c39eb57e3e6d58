"""rosbag2 bags in MCAP storage: a writer from raw CDR bytes and a reader, without rclpy.

A bag is what ``ros2 bag record -s mcap`` (Jazzy) writes: a directory ``NAME/`` with

- ``metadata.yaml``: ``rosbag2_bagfile_information`` version 9, storage identifier ``mcap``,
  per-topic message counts, the offered QoS profiles of each topic's publishers (version 9
  form: a list of mappings with lower-case policy names), starting time, duration, the file
  list and ``ros_distro: jazzy``;
- ``NAME_0.mcap``: profile ``ros2``; one ``ros2msg`` schema per message type, assembled from
  the installed ``.msg`` files (the type's own definition first, then each dependency after a
  line of 80 ``=`` and a ``MSG: pkg/msg/Type`` line); one channel per topic (message encoding
  ``cdr``, metadata ``offered_qos_profiles`` as a YAML string and ``topic_type_hash``);
  messages in chunks (optionally zstd or lz4 compressed) with message indexes, a summary
  section (schemas, channels, statistics, chunk indexes) and a ``rosbag2`` metadata record
  holding the serialized metadata, as rosbag2 writes it.

Messages are written from the CDR bytes that rclpy's ``serialize_message`` returns or that a
``raw=True`` subscription hands over, so recording never deserializes.

What a crash leaves behind
--------------------------
The writer keeps the open chunk in memory and writes each chunk, when it is full or when
:meth:`BagWriter.flush` is called (the recorder does so every second), with one unbuffered
``write`` straight to the file. ``metadata.yaml`` and the MCAP summary and footer are written
only by :meth:`BagWriter.close`. A recorder killed with SIGKILL (or a power cut after the page
cache was written out) therefore leaves the directory with an ``.mcap`` file that has a header,
complete chunks, perhaps a partial last record, and no summary, footer or ``metadata.yaml``;
the messages of the chunk that was open are lost (at most one flush interval of data).
:class:`BagReader` refuses such a bag with a :class:`BagError` that says so (other tools,
``rosbags`` included, refuse it too). ``BagReader(path, recover=True)`` reads it anyway: it
scans the file record by record and yields every message up to the last complete chunk (a chunk
is complete when all its bytes are present and its CRC matches), and ``highway-bag reindex``
rewrites such a bag into a complete one (like ``ros2 bag reindex``). A file cut anywhere,
whether by a crash or by a copy that stopped early, behaves the same way.

Corruption inside a chunk is caught by the chunk's CRC (or by the decompressor) when that chunk
is read: the iteration raises :class:`BagError` naming the chunk's offset. A damaged header,
footer or summary is caught when the bag is opened. Every error of this module is a
:class:`BagError` whose message is one line.
"""

from collections import namedtuple
from io import BytesIO
import json
import os
import pathlib
import re
import sys
import time
import zlib

import yaml

BAG_VERSION = 9
"""rosbag2 metadata version written (Jazzy)."""

STORAGE_ID = 'mcap'
MCAP_PROFILE = 'ros2'
ROS_DISTRO = 'jazzy'
LIBRARY = 'highway_bringup.rosbag'
COMPRESSIONS = ('none', 'zstd', 'lz4')
"""Chunk compressions the writer offers."""

DEFAULT_CHUNK_SIZE_BYTES = 768 * 1024
"""Uncompressed chunk size that closes a chunk (rosbag2's MCAP default)."""

INFINITE_NS = 2 ** 63 - 1
"""An infinite QoS duration (deadline, lifespan, lease), as rmw reports it [ns]."""

SEPARATOR = '=' * 80
PRIMITIVE_TYPES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'))

Message = namedtuple('Message', 'topic type log_time_ns publish_time_ns data')
Message.__doc__ = """A recorded message: topic, type name, log and publish time [ns], CDR bytes."""

TopicInfo = namedtuple('TopicInfo', 'name type count offered_qos_profiles')
TopicInfo.__doc__ = """A topic of a bag: name, type, message count, offered QoS (list of dicts)."""


class BagError(Exception):
    """A bag that cannot be written or read; the message is one line meant for the user."""


def normalize_topic(name):
    """Return the absolute form of a topic name (``ego/odometry`` -> ``/ego/odometry``)."""
    name = str(name).strip()
    return name if name.startswith('/') else '/' + name


# -- QoS profiles -----------------------------------------------------------------------------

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


# -- message definitions ----------------------------------------------------------------------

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


def split_type_name(type_name):
    """Split ``pkg/msg/Type`` (or ``pkg/Type``) into ``(pkg, Type)``; BagError if malformed."""
    parts = str(type_name).split('/')
    if len(parts) == 3 and parts[1] == 'msg' and all(parts):
        return parts[0], parts[2]
    if len(parts) == 2 and all(parts):
        return parts[0], parts[1]
    raise BagError(f'malformed message type name {type_name!r} (expected pkg/msg/Type)')


def _interface_file(type_name, suffix):
    pkg, name = split_type_name(type_name)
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


def _field_types(pkg, text):
    """Yield the complex field types (``pkg/msg/Type``) a .msg text refers to, in order."""
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        token = line.split()[0]
        if len(line.split()) >= 2 and '=' in line.split(None, 1)[1].split()[0]:
            continue                                   # a constant: NAME=value
        base = re.sub(r'\[.*\]$', '', token)           # arrays: T[], T[N], T[<=N]
        base = base.split('<=', 1)[0]                  # bounded strings: string<=N
        if base in PRIMITIVE_TYPES:
            continue
        if '/' in base:
            dep_pkg, dep_name = base.split('/')[0], base.split('/')[-1]
        else:
            dep_pkg, dep_name = pkg, base
        yield f'{dep_pkg}/msg/{dep_name}'


def message_definition(type_name):
    """Return the complete ``ros2msg`` definition of ``type_name`` as rosbag2 stores it.

    The type's own ``.msg`` text comes first; every type it depends on (recursively, each once)
    follows after a line of 80 ``=`` and a line ``MSG: pkg/msg/Type``.
    """
    pkg, name = split_type_name(type_name)
    root = f'{pkg}/msg/{name}'
    parts = [msg_file_text(root).rstrip('\n')]
    seen, queue = {root}, [root]
    while queue:
        current = queue.pop(0)
        text = msg_file_text(current)
        for dep in _field_types(split_type_name(current)[0], text):
            if dep in seen:
                continue
            seen.add(dep)
            queue.append(dep)
            parts.append(f'{SEPARATOR}\nMSG: {dep}\n{msg_file_text(dep).rstrip(chr(10))}')
    return '\n'.join(parts) + '\n'


def type_description_hash(type_name):
    """Return the RIHS01 type hash of ``type_name`` from its installed ``.json``, or ``''``."""
    path = _interface_file(type_name, '.json')
    if path is None:
        return ''
    try:
        hashes = json.loads(path.read_text()).get('type_hashes', [])
    except (OSError, ValueError):
        return ''
    pkg, name = split_type_name(type_name)
    for item in hashes:
        if item.get('type_name') == f'{pkg}/msg/{name}':
            return str(item.get('hash_string', ''))
    return ''


# -- writer -----------------------------------------------------------------------------------

class _UnbufferedFile:
    """A write-only file whose every ``write`` goes to the OS at once (no user-space buffer).

    The mcap writer hands over a whole chunk (or the summary) per ``write``, so this costs no
    extra system calls, and a killed process loses nothing that the writer has written.
    """

    def __init__(self, path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data):
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self):
        return self._pos

    def flush(self):
        pass

    def close(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class BagWriter:
    """Write a rosbag2 bag directory (metadata version 9, one MCAP file) from raw CDR bytes.

    ``path`` is the bag directory; it must not exist or be empty. ``compression`` is the chunk
    compression: ``none``, ``zstd`` or ``lz4``. A chunk is closed when its uncompressed size
    passes ``chunk_size_bytes`` or on :meth:`flush`. Use as a context manager or call
    :meth:`close`; see the module docstring for what a crash leaves behind.
    """

    def __init__(self, path, compression='zstd', chunk_size_bytes=DEFAULT_CHUNK_SIZE_BYTES):
        from mcap.writer import CompressionType, Writer

        if compression not in COMPRESSIONS:
            raise BagError(f'unknown compression {compression!r}; choose one of '
                           f'{", ".join(COMPRESSIONS)}')
        self.path = pathlib.Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f'{self.path} already exists; choose a new bag directory')
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f'cannot create bag directory {self.path}: {exc.strerror}') from None
        self.compression = compression
        self.file_name = f'{self.path.name}_0.mcap'
        self._file = _UnbufferedFile(self.path / self.file_name)
        kind = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
                'lz4': CompressionType.LZ4}[compression]
        self._mcap = Writer(self._file, chunk_size=int(chunk_size_bytes), compression=kind)
        self._mcap.start(profile=MCAP_PROFILE, library=LIBRARY)
        self._schemas = {}          # type name -> schema id
        self._topics = {}           # topic -> dict(channel, type, count, qos, sequence)
        self._start_ns = None
        self._end_ns = None
        self.message_count = 0
        self.closed = False

    def __enter__(self):
        """Return the writer."""
        return self

    def __exit__(self, *exc):
        """Close the bag (summary, footer, metadata.yaml)."""
        self.close()

    @property
    def topics(self):
        """Dict topic -> TopicInfo of the topics added so far."""
        return {name: TopicInfo(name, t['type'], t['count'], list(t['qos']))
                for name, t in self._topics.items()}

    def add_topic(self, topic, type_name, offered_qos_profiles=None):
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type``); returns the topic name.

        ``offered_qos_profiles`` is the list of the publishers' profiles (see
        :func:`qos_profile`; default: the interface QoS). Adding a topic again with the same
        type is a no-op; with another type it is a BagError.
        """
        topic = normalize_topic(topic)
        pkg, name = split_type_name(type_name)
        type_name = f'{pkg}/msg/{name}'
        known = self._topics.get(topic)
        if known is not None:
            if known['type'] != type_name:
                raise BagError(f'topic {topic} is already recorded as {known["type"]}, '
                               f'not {type_name}')
            return topic
        profiles = list(offered_qos_profiles) if offered_qos_profiles else [dict(INTERFACE_QOS)]
        if type_name not in self._schemas:
            self._schemas[type_name] = self._mcap.register_schema(
                name=type_name, encoding='ros2msg',
                data=message_definition(type_name).encode())
        metadata = {'offered_qos_profiles': _dump_yaml(profiles),
                    'topic_type_hash': type_description_hash(type_name)}
        channel = self._mcap.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata=metadata)
        self._topics[topic] = {'channel': channel, 'type': type_name, 'count': 0,
                               'qos': profiles, 'sequence': 0}
        return topic

    def add_offered_qos(self, topic, profiles):
        """Add publishers' profiles seen later to a topic's metadata (written at close)."""
        entry = self._topics[normalize_topic(topic)]
        for profile in profiles:
            if profile not in entry['qos']:
                entry['qos'].append(profile)

    def write(self, topic, data, log_time_ns, publish_time_ns=None):
        """Append one message: CDR bytes ``data`` received at ``log_time_ns`` [ns since epoch].

        ``publish_time_ns`` (default: the log time) is the sender's time stamp if known.
        """
        entry = self._topics.get(topic)
        if entry is None:
            entry = self._topics.get(normalize_topic(topic))
            if entry is None:
                raise BagError(f'topic {topic} was not added to the bag')
        log_time_ns = int(log_time_ns)
        self._mcap.add_message(
            channel_id=entry['channel'], log_time=log_time_ns, data=bytes(data),
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=entry['sequence'])
        entry['sequence'] += 1
        entry['count'] += 1
        self.message_count += 1
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if self._end_ns is None or log_time_ns > self._end_ns:
            self._end_ns = log_time_ns

    def flush(self):
        """Close the open chunk (if it holds messages) and hand it to the OS."""
        self._mcap.flush()

    def metadata(self):
        """Return the ``metadata.yaml`` content (a dict) of the messages written so far."""
        start = self._start_ns if self._start_ns is not None else 0
        duration = (self._end_ns - self._start_ns) if self._start_ns is not None else 0
        topics = [{'topic_metadata': {'name': name, 'type': t['type'],
                                      'serialization_format': 'cdr',
                                      'offered_qos_profiles': t['qos'],
                                      'type_description_hash':
                                          type_description_hash(t['type'])},
                   'message_count': t['count']}
                  for name, t in self._topics.items()]
        info = {'version': BAG_VERSION, 'storage_identifier': STORAGE_ID,
                'duration': {'nanoseconds': duration},
                'starting_time': {'nanoseconds_since_epoch': start},
                'message_count': self.message_count,
                'topics_with_message_count': topics,
                'compression_format': '', 'compression_mode': '',
                'relative_file_paths': [self.file_name],
                'files': [{'path': self.file_name,
                           'starting_time': {'nanoseconds_since_epoch': start},
                           'duration': {'nanoseconds': duration},
                           'message_count': self.message_count}],
                'custom_data': {'mcap_chunk_compression': self.compression},
                'ros_distro': ROS_DISTRO}
        return {'rosbag2_bagfile_information': info}

    def close(self):
        """Finish the MCAP file (last chunk, summary, footer) and write ``metadata.yaml``."""
        if self.closed:
            return
        self.closed = True
        meta = self.metadata()
        try:
            self._mcap.add_metadata('rosbag2', {
                'serialized_metadata': _dump_yaml(meta['rosbag2_bagfile_information'])})
            self._mcap.finish()
        finally:
            self._file.close()
        tmp = self.path / 'metadata.yaml.tmp'
        tmp.write_text(_dump_yaml(meta) + '\n')
        os.replace(tmp, self.path / 'metadata.yaml')


def _dump_yaml(data):
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False).rstrip('\n')


# -- reader -----------------------------------------------------------------------------------

def _mcap_error_text(exc):
    text = ' '.join(str(exc).split()) or type(exc).__name__
    return text[:200]


def _read_errors():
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


class BagReader:
    """Read a rosbag2 MCAP bag: a bag directory (``metadata.yaml`` + ``.mcap``) or a bare file.

    ``topics``: dict name -> :class:`TopicInfo`; ``messages(topics)`` iterates
    :class:`Message` tuples in log-time order; ``decode(message)`` returns the message decoded
    with mcap_ros2 (attribute access like the ROS message). With ``recover=True`` an unfinished
    bag (no ``metadata.yaml``, or an ``.mcap`` without summary: a killed recorder or a cut
    file) is read up to its last complete chunk and ``recovered`` is True. Every failure is a
    :class:`BagError`.
    """

    def __init__(self, path, recover=False):
        self.path = pathlib.Path(path)
        self.recover = recover
        self.recovered = False
        self.metadata = None
        self.files = self._resolve_files()
        self._decoders = {}
        self._sources = [self._open_file(f) for f in self.files]
        self.topics = self._merge_topics()

    def __enter__(self):
        """Return the reader."""
        return self

    def __exit__(self, *exc):
        """Nothing to release (files are opened per iteration)."""

    # Opening -------------------------------------------------------------------------------

    def _resolve_files(self):
        path = self.path
        if not path.exists():
            raise BagError(f'{path}: no such bag (neither a bag directory nor an .mcap file)')
        if path.is_file():
            return [path]
        meta_path = path / 'metadata.yaml'
        if not meta_path.exists():
            mcaps = sorted(path.glob('*.mcap'))
            if not mcaps:
                raise BagError(f'{path}: not a bag (no metadata.yaml and no .mcap file)')
            if not self.recover:
                raise BagError(f'{path}: unfinished bag (no metadata.yaml: the recorder was '
                               'killed?); recover it with: highway-bag reindex ' + str(path))
            self.recovered = True
            return mcaps
        try:
            meta = yaml.safe_load(meta_path.read_text())
            info = meta['rosbag2_bagfile_information']
            version = int(info['version'])
            storage = info['storage_identifier']
            names = list(info['relative_file_paths'])
        except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
            raise BagError(f'{meta_path}: not rosbag2 metadata ({_mcap_error_text(exc)})') \
                from None
        if version > BAG_VERSION:
            raise BagError(f'{meta_path}: rosbag2 version {version} is newer than the '
                           f'supported {BAG_VERSION}')
        if storage != STORAGE_ID:
            raise BagError(f'{path}: storage {storage!r} is not supported (only mcap bags)')
        if (info.get('compression_mode') or 'none').lower() not in ('', 'none'):
            raise BagError(f'{path}: rosbag2 {info.get("compression_mode")} compression is '
                           'not supported (chunk compression is)')
        files = [path / pathlib.PurePath(n).name for n in names]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f'{path}: files of metadata.yaml are missing: {", ".join(missing)}')
        self.metadata = info
        return files

    def _open_file(self, path):
        from mcap.reader import SeekingReader

        size = path.stat().st_size
        if size == 0:
            raise BagError(f'{path}: empty file')
        try:
            with open(path, 'rb') as f:
                magic = f.read(8)
                if magic != b'\x89MCAP0\r\n':
                    raise BagError(f'{path}: not an MCAP file (bad magic)')
                f.seek(0)
                reader = SeekingReader(f)
                header = reader.get_header()
                summary = None
                if size >= 8 + 9 + 29 + 8:
                    try:
                        f.seek(-8, os.SEEK_END)
                        if f.read(8) == b'\x89MCAP0\r\n':
                            summary = reader.get_summary()
                    except _read_errors() as exc:
                        raise BagError(f'{path}: corrupt MCAP summary or footer '
                                       f'({_mcap_error_text(exc)})') from None
                complete = summary is not None
        except BagError:
            raise
        except _read_errors() as exc:
            raise BagError(f'{path}: corrupt MCAP header ({_mcap_error_text(exc)})') from None
        if header.profile != MCAP_PROFILE:
            raise BagError(f'{path}: foreign bag: MCAP profile {header.profile!r}, not a ROS 2 '
                           'bag (profile ros2)')
        if complete and summary.statistics is None:
            source = self._scan(path, size)          # a valid file without statistics
        elif complete:
            source = {'path': path, 'summary': summary, 'schemas': summary.schemas,
                      'channels': summary.channels, 'complete': True, 'size': size,
                      'library': header.library}
            stats = summary.statistics
            source['counts'] = dict(stats.channel_message_counts)
            source['start_ns'] = stats.message_start_time if stats.message_count else None
            source['end_ns'] = stats.message_end_time if stats.message_count else None
            source['chunks'] = len(summary.chunk_indexes)
            source['compression'] = sorted({c.compression or 'none'
                                            for c in summary.chunk_indexes})
        else:
            if not self.recover:
                raise BagError(f'{path}: truncated MCAP file (no summary or footer: the '
                               'recorder was killed or the copy is incomplete); recover it '
                               'with: highway-bag reindex ' + str(self.path))
            self.recovered = True
            source = self._scan(path, size)
        for channel in source['channels'].values():
            if channel.message_encoding != 'cdr':
                raise BagError(f'{path}: foreign bag: topic {channel.topic} is encoded as '
                               f'{channel.message_encoding!r}, not cdr')
        return source

    def _scan(self, path, size):
        """Read an unfinished file record by record, up to its last complete record."""
        from mcap.records import Channel, Chunk, Schema
        from mcap.records import Message as McapMessage
        from mcap.stream_reader import StreamReader

        schemas, channels, counts = {}, {}, {}
        chunks, compression, offsets = 0, set(), []
        start = end = None
        with open(path, 'rb') as f:
            f.seek(8)
            while True:
                offset = f.tell()
                head = f.read(9)
                if len(head) < 9:
                    break
                length = int.from_bytes(head[1:], 'little')
                if offset + 9 + length > size:
                    break                                   # the cut-off last record
                body = f.read(length)
                try:
                    records = list(_records_of(StreamReader, head + body))
                except _read_errors():
                    break                                   # a damaged last record
                for record in records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, McapMessage):
                        counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                        t = record.log_time
                        start = t if start is None else min(start, t)
                        end = t if end is None else max(end, t)
                if head[0] == 0x06:                         # a chunk
                    chunks += 1
                    chunk = next(r for r in _records_of(StreamReader, head + body, True)
                                 if isinstance(r, Chunk))
                    compression.add(chunk.compression or 'none')
                if records or head[0] != 0x06:
                    offsets.append((offset, 9 + length))
        return {'path': path, 'summary': None, 'schemas': schemas, 'channels': channels,
                'complete': False, 'size': size, 'counts': counts, 'start_ns': start,
                'end_ns': end, 'chunks': chunks, 'compression': sorted(compression),
                'records': offsets, 'library': ''}

    def _merge_topics(self):
        topics = {}
        meta_qos = {}
        if self.metadata:
            for item in self.metadata.get('topics_with_message_count') or []:
                tm = item.get('topic_metadata', {})
                qos = tm.get('offered_qos_profiles') or []
                if isinstance(qos, str):
                    qos = yaml.safe_load(qos) or []
                meta_qos[tm.get('name')] = qos
        for source in self._sources:
            for cid, channel in source['channels'].items():
                schema = source['schemas'].get(channel.schema_id)
                type_name = schema.name if schema is not None else ''
                count = source['counts'].get(cid, 0)
                qos = meta_qos.get(channel.topic)
                if qos is None:
                    try:
                        qos = yaml.safe_load(channel.metadata.get('offered_qos_profiles', '')
                                             or '[]') or []
                    except yaml.YAMLError:
                        qos = []
                old = topics.get(channel.topic)
                if old is not None:
                    count += old.count
                topics[channel.topic] = TopicInfo(channel.topic, type_name, count, qos)
        return topics

    # Summary figures -----------------------------------------------------------------------

    @property
    def message_count(self):
        """Number of messages (readable messages for a recovered bag)."""
        return sum(t.count for t in self.topics.values())

    @property
    def start_ns(self):
        """Log time of the first message [ns], or None for an empty bag."""
        values = [s['start_ns'] for s in self._sources if s['start_ns'] is not None]
        return min(values) if values else None

    @property
    def end_ns(self):
        """Log time of the last message [ns], or None for an empty bag."""
        values = [s['end_ns'] for s in self._sources if s['end_ns'] is not None]
        return max(values) if values else None

    @property
    def duration_ns(self):
        """Time from the first to the last message [ns] (0 for an empty bag)."""
        return 0 if self.start_ns is None else self.end_ns - self.start_ns

    @property
    def size_bytes(self):
        """Total size of the bag's MCAP files [bytes]."""
        return sum(s['size'] for s in self._sources)

    @property
    def chunk_count(self):
        """Number of (complete) chunks."""
        return sum(s['chunks'] for s in self._sources)

    @property
    def compression(self):
        """Chunk compressions used (``none``, ``zstd``, ``lz4``), sorted."""
        return sorted({c for s in self._sources for c in s['compression']})

    # Messages ------------------------------------------------------------------------------

    def check_topics(self, topics):
        """Return the absolute names of ``topics``; BagError naming an unknown one."""
        if topics is None:
            return None
        names = [normalize_topic(t) for t in topics]
        unknown = [t for t in names if t not in self.topics]
        if unknown:
            have = ', '.join(sorted(self.topics)) or 'none'
            raise BagError(f'{self.path}: unknown topic {unknown[0]} (the bag has: {have})')
        return names

    def messages(self, topics=None):
        """Yield :class:`Message` tuples of ``topics`` (default: all) in log-time order."""
        names = self.check_topics(topics)
        for source in self._sources:
            if source['complete']:
                yield from self._messages_indexed(source, names)
            else:
                yield from self._messages_scanned(source, names)

    def _message(self, source, channel, record):
        schema = source['schemas'].get(channel.schema_id)
        return Message(channel.topic, schema.name if schema else '', record.log_time,
                       record.publish_time, bytes(record.data))

    def _messages_indexed(self, source, names):
        from mcap.reader import SeekingReader

        with open(source['path'], 'rb') as f:
            reader = SeekingReader(f, validate_crcs=True)
            it = reader.iter_messages(topics=names, log_time_order=True)
            while True:
                try:
                    _, channel, record = next(it)
                except StopIteration:
                    return
                except _read_errors() as exc:
                    raise BagError(f'{source["path"]}: corrupt chunk '
                                   f'({_mcap_error_text(exc)})') from None
                yield self._message(source, channel, record)

    def _messages_scanned(self, source, names):
        from mcap.records import Message as McapMessage
        from mcap.stream_reader import StreamReader

        channels = source['channels']
        pending = []
        with open(source['path'], 'rb') as f:
            for offset, length in source['records']:
                f.seek(offset)
                for record in _records_of(StreamReader, f.read(length)):
                    if isinstance(record, McapMessage):
                        channel = channels.get(record.channel_id)
                        if channel is not None and (names is None or channel.topic in names):
                            pending.append(self._message(source, channel, record))
        pending.sort(key=lambda m: m.log_time_ns)
        yield from pending

    def decode(self, message):
        """Decode a :class:`Message` with mcap_ros2 (ros2msg schema); BagError if impossible."""
        decoder = self._decoders.get(message.type)
        if decoder is None:
            decoder = self._decoder_for(message.type)
        try:
            return decoder(message.data)
        except Exception as exc:   # the CDR decoder raises many kinds
            raise BagError(f'cannot decode a {message.type} message on {message.topic}: '
                           f'{_mcap_error_text(exc)}') from None

    def _decoder_for(self, type_name):
        from mcap_ros2.decoder import DecoderFactory

        schema = next((s for src in self._sources for s in src['schemas'].values()
                       if s.name == type_name), None)
        if schema is None or schema.encoding != 'ros2msg':
            raise BagError(f'{self.path}: no ros2msg schema for {type_name}')
        try:
            decoder = DecoderFactory().decoder_for('cdr', schema)
        except Exception as exc:
            raise BagError(f'{self.path}: unusable schema {type_name}: '
                           f'{_mcap_error_text(exc)}') from None
        self._decoders[type_name] = decoder
        return decoder

    def read(self, topics=None):
        """Yield ``(Message, decoded)`` pairs of ``topics`` in log-time order."""
        for message in self.messages(topics):
            yield message, self.decode(message)


def _records_of(stream_reader_cls, blob, emit_chunks=False):
    """Parse the records of one top-level record ``blob`` (a chunk yields its records)."""
    from mcap.exceptions import EndOfFile

    reader = stream_reader_cls(BytesIO(blob), skip_magic=True, emit_chunks=emit_chunks,
                               validate_crcs=True)
    it = reader.records
    while True:
        try:
            yield next(it)
        except (StopIteration, EndOfFile):
            return


def reindex(src, dst, compression='zstd'):
    """Rewrite the readable messages of bag ``src`` (finished or not) into a new bag ``dst``.

    Returns the new bag's :class:`BagReader`. Like ``ros2 bag reindex``, this is the way back
    from a recording that was killed: ``dst`` gets a summary, indexes and ``metadata.yaml``.
    """
    reader = BagReader(src, recover=True)
    with BagWriter(dst, compression=compression) as writer:
        for topic in reader.topics.values():
            writer.add_topic(topic.name, topic.type, topic.offered_qos_profiles or None)
        for m in reader.messages():
            writer.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
    return BagReader(dst)


def now_ns():
    """Wall-clock time [ns since the epoch], the log time of a received message."""
    return time.time_ns()
