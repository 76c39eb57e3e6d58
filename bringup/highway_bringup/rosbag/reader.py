"""The bag reader: a rosbag2 MCAP bag directory or a bare ``.mcap`` file, without rclpy.

A complete file is read through its summary (mcap's ``SeekingReader``, CRCs checked); an
unfinished one only with ``recover=True``, up to its last complete chunk
(:mod:`highway_bringup.rosbag.scan`). Messages are decoded with mcap_ros2 from the bag's own
``ros2msg`` schemas. Corruption inside a chunk is caught by the chunk's CRC (or by the
decompressor) when that chunk is read: the iteration raises :class:`BagError` naming the file.
A damaged header, footer or summary is caught when the bag is opened. Every error is a
:class:`BagError` whose message is one line.
"""

import os
import pathlib

import yaml

from .common import (BAG_VERSION, MCAP_MAGIC, MCAP_PROFILE, STORAGE_ID, BagError, FileIndex,
                     Message, TopicInfo, error_text, normalize_topic, read_errors)
from .scan import scan_file, scanned_messages

_MIN_COMPLETE_BYTES = 8 + 9 + 29 + 8       # magic, header record, footer record, magic


def _read_head(path, size):
    """Return (header, summary or None) of an MCAP file; None: it has no footer."""
    from mcap.reader import SeekingReader

    try:
        with open(path, 'rb') as f:
            if f.read(8) != MCAP_MAGIC:
                raise BagError(f'{path}: not an MCAP file (bad magic)')
            f.seek(0)
            reader = SeekingReader(f)
            header = reader.get_header()
            if size < _MIN_COMPLETE_BYTES:
                return header, None
            f.seek(-8, os.SEEK_END)
            if f.read(8) != MCAP_MAGIC:
                return header, None
            try:
                return header, reader.get_summary()
            except read_errors() as exc:
                raise BagError(f'{path}: corrupt MCAP summary or footer '
                               f'({error_text(exc)})') from None
    except read_errors() as exc:
        raise BagError(f'{path}: corrupt MCAP header ({error_text(exc)})') from None


def _summary_index(path, size, summary):
    """The :class:`FileIndex` of a complete file from its summary."""
    stats = summary.statistics
    return FileIndex(path=path, size=size, schemas=summary.schemas, channels=summary.channels,
                     counts=dict(stats.channel_message_counts),
                     start_ns=stats.message_start_time if stats.message_count else None,
                     end_ns=stats.message_end_time if stats.message_count else None,
                     chunks=len(summary.chunk_indexes),
                     compression=sorted({c.compression or 'none'
                                         for c in summary.chunk_indexes}))


def _topic_qos(metadata):
    """Dict topic -> offered QoS profiles of the ``topics_with_message_count`` of metadata."""
    out = {}
    for item in (metadata or {}).get('topics_with_message_count') or []:
        tm = item.get('topic_metadata', {})
        qos = tm.get('offered_qos_profiles') or []
        out[tm.get('name')] = (yaml.safe_load(qos) or []) if isinstance(qos, str) else qos
    return out


