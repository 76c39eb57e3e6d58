"""Recorder: a node that writes the graph's topics to a rosbag2 MCAP bag (``highway-record``).

It subscribes with ``raw=True`` (the CDR bytes, written as received) to the chosen topics:
by default every topic of docs/interfaces.md, ``/clock``, ``viz/markers`` and ``/diagnostics``
included; ``--all`` also subscribes to every other topic that appears in the graph later (not
``/rosout`` and ``/parameter_events`` unless named). Each subscription asks for the QoS the
topic's publishers offer (reliable unless one of them is best effort, transient local only if
all of them are), or the interface QoS (reliable, volatile, keep-last) when none is known
yet. A message's log time is its reception time (wall clock, ns since the epoch), its publish
time the sender's source time stamp. The bag is written by
:mod:`highway_bringup.rosbag.writer`; the open chunk is handed to the OS every
``flush_interval_s``, so a killed recorder loses at most that much (see the module docstring
there). SIGINT or SIGTERM: the recorder takes the messages already delivered to it, finishes
the bag (summary, footer, ``metadata.yaml``) and exits 0.

Entry points: ``highway-record -o DIR [--topics ...] [--compression none|zstd|lz4]
[--duration S]`` (:func:`main`) and the ROS executable ``bag_recorder`` (:func:`node_main`,
parameters ``output``, ``topics``, ``compression``, ``all_topics``). rclpy is imported inside
the functions so that importing this module stays free of ROS.
"""

import argparse
import pathlib
import sys
import time

from highway_bringup.ros_tool import DEFAULT_QOS_DEPTH, ToolNode, matching_qos, message_class
from highway_bringup.rosbag import COMPRESSIONS, INFINITE_NS, BagError, BagWriter, qos_profile
from highway_common.topics import GRAPH_TOPICS, TICK_TOPICS

IGNORED_TOPICS = ('/rosout', '/parameter_events')
"""Topics that ``--all`` leaves out unless they are named."""

FLUSH_INTERVAL_S = 1.0
"""Wall time between chunk flushes [s]: the most a killed recorder loses."""

DRAIN_LIMIT_S = 2.0
"""Longest time spent on taking delivered messages after SIGINT/SIGTERM [s]."""

DISCOVERY_PERIOD_S = 0.25
"""Wall time between two looks at the ROS graph [s] (new topics, publishers' QoS)."""


