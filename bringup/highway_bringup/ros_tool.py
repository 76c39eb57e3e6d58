"""What the recorder and the player share: message classes, QoS, a tool's node session.

The QoS is the one that matches the recorded (or seen) publishers. rclpy is imported inside
the functions so that importing this module stays free of ROS.
"""

import importlib
import os
import sys
import threading

from highway_bringup.rosbag import BagError

DEFAULT_QOS_DEPTH = 100
"""Keep-last depth of the tools' subscriptions and publishers: room for a burst, no drop."""

TEARDOWN_GRACE_S = 15.0
"""Longest a tool waits for DDS to destroy its node and context once its work is done [s]."""


def message_class(type_name):
    """Return the Python class of ``pkg/msg/Type``; BagError if it is not installed."""
    parts = type_name.split('/')
    pkg, name = parts[0], parts[-1]
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        raise BagError(f'message type {type_name} is not installed') from None


def matching_qos(offered, depth):
    """The QoS that matches every offered profile (list of dicts), as rosbag2 adapts it.

    Reliable unless one of the profiles is best effort, transient local only if all of them
    are (none: reliable and volatile), keep-last ``depth``.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    best_effort = any(p.get('reliability') == 'best_effort' for p in offered)
    transient = bool(offered) and all(p.get('durability') == 'transient_local'
                                      for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient
        else DurabilityPolicy.VOLATILE)


class ToolNode:
    """One node in a fresh rclpy context for a command-line tool: the Jazzy ``main()`` idiom.

    ``with ToolNode(prog, node_name, ros_args) as tool:`` runs the block with ``tool.node``
    (discovery kept on this machine unless the user chose otherwise). Ctrl-C and an external
    shutdown end the block quietly; a :class:`BagError` ends it with one line ``prog: message``
    on stderr and ``tool.status`` 2 (else 0). Leaving, the callables of ``tool.on_exit`` run
    in order (the recorder finishes its bag there), then the node is destroyed and the context
    shut down. Should that DDS teardown hang (a participant that never finishes deleting),
    the process exits with its status after ``teardown_grace_s`` and one line saying so: the
    work is done by then. ``init_options`` go to ``rclpy.init``.
    """

    def __init__(self, prog, node_name, ros_args=None, on_exit=(),
                 teardown_grace_s=TEARDOWN_GRACE_S, **init_options):
        self.prog = prog
        self.node_name = node_name
        self.ros_args = ros_args
        self.on_exit = list(on_exit)
        self.teardown_grace_s = float(teardown_grace_s)
        self.init_options = init_options
        self.node = None
        self.status = 0

    def __enter__(self):
        """Initialise rclpy and create the node; returns the session."""
        import rclpy

        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        try:
            rclpy.init(args=self.ros_args, **self.init_options)
            self.node = rclpy.create_node(self.node_name)
        except BaseException:
            self._close()
            raise
        return self

    def __exit__(self, kind, exc, tb):
        """Report a BagError, swallow Ctrl-C and an external shutdown, then clean up."""
        from rclpy.executors import ExternalShutdownException

        quiet = kind is not None and issubclass(kind, (KeyboardInterrupt,
                                                       ExternalShutdownException))
        if isinstance(exc, BagError):
            print(f'{self.prog}: {exc}', file=sys.stderr)
            self.status = 2
        self._close()
        return quiet or isinstance(exc, BagError)

    def _close(self):
        import rclpy

        try:
            for close in self.on_exit:
                close()
        finally:
            watchdog = threading.Timer(self.teardown_grace_s, self._give_up_teardown)
            watchdog.daemon = True
            watchdog.start()
            try:
                if self.node is not None:
                    self.node.destroy_node()
                rclpy.try_shutdown()
            finally:
                watchdog.cancel()

    def _give_up_teardown(self):
        print(f'{self.prog}: the DDS teardown took more than {self.teardown_grace_s:g} s; '
              'exiting without it', file=sys.stderr, flush=True)
        os._exit(self.status)
