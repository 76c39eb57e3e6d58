"""``graph_watch``: wait until nodes started elsewhere are on the graph (and, optionally, gone).

Used by ``highway-run --nodes`` (in its own process, as a :class:`GraphWatch`) and by the
launch file when it starts part of the graph: ``graph_watch --expect dqn_policy,
trajectory_planner --timeout 60`` exits 0 once both nodes are seen, or 1 with a line naming
the missing ones; ``--until-gone highway_sim`` then waits until that node has left the graph
(the simulator leaves at the end of the run). The node itself publishes and subscribes to
nothing; it reads the graph that discovery builds.
"""

import argparse
import os
import sys
import time

import rclpy
from rclpy.signals import SignalHandlerOptions

from .hosts import DDS_VARIABLES, discovery_summary

POLL_S = 0.05
"""How often the graph is read [s, wall]."""


class GraphWatch:
    """A bare node in a context of its own that reads the names of the nodes on the graph."""

    def __init__(self, env=None, name='highway_graph_watch'):
        # The rmw reads the discovery settings from the environment when the context starts.
        for key in DDS_VARIABLES:
            if env is not None and key in env:
                os.environ[key] = env[key]
        self.context = rclpy.Context()
        domain = int(os.environ.get('ROS_DOMAIN_ID') or 0)
        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context, enable_rosout=False,
                                      start_parameter_services=False)
        self.name = name
        self.seen = set()

    def names(self):
        """The node names on the graph now (without namespaces); remembers them as seen."""
        names = {name for name, _ in self.node.get_node_names_and_namespaces()}
        self.seen |= names
        return names

    def wait_for(self, expected, timeout_s, keep_going=lambda: True):
        """Wait until every node of ``expected`` is on the graph; return those still missing.

        Stops early (returning what is missing then) once ``keep_going()`` is false.
        """
        deadline = time.monotonic() + timeout_s
        missing = set(expected)
        while missing and time.monotonic() < deadline and keep_going():
            missing = set(expected) - self.names()
            if missing:
                time.sleep(POLL_S)
        return missing

    def gone(self, name):
        """Whether ``name`` was seen on the graph and has left it."""
        return name in self.seen and name not in self.names()

    def close(self):
        """Destroy the node and shut its context down."""
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def main(argv=None):
    """Entry point of ``graph_watch``."""
    parser = argparse.ArgumentParser(prog='graph_watch', description=__doc__)
    parser.add_argument('--expect', required=True,
                        help='comma-separated node names to wait for')
    parser.add_argument('--timeout', type=float, default=60.0,
                        help='give up after this many seconds [s, wall]')
    parser.add_argument('--until-gone', default='', metavar='NODE',
                        help='then wait until this node has left the graph')
    args, _ = parser.parse_known_args(argv)       # the launch appends --ros-args
    expected = [n for n in args.expect.split(',') if n]
    if not args.timeout > 0:
        parser.error('--timeout must be > 0')
    watch = GraphWatch(name='graph_watch')
    try:
        missing = watch.wait_for(expected, args.timeout)
        if missing:
            seen = ', '.join(sorted(watch.seen - {watch.name})) or 'none'
            print(f"graph_watch: node(s) {', '.join(sorted(missing))} not on the graph after "
                  f'{args.timeout:.0f} s ({discovery_summary(os.environ)}; nodes seen: {seen});'
                  ' see docs/deployment.md', file=sys.stderr)
            return 1
        print(f"graph_watch: {', '.join(expected)} on the graph", flush=True)
        while args.until_gone and not watch.gone(args.until_gone):
            time.sleep(POLL_S * 4)
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        watch.close()


if __name__ == '__main__':
    sys.exit(main())