def profile_dict(qos):
    """Convert an rclpy ``QoSProfile`` into the metadata form of :func:`rosbag.qos_profile`."""
    def ns(duration):
        value = duration.nanoseconds
        return INFINITE_NS if value <= 0 or value >= INFINITE_NS else value

    return qos_profile(reliability=qos.reliability.name, durability=qos.durability.name,
                       history=qos.history.name, depth=qos.depth,
                       deadline_ns=ns(qos.deadline), lifespan_ns=ns(qos.lifespan),
                       liveliness=qos.liveliness.name,
                       liveliness_lease_duration_ns=ns(qos.liveliness_lease_duration),
                       avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


class Recorder:
    """Subscribes raw to topics of ``node`` and writes every message to ``writer``.

    ``topics``: names to record (relative or absolute); a name of :data:`GRAPH_TOPICS` is
    subscribed at once with its known type, any other name as soon as the graph shows its
    type. ``all_topics``: also record every topic that appears later. ``stop_after_s``: stop
    (``done`` becomes True) after that much wall time. ``message_info``: take rmw's message
    info with each message (reception time as log time, source time as publish time); without
    it (the EventsExecutor of rclpy 7.1 cannot pass it) both are the wall time of the callback.
    """

    def __init__(self, node, writer, topics=None, all_topics=False,
                 qos_depth=DEFAULT_QOS_DEPTH, flush_interval_s=FLUSH_INTERVAL_S,
                 stop_after_s=None, message_info=True, skip_repeats=False):
        self.node = node
        self.skip_repeats = skip_repeats
        if skip_repeats:
            from highway_bringup.repeats import RepeatFilter
            self.repeat_filter = RepeatFilter()
        self.classes = {}                # resolved name -> message class
        self.repeats = 0
        self.message_info = message_info
        self.writer = writer
        self.all_topics = all_topics
        self.qos_depth = int(qos_depth)
        self.subscriptions = {}          # resolved name -> Subscription
        self.types = {}                  # resolved name -> type name
        self.wanted = []                 # requested names whose type is not known yet
        self.registered = set()          # topics that have a channel in the bag
        self.received = 0
        self.started = time.monotonic()
        self.stop_after_s = stop_after_s
        self.done = False
        for name in (list(GRAPH_TOPICS) if topics is None else list(topics)):
            type_name = GRAPH_TOPICS.get(name) or GRAPH_TOPICS.get(name.lstrip('/'))
            if type_name is None:
                self.wanted.append(self._resolve(name))
            else:
                self._subscribe(name, type_name)
        self._discovery = node.create_timer(DISCOVERY_PERIOD_S, self.discover)
        self._flush = node.create_timer(flush_interval_s, self.writer.flush)
        self.discover()

    def _resolve(self, name):
        if name.startswith('/'):
            return name
        ns = self.node.get_namespace().rstrip('/')
        return f'{ns}/{name}'

    def _subscribe(self, name, type_name, offered=()):
        msg_type = message_class(type_name)
        resolved = self._resolve(name)
        qos = matching_qos(list(offered), self.qos_depth)

        if self.message_info:
            def callback(data, info, topic=resolved):
                self.on_message(topic, data, info)
        else:
            def callback(data, topic=resolved):
                self.on_message(topic, data, None)

        self.subscriptions[resolved] = self.node.create_subscription(
            msg_type, name, callback, qos, raw=True)
        self.types[resolved] = type_name
        self.classes[resolved] = msg_type

    def offered_profiles(self, topic):
        """The QoS profiles the topic's publishers offer now (list of dicts)."""
        try:
            infos = self.node.get_publishers_info_by_topic(topic)
        except Exception:        # the context may be shut down already (SIGTERM)
            return []
        own = (self.node.get_name(), self.node.get_namespace())
        profiles = []
        for info in infos:
            if (info.node_name, info.node_namespace) == own:
                continue
            profile = profile_dict(info.qos_profile)
            if profile not in profiles:
                profiles.append(profile)
        return profiles

    def on_message(self, topic, data, info):
        """Write one raw message (the subscription callback)."""
        # The lockstep simulator publishes a tick again when it asks for an answer again,
        # and the nodes repeat their answers: one copy per tick goes into the bag (compared
        # as messages, not bytes: highway_bringup.repeats).
        if self.skip_repeats and self.repeat_filter.is_repeat(topic, data, self.classes[topic]):
            self.repeats += 1
            return
        if topic not in self.registered:
            self.writer.add_topic(topic, self.types[topic], self.offered_profiles(topic))
            self.registered.add(topic)
        if info is None:
            log_ns = publish_ns = time.time_ns()
        else:
            log_ns = info.get('received_timestamp') or time.time_ns()
            publish_ns = info.get('source_timestamp') or log_ns
        self.writer.write(topic, data, log_ns, publish_ns)
        self.received += 1

    def discover(self):
        """Subscribe to newly seen topics and collect the offered QoS of recorded ones."""
        if self.stop_after_s is not None and \
                time.monotonic() - self.started >= self.stop_after_s:
            self.done = True
        try:
            graph = self.node.get_topic_names_and_types()
        except Exception:
            return
        for name, types in graph:
            if name in self.subscriptions or not types:
                continue
            if name in self.wanted or (self.all_topics and name not in IGNORED_TOPICS):
                type_name = types[0]
                try:
                    self._subscribe(name, type_name, self.offered_profiles(name))
                except BagError as exc:
                    self.node.get_logger().warning(f'not recording {name}: {exc}')
                    self.subscriptions[name] = None
                    continue
                if name in self.wanted:
                    self.wanted.remove(name)
        for topic in list(self.writer.topics):
            self.writer.add_offered_qos(topic, self.offered_profiles(topic))

    def drain(self, executor, quiet_s=0.05, limit_s=DRAIN_LIMIT_S):
        """Take what the subscriptions already hold: spin until ``quiet_s`` pass without one.

        Stops after ``limit_s`` even if publishers keep sending.
        """
        deadline = time.monotonic() + limit_s
        while time.monotonic() < deadline:
            before = self.received
            executor.spin_once(timeout_sec=quiet_s)
            if self.received == before:
                return

    def summary(self):
        """One line: messages and topics written, bag path."""
        counts = self.writer.topics
        repeats = f' ({self.repeats} repeats left out)' if self.repeats else ''
        return (f'{self.writer.message_count} messages on {len(counts)} topics '
                f'in {self.writer.path}{repeats}')


def make_executor():
    """The recorder's executor: the nodes' choice, switched by ``HIGHWAY_RECORD_EXECUTOR``."""
    from highway_ros.runtime import make_executor as node_executor
    return node_executor('HIGHWAY_RECORD_EXECUTOR')


def is_events_executor(executor):
    """Whether ``executor`` is rclpy's EventsExecutor (no message info in callbacks)."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    return not isinstance(executor, (SingleThreadedExecutor, MultiThreadedExecutor))


def build_parser():
    """Command-line options of ``highway-record``."""
    p = argparse.ArgumentParser(
        prog='highway-record',
        description='Record topics of the highway graph to a rosbag2 MCAP bag. SIGINT or '
                    'SIGTERM finish the bag and exit 0.')
    p.add_argument('-o', '--output', required=True, help='bag directory to create')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='topics to record (default: every topic of docs/interfaces.md)')
    p.add_argument('--all', action='store_true', dest='all_topics',
                   help='also record every other topic that appears in the graph')
    p.add_argument('--compression', choices=COMPRESSIONS, default='zstd',
                   help='MCAP chunk compression (default: zstd)')
    p.add_argument('--duration', type=float, metavar='S',
                   help='stop after S seconds of wall time')
    p.add_argument('--qos-depth', type=int, default=DEFAULT_QOS_DEPTH,
                   help=f'keep-last depth of the subscriptions (default {DEFAULT_QOS_DEPTH})')
    p.add_argument('--ready-file', metavar='PATH',
                   help='create PATH once every recorded topic has a matched publisher (a '
                        'launcher can hold the first tick back until then)')
    p.add_argument('--ack-file', metavar='PATH',
                   help='create PATH once a message of every per-tick topic of the graph is in '
                        'the bag (the simulator holds its first tick until then, so that the '
                        'bag is complete from tick 0)')
    p.add_argument('--skip-repeats', action='store_true',
                   help="leave out a message identical to its topic's previous one (a tick "
                        'the lockstep simulator published again, and the answers repeated)')
    p.add_argument('--flush-interval', type=float, default=FLUSH_INTERVAL_S, metavar='S',
                   help='close the open chunk every S seconds (default 1): the most a killed '
                        'recorder loses')
    return p


def run(args, ros_args=None):
    """Record until SIGINT/SIGTERM or ``args.duration``; returns the exit code.

    The recorder handles SIGINT and SIGTERM itself (rclpy's handlers would shut the context
    down at once): it stops waiting, takes the messages already delivered to its
    subscriptions (:meth:`Recorder.drain`), then finishes the bag.
    """
    import signal

    from rclpy.signals import SignalHandlerOptions

    if args.duration is not None and args.duration <= 0:
        print('highway-record: --duration must be > 0', file=sys.stderr)
        return 2
    # The handlers come first: a stop request once the bag exists finishes it.
    stop = []
    previous = {sig: signal.signal(sig, lambda signum, frame: stop.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    recorder = None
    try:
        try:
            writer = BagWriter(args.output, compression=args.compression)
        except BagError as exc:
            print(f'highway-record: {exc}', file=sys.stderr)
            return 2
        with ToolNode('highway-record', 'bag_recorder', ros_args, on_exit=[writer.close],
                      signal_handler_options=SignalHandlerOptions.NO) as tool:
            executor = make_executor()
            recorder = Recorder(tool.node, writer, topics=args.topics,
                                all_topics=args.all_topics, qos_depth=args.qos_depth,
                                flush_interval_s=args.flush_interval,
                                stop_after_s=args.duration,
                                message_info=not is_events_executor(executor),
                                skip_repeats=args.skip_repeats)
            executor.add_node(tool.node)
            print(f'highway-record: recording to {writer.path}', file=sys.stderr, flush=True)
            spin_until_stopped(recorder, executor, stop, args.ready_file, args.ack_file)
            recorder.drain(executor)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if recorder is not None and not tool.status:
        print(f'highway-record: {recorder.summary()}', file=sys.stderr, flush=True)
    return tool.status


def spin_until_stopped(recorder, executor, stop, ready_file=None, ack_file=None):
    """Spin until ``stop`` holds a signal, the recorder is done or the context shut down.

    ``ready_file`` (a path) is created once every subscription has a matched publisher;
    ``ack_file`` once a message of every topic of :data:`TICK_TOPICS` is in the bag: only
    then have all their publishers matched the recorder, which the simulator cannot see.
    """
    import rclpy

    ready, acked = ready_file is None, ack_file is None
    ticks = {recorder._resolve(t) for t in TICK_TOPICS}
    while rclpy.ok() and not recorder.done and not stop:
        executor.spin_once(timeout_sec=0.1 if ready and acked else 0.01)
        if not ready and recorder.subscriptions and all(
                sub.get_publisher_count() > 0 for sub in recorder.subscriptions.values()
                if sub is not None):                # None: a topic it cannot record
            pathlib.Path(ready_file).write_text('ready\n')
            ready = True
        if not acked and ticks <= recorder.registered:
            pathlib.Path(ack_file).write_text('recorded\n')
            acked = True


def main(argv=None):
    """``highway-record``: record to a new bag directory; exit 0 after SIGINT/SIGTERM."""
    import rclpy.utilities

    argv = sys.argv if argv is None else [sys.argv[0]] + list(argv)
    args = build_parser().parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    return run(args, ros_args=argv)


def node_main(args=None):
    """ROS executable ``bag_recorder``: the same recorder configured by ROS parameters.

    Parameters: ``output`` (bag directory, required), ``topics`` (string array, default: the
    interface topics), ``compression`` (none, zstd, lz4), ``all_topics`` (bool).
    """
    import rclpy

    recorder = None
    with ToolNode('bag_recorder', 'bag_recorder', args) as tool:
        node = tool.node
        output = node.declare_parameter('output', '').value
        topics = node.declare_parameter('topics', list(GRAPH_TOPICS)).value
        compression = node.declare_parameter('compression', 'zstd').value
        all_topics = node.declare_parameter('all_topics', False).value
        if not output:
            raise BagError('parameter output (the bag directory) is required')
        writer = BagWriter(output, compression=compression)
        tool.on_exit.append(writer.close)
        recorder = Recorder(node, writer, topics=topics, all_topics=all_topics)
        node.get_logger().info(f'recording to {writer.path}')
        rclpy.spin(node)
    if recorder is not None:
        print(f'bag_recorder: {recorder.summary()}', file=sys.stderr)
    return tool.status


if __name__ == '__main__':
    sys.exit(main())
