"""Reading an MCAP file without its summary: a killed recorder's or a cut copy's.

Such a file has a header, complete chunks (see :mod:`highway_bringup.rosbag.writer`), perhaps a
partial last record, and no summary or footer, so nothing indexes it. :func:`scan_file` walks it
record by record from the header on and stops at the first record that is cut off or whose
content does not parse (a chunk whose CRC does not match); every record before that one is
readable, and :func:`scanned_messages` reads their messages. This is the project's own code:
mcap's readers and rosbags need the summary (or read on into the damage and fail).
"""

from io import BytesIO

from .common import FileIndex, read_errors

_CHUNK_OPCODE = 0x06
_RECORD_HEAD_BYTES = 9          # opcode (1) + record length (8)


def records_of(blob, emit_chunks=False):
    """Parse the records of one top-level record ``blob`` (a chunk yields its records)."""
    from mcap.exceptions import EndOfFile
    from mcap.stream_reader import StreamReader

    reader = StreamReader(BytesIO(blob), skip_magic=True, emit_chunks=emit_chunks,
                          validate_crcs=True)
    it = reader.records
    while True:
        try:
            yield next(it)
        except (StopIteration, EndOfFile):
            return


def _whole_records(f, size):
    """Yield (offset, bytes, records) of each top-level record up to the first damaged one."""
    f.seek(8)                                           # past the magic
    while True:
        offset = f.tell()
        head = f.read(_RECORD_HEAD_BYTES)
        if len(head) < _RECORD_HEAD_BYTES:
            return
        length = int.from_bytes(head[1:], 'little')
        if offset + _RECORD_HEAD_BYTES + length > size:
            return                                      # the cut-off last record
        blob = head + f.read(length)
        try:
            records = list(records_of(blob))
        except read_errors():
            return                                      # a damaged last record
        yield offset, blob, records


def scan_file(path, size):
    """Return the :class:`FileIndex` of an unfinished file, up to its last complete record."""
    from mcap.records import Channel, Chunk, Schema
    from mcap.records import Message as McapMessage

    index = FileIndex(path=path, size=size, schemas={}, channels={}, counts={}, start_ns=None,
                      end_ns=None, chunks=0, compression=[], records=[])
    compression = set()
    with open(path, 'rb') as f:
        for offset, blob, records in _whole_records(f, size):
            index.records.append((offset, len(blob)))
            for record in records:
                if isinstance(record, Schema):
                    index.schemas[record.id] = record
                elif isinstance(record, Channel):
                    index.channels[record.id] = record
                elif isinstance(record, McapMessage):
                    cid, t = record.channel_id, record.log_time
                    index.counts[cid] = index.counts.get(cid, 0) + 1
                    index.start_ns = t if index.start_ns is None else min(index.start_ns, t)
                    index.end_ns = t if index.end_ns is None else max(index.end_ns, t)
            if blob[0] == _CHUNK_OPCODE:
                index.chunks += 1
                chunk = next(r for r in records_of(blob, True) if isinstance(r, Chunk))
                compression.add(chunk.compression or 'none')
    index.compression = sorted(compression)
    return index


def scanned_messages(index, names=None):
    """Return the (channel, mcap message) pairs of ``names`` (default: all) in log-time order."""
    from mcap.records import Message as McapMessage

    found = []
    with open(index.path, 'rb') as f:
        for offset, length in index.records:
            f.seek(offset)
            for record in records_of(f.read(length)):
                if isinstance(record, McapMessage):
                    channel = index.channels.get(record.channel_id)
                    if channel is not None and (names is None or channel.topic in names):
                        found.append((channel, record))
    found.sort(key=lambda pair: pair[1].log_time)
    return found
