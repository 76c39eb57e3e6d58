"""The bag writer: a rosbag2 bag directory from raw CDR bytes, chunk by chunk, crash-safe.

Messages are written from the CDR bytes that rclpy's ``serialize_message`` returns or that a
``raw=True`` subscription hands over, so recording never deserializes. mcap's writer builds
the chunks (zstd or lz4 compressed, with message indexes), the summary (schemas, channels,
statistics, chunk indexes) and the ``rosbag2`` metadata record, as rosbag2 writes them.

What a crash leaves behind
--------------------------
The writer keeps the open chunk in memory and writes each chunk, when it is full or when
:meth:`BagWriter.flush` is called (the recorder does so every second), with one unbuffered
``write`` straight to the file. ``metadata.yaml`` and the MCAP summary and footer are written
only by :meth:`BagWriter.close`. A recorder killed with SIGKILL (or a power cut after the page
cache was written out) therefore leaves the directory with an ``.mcap`` file that has a header,
complete chunks, perhaps a partial last record, and no summary, footer or ``metadata.yaml``;
the messages of the chunk that was open are lost (at most one flush interval of data).
:class:`~highway_bringup.rosbag.reader.BagReader` refuses such a bag (``rosbags`` does too);
``BagReader(path, recover=True)`` reads it up to its last complete chunk, and :func:`reindex`
(``highway-bag reindex``, like ``ros2 bag reindex``) rewrites it into a complete bag. A file
cut anywhere, whether by a crash or by a copy that stopped early, behaves the same way.
"""

import os
import pathlib

from .common import (BAG_VERSION, COMPRESSIONS, DEFAULT_CHUNK_SIZE_BYTES, INTERFACE_QOS, LIBRARY,
                     MCAP_PROFILE, ROS_DISTRO, STORAGE_ID, BagError, TopicInfo, dump_yaml,
                     normalize_topic)
from .msgdefs import full_type_name, message_definition, type_description_hash
from .reader import BagReader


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


def _bag_directory(path):
    """Create the new bag directory ``path`` (it may exist if empty); BagError otherwise."""
    path = pathlib.Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise BagError(f'{path} already exists; choose a new bag directory')
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BagError(f'cannot create bag directory {path}: {exc.strerror}') from None
    return path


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
        self.path = _bag_directory(path)
        self.compression = compression
        self.file_name = f'{self.path.name}_0.mcap'
        self._file = _UnbufferedFile(self.path / self.file_name)
        kind = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
                'lz4': CompressionType.LZ4}[compression]
        self._mcap = Writer(self._file, chunk_size=int(chunk_size_bytes), compression=kind)
        self._mcap.start(profile=MCAP_PROFILE, library=LIBRARY)
        self._schemas = {}          # type name -> schema id
        self._topics = {}           # topic -> dict(channel, type, hash, count, qos, sequence)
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
        :func:`~highway_bringup.rosbag.common.qos_profile`; default: the interface QoS).
        Adding a topic again with the same type is a no-op; with another type it is a BagError.
        """
        topic = normalize_topic(topic)
        type_name = full_type_name(type_name)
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
        type_hash = type_description_hash(type_name)
        metadata = {'offered_qos_profiles': dump_yaml(profiles), 'topic_type_hash': type_hash}
        channel = self._mcap.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata=metadata)
        self._topics[topic] = {'channel': channel, 'type': type_name, 'hash': type_hash,
                               'count': 0, 'qos': profiles, 'sequence': 0}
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
                                      'type_description_hash': t['hash']},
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
                'serialized_metadata': dump_yaml(meta['rosbag2_bagfile_information'])})
            self._mcap.finish()
        finally:
            self._file.close()
        tmp = self.path / 'metadata.yaml.tmp'
        tmp.write_text(dump_yaml(meta) + '\n')
        os.replace(tmp, self.path / 'metadata.yaml')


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
