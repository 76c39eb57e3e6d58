"""How a node process runs: its environment, its executor and the Jazzy ``main()`` idiom."""

import os
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


def default_environment():
    """Keep discovery on this machine unless the user chose otherwise (DESIGN.md)."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def make_executor():
    """Return the executor the nodes spin in.

    rclpy's EventsExecutor where it exists (measured: tick latency p50 6.5 ms against 17 ms
    with the SingleThreadedExecutor in the four-node graph), else the single-threaded one;
    ``HIGHWAY_EXECUTOR=single`` forces the latter.
    """
    if os.environ.get('HIGHWAY_EXECUTOR', 'events') == 'events':
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:       # older rclpy
            pass
    return SingleThreadedExecutor()


def main_of(node_class, args=None):
    """The Jazzy ``main()`` idiom: init, spin until Ctrl-C or the node is done, clean up.

    A node signals the end of its work by setting ``node.done`` (and ``node.exit_code``). A
    parameter error (ValueError while constructing the node) is printed as one line and the
    process exits with status 2. An error raised by a callback after SIGINT or SIGTERM shut
    the context down (a publisher whose context is gone) is part of the shutdown, not a failure.
    """
    default_environment()
    rclpy.init(args=args if args is not None else sys.argv)
    try:
        node = node_class()
    except (KeyboardInterrupt, ExternalShutdownException):
        rclpy.try_shutdown()
        return 0
    except Exception as exc:
        if not rclpy.ok():              # SIGINT while the node was being built
            rclpy.try_shutdown()
            return 0
        if not isinstance(exc, ValueError):
            raise
        print(f'{node_class.__name__}: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = make_executor()
    status = 0
    try:
        executor.add_node(node)
        while rclpy.ok() and not getattr(node, 'done', False):
            executor.spin_once(timeout_sec=0.1)
        status = getattr(node, 'exit_code', 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return status
