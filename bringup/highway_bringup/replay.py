"""Player: publishes a recorded bag into the graph, like ``ros2 bag play`` (``highway-replay``).

``highway-replay BAG [--rate F] [--topics ...] [--loop] [--clock | --no-clock]
[--wait-for-subscribers] [--wait-timeout S]``

Every message is published as the raw CDR bytes that were recorded, on its recorded topic,
at its recorded log time relative to the first message played (divided by ``--rate``), in
log-time order. With ``--clock`` (the default) the recorded ``/clock`` messages are played
too (whether or not ``--topics`` names it), so that nodes on sim time follow the bag; a bag
without ``/clock`` gets one published before each message, stamped with that message's log
time. ``--no-clock`` leaves ``/clock`` out. Publishers offer the recorded QoS (reliability
and durability of the recorded publishers, keep-last ``--qos-depth``).
``--wait-for-subscribers`` holds the start until every played topic has a matched
subscription, for at most ``--wait-timeout`` seconds (then exit code 2). After the last
message the player exits 0 at once, like ``ros2 bag play``; ``--wait-for-all-acked S`` first
waits (at most S seconds) until reliable subscribers acknowledged everything, which takes up
to one Fast DDS heartbeat period (~3 s). SIGINT or SIGTERM stop it early, also with 0.
rclpy is imported inside the functions so that importing this module stays free of ROS.
"""

import argparse
import sys
import time

from highway_bringup.ros_tool import DEFAULT_QOS_DEPTH, ToolNode, matching_qos, message_class
from highway_bringup.rosbag import BagError, BagReader, normalize_topic

CLOCK_TOPIC = '/clock'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'


def clock_bytes(stamp_ns):
    """CDR bytes of a ``rosgraph_msgs/Clock`` at ``stamp_ns``."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from highway_ros.stamps import stamp_of_ns

    return serialize_message(Clock(clock=stamp_of_ns(stamp_ns)))


class Player:
    """Publishes the messages of ``reader`` on ``node``; :meth:`play` runs one pass."""

    def __init__(self, node, reader, topics=None, rate=1.0, clock=True,
                 qos_depth=DEFAULT_QOS_DEPTH):
        if not rate > 0 or rate == float('inf'):
            raise BagError(f'--rate must be a positive number, got {rate}')
        self.node = node
        self.reader = reader
        self.rate = float(rate)
        names = reader.check_topics(topics) if topics else sorted(reader.topics)
        if not clock:
            names = [n for n in names if n != CLOCK_TOPIC]
        elif CLOCK_TOPIC not in names and CLOCK_TOPIC in reader.topics:
            names.append(CLOCK_TOPIC)
        self.topics = names
        self.synthetic_clock = clock and CLOCK_TOPIC not in reader.topics
        self.publishers = {}
        for name in names:
            info = reader.topics[name]
            self.publishers[name] = node.create_publisher(
                message_class(info.type), name,
                matching_qos(info.offered_qos_profiles, qos_depth))
        if self.synthetic_clock:
            self.publishers[CLOCK_TOPIC] = node.create_publisher(
                message_class(CLOCK_TYPE), CLOCK_TOPIC, matching_qos([], qos_depth))
        self.published = 0

    def missing_subscribers(self):
        """Played topics that have no matched subscription yet."""
        return [name for name, pub in self.publishers.items()
                if pub.get_subscription_count() == 0]

    def wait_for_subscribers(self, timeout_s):
        """Wait until every played topic has a subscriber; False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self.missing_subscribers():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def play(self):
        """Publish every selected message once, at its recorded time divided by the rate."""
        start_wall, first_ns = 0.0, None
        for message in self.reader.messages(self.topics):
            if first_ns is None:    # the schedule starts with the first message, once read
                first_ns, start_wall = message.log_time_ns, time.monotonic()
            due = start_wall + (message.log_time_ns - first_ns) * 1e-9 / self.rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if self.synthetic_clock:
                self.publishers[CLOCK_TOPIC].publish(clock_bytes(message.log_time_ns))
            self.publishers[message.topic].publish(message.data)
            self.published += 1

    def wait_for_acks(self, timeout_s):
        """Wait until reliable subscribers acknowledged everything published."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        for pub in self.publishers.values():
            left = max(0.0, deadline - time.monotonic())
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except Exception:        # best-effort publishers and shut-down contexts
                pass


def build_parser():
    """Command-line options of ``highway-replay``."""
    p = argparse.ArgumentParser(
        prog='highway-replay',
        description='Play a recorded bag into the graph with its recorded timing.')
    p.add_argument('bag', help='bag directory or .mcap file')
    p.add_argument('--rate', type=float, default=1.0, help='time scale (2 = twice as fast)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='topics to play (default: all of the bag)')
    p.add_argument('--loop', action='store_true', help='play again and again until stopped')
    p.add_argument('--clock', action=argparse.BooleanOptionalAction, default=True,
                   help='publish /clock from the bag (default: yes)')
    p.add_argument('--wait-for-subscribers', action='store_true',
                   help='start only when every played topic has a subscriber')
    p.add_argument('--wait-timeout', type=float, default=10.0, metavar='S',
                   help='longest wait for subscribers [s] (default 10), then exit code 2')
    p.add_argument('--wait-for-all-acked', type=float, metavar='S',
                   help='at the end, wait at most S seconds until reliable subscribers '
                        'acknowledged every message')
    p.add_argument('--qos-depth', type=int, default=DEFAULT_QOS_DEPTH,
                   help=f'keep-last depth of the publishers (default {DEFAULT_QOS_DEPTH})')
    return p


def main(argv=None):
    """``highway-replay``: play a bag; exit 0 at its end, 2 on a bad bag or argument."""
    import rclpy
    import rclpy.utilities
    from rclpy.executors import ExternalShutdownException

    argv = sys.argv if argv is None else [sys.argv[0]] + list(argv)
    args = build_parser().parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    topics = [normalize_topic(t) for t in args.topics] if args.topics else None
    try:
        reader = BagReader(args.bag)
        if reader.message_count == 0:
            raise BagError(f'{args.bag}: the bag holds no messages')
        reader.check_topics(topics)
    except BagError as exc:
        print(f'highway-replay: {exc}', file=sys.stderr)
        return 2
    with ToolNode('highway-replay', 'bag_player', argv) as tool:
        player = Player(tool.node, reader, topics=topics, rate=args.rate, clock=args.clock,
                        qos_depth=args.qos_depth)
        if args.wait_for_subscribers and not player.wait_for_subscribers(args.wait_timeout):
            raise BagError(f'no subscriber after {args.wait_timeout:g} s on: '
                           f'{", ".join(player.missing_subscribers())}')
        try:
            while True:
                player.play()
                if not args.loop or not rclpy.ok():
                    break
            if args.wait_for_all_acked:
                player.wait_for_acks(args.wait_for_all_acked)
        except (KeyboardInterrupt, ExternalShutdownException):
            _report(player)                  # stopped early: what it had published
            raise
        _report(player)                      # before the DDS teardown, which may be slow
    return tool.status


def _report(player):
    print(f'highway-replay: published {player.published} messages', file=sys.stderr,
          flush=True)


if __name__ == '__main__':
    sys.exit(main())
