"""How a node process runs: its environment, its executor and the Jazzy ``main()`` idiom."""

import os
import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions


def default_environment():
    """Keep discovery on this machine unless the user chose otherwise (DESIGN.md)."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def make_executor(switch='HIGHWAY_EXECUTOR'):
    """Return the executor the nodes spin in.

    rclpy's EventsExecutor where it exists (measured: tick latency p50 6.5 ms against 17 ms
    with the SingleThreadedExecutor in the four-node graph; the recorder takes several times
    as many messages per second with it), else the single-threaded one; the environment
    variable ``switch`` set to ``single`` forces the latter.
    """
    if os.environ.get(switch, 'events') == 'events':
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:       # older rclpy
            pass
    return SingleThreadedExecutor()


class _StopRequest:
    """SIGINT/SIGTERM as a request that the spin loop answers between callbacks.

    rclpy's own handlers shut the context down at once, in the middle of whatever callback
    runs (a timer that publishes then raises "publisher's context is invalid", and the
    executor's wait fails with a conversion error). Here a signal only sets a flag; the loop
    stops after the callback in progress and the node is destroyed in order.
    """

    def __init__(self):
        self.requested = False

    def __call__(self, signum, frame):
        self.requested = True

    def install(self):
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self)


def main_of(node_class, args=None):
    """The Jazzy ``main()`` idiom: init, spin until Ctrl-C or the node is done, clean up.

    A node signals the end of its work by setting ``node.done`` (and ``node.exit_code``). A
    parameter error (ValueError while constructing the node) is printed as one line and the
    process exits with status 2. SIGINT and SIGTERM end the process with status 0 in every
    state: while the node is built (numba may be compiling: it stops once built), while it
    waits for messages that do not come, or in the middle of a tick (the loop stops after
    that callback). A node with a ``health`` (:class:`highway_ros.health.Health`) sends its
    last ``/diagnostics`` report on the way out.
    """
    default_environment()
    # From here on a signal only sets the flag: raised as KeyboardInterrupt while the node is
    # built, it would land in whatever runs then (numba's compiler callbacks print it and go
    # on). A node asked to stop while it is built stops once it is built.
    stop = _StopRequest()
    stop.install()
    rclpy.init(args=args if args is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = node_class()
    except ValueError as exc:
        print(f'{node_class.__name__}: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = make_executor()
    try:
        executor.add_node(node)
        while not stop.requested and rclpy.ok() and not getattr(node, 'done', False):
            executor.spin_once(timeout_sec=0.1)
        return 0 if stop.requested else getattr(node, 'exit_code', 0)
    except ExternalShutdownException:
        return 0
    finally:
        health = getattr(node, 'health', None)
        if health is not None and rclpy.ok():
            health.final()          # the counts of its last second are not lost with it
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
