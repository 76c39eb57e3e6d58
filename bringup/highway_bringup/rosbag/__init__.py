"""rosbag2 bags in MCAP storage: a writer from raw CDR bytes and a reader, without rclpy.

A bag is what ``ros2 bag record -s mcap`` (Jazzy) writes: a directory ``NAME/`` with

- ``metadata.yaml``: ``rosbag2_bagfile_information`` version 9, storage identifier ``mcap``,
  per-topic message counts and type hashes, the offered QoS profiles of each topic's
  publishers (version 9 form: a list of mappings with lower-case policy names), starting
  time, duration, the file list and ``ros_distro: jazzy``;
- ``NAME_0.mcap``: profile ``ros2``; one ``ros2msg`` schema per message type (the type's
  definition, then each dependency after a line of 80 ``=`` and a ``MSG:`` line); one channel
  per topic (message encoding ``cdr``, metadata ``offered_qos_profiles`` as a YAML string and
  ``topic_type_hash``); messages in chunks (optionally zstd or lz4 compressed) with message
  indexes, a summary section (schemas, channels, statistics, chunk indexes) and a ``rosbag2``
  metadata record holding the serialized metadata, as rosbag2 writes it.

By role: :mod:`.writer` (:class:`BagWriter`, its crash-safe chunk flush and :func:`reindex`),
:mod:`.reader` (:class:`BagReader`), :mod:`.scan` (an unfinished file read up to its last
complete chunk), :mod:`.msgdefs` (schema texts and type hashes, from rosbags' typestore) and
:mod:`.common` (constants, records, the QoS form, :class:`BagError`). Every error of these
modules is a :class:`BagError` whose message is one line.
"""

from .common import (COMPRESSIONS, DEFAULT_CHUNK_SIZE_BYTES, INFINITE_NS, INTERFACE_QOS, BagError,
                     Message, TopicInfo, normalize_topic, qos_profile)
from .msgdefs import message_definition, type_description_hash
from .reader import BagReader
from .writer import BagWriter, reindex

__all__ = ['COMPRESSIONS', 'DEFAULT_CHUNK_SIZE_BYTES', 'INFINITE_NS', 'INTERFACE_QOS',
           'BagError', 'BagReader', 'BagWriter', 'Message', 'TopicInfo', 'message_definition',
           'normalize_topic', 'qos_profile', 'reindex', 'type_description_hash']
