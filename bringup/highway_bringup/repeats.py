"""Which raw messages repeat their topic's previous one (the recorder's ``--skip-repeats``).

Two copies of one message may differ in their CDR alignment padding (rmw leaves it unset), so
equal bytes prove a repeat and unequal ones do not: decoding both and comparing is exact, but
it costs about a millisecond for a path of 51 poses, and a recorder that falls behind the
graph loses messages. Most messages of a new tick differ from the last one in bytes that are
never padding: the time stamp that opens a message with a header (or a ``Time``), and the
element count and first element's stamp of a message that opens with a sequence of such
messages (``MarkerArray``). Where those bytes differ the message is new without decoding;
only messages whose stamps agree and whose bytes differ are decoded (a remade answer to a
repeated tick, a copy with other padding). CDR as rmw writes it here: a 4-byte encapsulation
header, then the fields, each aligned to its size from the end of that header.
"""

from highway_bringup.rosbag import BagError
from highway_bringup.ros_tool import message_class

STAMP_TYPES = ('std_msgs/Header', 'builtin_interfaces/Time')
"""First field types that open the CDR payload with a stamp (int32 sec, uint32 nanosec)."""

STAMP_SPAN = (4, 12)
"""The stamp's bytes in a message that opens with one: after the encapsulation header."""


def stamp_span(msg_class):
    """``(start, end)`` of the bytes of a CDR ``msg_class`` that hold its first stamp, or None.

    Those bytes are never padding: two messages that differ there differ in content.
    """
    types = list(msg_class.get_fields_and_field_types().values())
    if not types:
        return None
    first = types[0]
    if first in STAMP_TYPES:
        return STAMP_SPAN
    if first.startswith('sequence<') and first.endswith('>') and ',' not in first:
        element = first[len('sequence<'):-1]
        if '/' in element:
            pkg, name = element.split('/', 1)
            try:
                element_class = message_class(f'{pkg}/msg/{name}')
            except BagError:             # not importable here: decode as before
                return None
            if stamp_span(element_class) == STAMP_SPAN:
                # A uint32 element count, then the first element's stamp (4-byte aligned).
                return (STAMP_SPAN[0], STAMP_SPAN[1] + 4)
    return None


class RepeatFilter:
    """Tells a raw message that equals its topic's previous one (decoded) from a new one."""

    def __init__(self):
        from rclpy.serialization import deserialize_message
        self.decode = deserialize_message
        self.last = {}                   # topic -> its last message, raw
        self.spans = {}                  # message class -> stamp_span
        self.decoded = 0                 # messages told apart only by decoding

    def is_repeat(self, topic, data, msg_class):
        """True when ``data`` (CDR bytes of ``msg_class``) repeats ``topic``'s last message."""
        last = self.last.get(topic)
        self.last[topic] = data
        if last is None:
            return False
        if data == last:
            return True
        if msg_class not in self.spans:
            self.spans[msg_class] = stamp_span(msg_class)
        span = self.spans[msg_class]
        if span is not None and data[span[0]:span[1]] != last[span[0]:span[1]]:
            return False
        self.decoded += 1
        return self.decode(data, msg_class) == self.decode(last, msg_class)