def _channel_qos(channel):
    """The offered QoS profiles in an MCAP channel's metadata (``[]`` if unreadable)."""
    try:
        return yaml.safe_load(channel.metadata.get('offered_qos_profiles', '') or '[]') or []
    except yaml.YAMLError:
        return []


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

    def _unfinished(self, what):
        """Accept an unfinished bag with ``recover=True``; else BagError saying how to."""
        if not self.recover:
            raise BagError(f'{what}; recover it with: highway-bag reindex {self.path}')
        self.recovered = True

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
            self._unfinished(f'{path}: unfinished bag (no metadata.yaml: the recorder was '
                             'killed?)')
            return mcaps
        self.metadata = self._read_metadata(meta_path)
        files = [path / pathlib.PurePath(n).name for n in self.metadata['relative_file_paths']]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f'{path}: files of metadata.yaml are missing: {", ".join(missing)}')
        return files

    def _read_metadata(self, meta_path):
        """The checked ``rosbag2_bagfile_information`` of a ``metadata.yaml``."""
        try:
            info = yaml.safe_load(meta_path.read_text())['rosbag2_bagfile_information']
            version = int(info['version'])
            storage = info['storage_identifier']
            info['relative_file_paths'] = list(info['relative_file_paths'])
        except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
            raise BagError(f'{meta_path}: not rosbag2 metadata ({error_text(exc)})') from None
        if version > BAG_VERSION:
            raise BagError(f'{meta_path}: rosbag2 version {version} is newer than the '
                           f'supported {BAG_VERSION}')
        if storage != STORAGE_ID:
            raise BagError(f'{self.path}: storage {storage!r} is not supported (only mcap bags)')
        if (info.get('compression_mode') or 'none').lower() not in ('', 'none'):
            raise BagError(f'{self.path}: rosbag2 {info.get("compression_mode")} compression '
                           'is not supported (chunk compression is)')
        return info

    def _open_file(self, path):
        size = path.stat().st_size
        if size == 0:
            raise BagError(f'{path}: empty file')
        header, summary = _read_head(path, size)
        if header.profile != MCAP_PROFILE:
            raise BagError(f'{path}: foreign bag: MCAP profile {header.profile!r}, not a ROS 2 '
                           'bag (profile ros2)')
        if summary is None:
            self._unfinished(f'{path}: truncated MCAP file (no summary or footer: the '
                             'recorder was killed or the copy is incomplete)')
        if summary is None or summary.statistics is None:
            index = scan_file(path, size)          # also a valid file without statistics
        else:
            index = _summary_index(path, size, summary)
        for channel in index.channels.values():
            if channel.message_encoding != 'cdr':
                raise BagError(f'{path}: foreign bag: topic {channel.topic} is encoded as '
                               f'{channel.message_encoding!r}, not cdr')
        return index

    def _merge_topics(self):
        topics = {}
        meta_qos = _topic_qos(self.metadata)
        for source in self._sources:
            for cid, channel in source.channels.items():
                schema = source.schemas.get(channel.schema_id)
                count = source.counts.get(cid, 0)
                old = topics.get(channel.topic)
                if old is not None:
                    count += old.count
                qos = meta_qos.get(channel.topic)
                topics[channel.topic] = TopicInfo(
                    channel.topic, schema.name if schema is not None else '', count,
                    qos if qos is not None else _channel_qos(channel))
        return topics

    # Summary figures -----------------------------------------------------------------------

    @property
    def message_count(self):
        """Number of messages (readable messages for a recovered bag)."""
        return sum(t.count for t in self.topics.values())

    @property
    def start_ns(self):
        """Log time of the first message [ns], or None for an empty bag."""
        values = [s.start_ns for s in self._sources if s.start_ns is not None]
        return min(values) if values else None

    @property
    def end_ns(self):
        """Log time of the last message [ns], or None for an empty bag."""
        values = [s.end_ns for s in self._sources if s.end_ns is not None]
        return max(values) if values else None

    @property
    def duration_ns(self):
        """Time from the first to the last message [ns] (0 for an empty bag)."""
        return 0 if self.start_ns is None else self.end_ns - self.start_ns

    @property
    def size_bytes(self):
        """Total size of the bag's MCAP files [bytes]."""
        return sum(s.size for s in self._sources)

    @property
    def chunk_count(self):
        """Number of (complete) chunks."""
        return sum(s.chunks for s in self._sources)

    @property
    def compression(self):
        """Chunk compressions used (``none``, ``zstd``, ``lz4``), sorted."""
        return sorted({c for s in self._sources for c in s.compression})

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
            pairs = (self._indexed_messages(source, names) if source.complete
                     else scanned_messages(source, names))
            for channel, record in pairs:
                schema = source.schemas.get(channel.schema_id)
                yield Message(channel.topic, schema.name if schema else '', record.log_time,
                              record.publish_time, bytes(record.data))

    @staticmethod
    def _indexed_messages(source, names):
        """Yield the (channel, mcap message) pairs of a complete file through its indexes."""
        from mcap.reader import SeekingReader

        with open(source.path, 'rb') as f:
            reader = SeekingReader(f, validate_crcs=True)
            it = reader.iter_messages(topics=names, log_time_order=True)
            while True:
                try:
                    _, channel, record = next(it)
                except StopIteration:
                    return
                except read_errors() as exc:
                    raise BagError(f'{source.path}: corrupt chunk ({error_text(exc)})') from None
                yield channel, record

    def decode(self, message):
        """Decode a :class:`Message` with mcap_ros2 (ros2msg schema); BagError if impossible."""
        decoder = self._decoders.get(message.type)
        if decoder is None:
            decoder = self._decoder_for(message.type)
        try:
            return decoder(message.data)
        except Exception as exc:   # the CDR decoder raises many kinds
            raise BagError(f'cannot decode a {message.type} message on {message.topic}: '
                           f'{error_text(exc)}') from None

    def _decoder_for(self, type_name):
        from mcap_ros2.decoder import DecoderFactory

        schema = next((s for src in self._sources for s in src.schemas.values()
                       if s.name == type_name), None)
        if schema is None or schema.encoding != 'ros2msg':
            raise BagError(f'{self.path}: no ros2msg schema for {type_name}')
        try:
            decoder = DecoderFactory().decoder_for('cdr', schema)
        except Exception as exc:
            raise BagError(f'{self.path}: unusable schema {type_name}: '
                           f'{error_text(exc)}') from None
        self._decoders[type_name] = decoder
        return decoder

    def read(self, topics=None):
        """Yield ``(Message, decoded)`` pairs of ``topics`` in log-time order."""
        for message in self.messages(topics):
            yield message, self.decode(message)
