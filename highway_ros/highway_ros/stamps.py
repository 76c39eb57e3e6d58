"""Tick stamps: tick k of a run is stamped k * 0.2 s of sim time, in whole nanoseconds.

Nodes match the messages of one tick by exact stamp equality (``highway_ros.ticks``), so
stamps are handled as integers of nanoseconds.
"""

from builtin_interfaces.msg import Time

NS_PER_S = 1_000_000_000

TICK_NS = 200_000_000
"""The decision step of the paper's scenarios (0.2 s, 5 Hz) in nanoseconds."""


def stamp_of_ns(ns):
    """builtin_interfaces/Time of ``ns`` nanoseconds."""
    ns = int(ns)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def ns_of_stamp(stamp):
    """Nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)
