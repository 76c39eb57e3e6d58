"""``highway-bag compare``: the messages of one topic in two bags, matched by stamp.

A message is matched by its ``header.stamp``, a ``rosgraph_msgs/Clock``'s ``clock`` or a
``stamp_ns`` value of a DiagnosticStatus (``sim/episode``); the first message per stamp counts
and later ones are counted as duplicates. Two matched messages are equal when every field is,
numbers within an absolute tolerance.
"""

import math

import numpy as np

from highway_bringup.rosbag import BagError, normalize_topic

from .ticks import find_topic


def message_stamp(msg):
    """The stamp [ns] a message is matched by: header.stamp, clock, or a stamp_ns value."""
    from highway_ros.stamps import ns_of_stamp

    if hasattr(msg, 'header'):
        return ns_of_stamp(msg.header.stamp)
    if hasattr(msg, 'clock'):
        return ns_of_stamp(msg.clock)
    if hasattr(msg, 'values'):
        values = {kv.key: kv.value for kv in msg.values}
        if 'stamp_ns' in values:
            return int(values['stamp_ns'])
    return None


def to_plain(value):
    """A decoded message as nested dicts and lists of plain Python values."""
    if hasattr(value, '__slots__') and not isinstance(value, (bytes, str)):
        return {name: to_plain(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    return value


def _is_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _max_difference(a, b, tol):
    """(equal within tol, largest absolute numeric difference) of two plain values."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return False, math.inf
        results = [_max_difference(a[k], b[k], tol) for k in a]
        return all(r[0] for r in results), max((r[1] for r in results), default=0.0)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return False, math.inf
        results = [_max_difference(x, y, tol) for x, y in zip(a, b)]
        return all(r[0] for r in results), max((r[1] for r in results), default=0.0)
    if _is_number(a) and _is_number(b):
        d = abs(float(a) - float(b))
        if math.isnan(d):
            same = math.isnan(float(a)) and math.isnan(float(b))
            return same, 0.0 if same else math.inf
        return d <= tol, d
    return a == b, 0.0 if a == b else math.inf


def stamped_messages(reader, topic):
    """Dict stamp -> plain message of a topic (the first message per stamp) and duplicates."""
    name = find_topic(reader, topic)
    out, duplicates, unstamped = {}, 0, 0
    for _, msg in reader.read([name]):
        stamp = message_stamp(msg)
        if stamp is None:
            unstamped += 1
            continue
        if stamp in out:
            duplicates += 1
            continue
        out[stamp] = to_plain(msg)
    if unstamped and not out:
        raise BagError(f'{reader.path}: the messages of {name} carry no stamp to match by')
    return out, duplicates


def compare_bags(old, new, topic, tol=0.0):
    """Per-stamp comparison of ``topic`` in two bags: dict of counts and differing stamps."""
    a, dup_a = stamped_messages(old, topic)
    b, dup_b = stamped_messages(new, topic)
    common = sorted(a.keys() & b.keys())
    differing, max_diff = [], 0.0
    for stamp in common:
        same, diff = _max_difference(a[stamp], b[stamp], tol)
        if not same:
            differing.append(stamp)
            max_diff = max(max_diff, diff)
    return {'topic': normalize_topic(topic), 'old': str(old.path), 'new': str(new.path),
            'old_stamps': len(a), 'new_stamps': len(b), 'common_stamps': len(common),
            'matching': len(common) - len(differing), 'differing': len(differing),
            'only_old': len(a.keys() - b.keys()), 'only_new': len(b.keys() - a.keys()),
            'duplicates_old': dup_a, 'duplicates_new': dup_b, 'tolerance': tol,
            'max_abs_difference': max_diff if differing else 0.0,
            'first_differing_stamps_ns': differing[:10]}


def print_compare(r):
    """Print the comparison in a few lines."""
    print(f'topic {r["topic"]}: {r["old_stamps"]} stamps in {r["old"]}, {r["new_stamps"]} in '
          f'{r["new"]}, {r["common_stamps"]} in both')
    print(f'matching: {r["matching"]}  differing: {r["differing"]}  only in old: '
          f'{r["only_old"]}  only in new: {r["only_new"]}  (tolerance {r["tolerance"]:g})')
    if r['differing']:
        stamps = ', '.join(f'{s / 1e9:.1f} s' for s in r['first_differing_stamps_ns'])
        print(f'largest numeric difference: {r["max_abs_difference"]:g}; first differing '
              f'stamps: {stamps}')
