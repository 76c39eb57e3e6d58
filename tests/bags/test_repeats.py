"""The recorder's repeat filter on real CDR bytes (rclpy's serializer and deserializer)."""

import struct

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker, MarkerArray

from highway_bringup.repeats import RepeatFilter, stamp_span
from highway_bringup.ros_tool import message_class
from highway_common.topics import GRAPH_TOPICS


def differs(data, at, cls):
    """Whether changing byte ``at`` of ``data`` changes the decoded message."""
    changed = data[:at] + bytes([data[at] ^ 0x5A]) + data[at + 1:]
    try:
        return deserialize_message(changed, cls) != deserialize_message(data, cls)
    except Exception:                      # a count or length made invalid: not padding
        return True


def padding_at(data, cls):
    """The positions of ``data`` that no decoded field reads (alignment padding)."""
    return [at for at in range(4, len(data)) if not differs(data, at, cls)]


def path(sec, x=1.0):
    msg = Path()
    msg.header.stamp = Time(sec=sec, nanosec=200_000_000)
    msg.header.frame_id = 'map'
    for k in range(3):
        pose = PoseStamped()
        pose.header.frame_id = 'odom'
        pose.pose.position.x = x + k
        msg.poses.append(pose)
    return msg


def markers(sec, x=1.0):
    msg = MarkerArray()
    for k in range(2):
        marker = Marker()
        marker.header.stamp = Time(sec=sec, nanosec=7)
        marker.header.frame_id = 'map'
        marker.ns, marker.id = 'traffic', k
        marker.pose.position.x = x + k
        msg.markers.append(marker)
    return msg


def test_every_graph_type_has_a_stamp_span_or_none():
    spans = {topic: stamp_span(message_class(t)) for topic, t in GRAPH_TOPICS.items()}
    assert spans.pop('viz/markers') == (4, 16)
    assert spans.pop('sim/episode') is None               # DiagnosticStatus: no stamp
    assert set(spans.values()) == {(4, 12)}


@pytest.mark.parametrize('msg', [path(12), markers(12)], ids=['Path', 'MarkerArray'])
def test_the_stamp_span_holds_the_stamp_and_no_padding(msg):
    cls = type(msg)
    data = serialize_message(msg)
    start, end = stamp_span(cls)
    assert data[end - 8:end] == struct.pack('<iI', 12, msg.markers[0].header.stamp.nanosec
                                            if cls is MarkerArray else 200_000_000)
    assert all(differs(data, at, cls) for at in range(start, end))
    assert padding_at(data, cls), 'the message has padding elsewhere (the case that matters)'


def copy_with_other_padding(msg):
    data = serialize_message(msg)
    at = padding_at(data, type(msg))[0]
    copy = data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1:]
    assert copy != data
    return data, copy


def test_copies_are_repeats_whatever_their_padding():
    status = DiagnosticStatus(name='oncoming', values=[KeyValue(key='step', value='5.25')])
    for msg in (path(3), markers(3), status):
        repeats = RepeatFilter()
        data, copy = copy_with_other_padding(msg)
        assert not repeats.is_repeat('t', data, type(msg))
        assert repeats.is_repeat('t', data, type(msg))            # the same bytes
        assert repeats.is_repeat('t', copy, type(msg))            # the same message
        assert repeats.decoded == 1


def test_a_new_stamp_is_new_without_decoding_and_an_equal_stamp_is_decoded():
    for make in (path, markers):
        repeats = RepeatFilter()
        cls = type(make(0))
        assert not repeats.is_repeat('t', serialize_message(make(3)), cls)
        assert not repeats.is_repeat('t', serialize_message(make(4)), cls)
        assert repeats.decoded == 0
        # A remade answer for the same tick: same stamp, other content, kept.
        assert not repeats.is_repeat('t', serialize_message(make(4, x=9.0)), cls)
        assert repeats.decoded == 1
        # Topics are compared with their own last message only.
        assert not repeats.is_repeat('u', serialize_message(make(4, x=9.0)), cls)
