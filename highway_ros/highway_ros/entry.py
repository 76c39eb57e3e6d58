"""The node executables' entry points: a stop request while a node's module loads ends quietly.

A node module imports rclpy, numpy, numba and torch before its ``main()`` runs, which takes
seconds (more on a loaded machine). Ctrl-C in a terminal reaches every process of the
launch at once, and one that is still importing would print a ``KeyboardInterrupt``
traceback from deep inside an import and end with -SIGINT. Each executable therefore starts
here: this module imports nothing heavy, treats SIGINT and SIGTERM during the import as the
request to stop that they are (exit status 0 and one line, as ``runtime.main_of`` does once
the node runs) until the node's ``main()`` installs its own handlers, its first step.
"""

import importlib
import os
import signal
import sys

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _stop_while_starting(name):
    """The guard's handler: nothing is built yet, so the process ends here and now.

    It exits instead of raising: an exception raised in the middle of an import can be
    swallowed by a library's broad ``except`` (numba's compiler callbacks print one and go
    on), and the process would then run on with its stop request lost.
    """
    def handler(signum, frame):
        print(f'{name}: stopped by {signal.Signals(signum).name} while starting',
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(0)
    return handler


def run_guarded(target, name):
    """Import ``target`` ('module:function') and call it, a stop request ending it quietly.

    A SIGINT or SIGTERM before the function has installed its own handlers ends the process
    with status 0 and one line. ``name`` is the executable's name, for that line. The
    function's return value (or its ``SystemExit``) is the process's exit status, as for
    any console script.
    """
    module_name, _, function = target.partition(':')
    for signum in STOP_SIGNALS:
        signal.signal(signum, _stop_while_starting(name))
    return getattr(importlib.import_module(module_name), function)()


EXECUTABLES = {
    'highway_sim': 'sim_node.highway_sim_node:main',
    'dqn_policy': 'decision_node.dqn_policy_node:main',
    'trajectory_planner': 'planner_node.trajectory_planner_node:main',
    'longitudinal_controller': 'controller_node.longitudinal_controller_node:main',
    'bag_recorder': 'highway_bringup.record:node_main',
    'foxglove_view': 'highway_bringup.foxglove_view_node:main',
    'graph_watch': 'highway_bringup.graph_watch_node:main',
    'discovery_server': 'highway_bringup.discovery_server_node:main',
    'highway-record': 'highway_bringup.record:main',
}
"""Executable name -> the 'module:function' it runs (the packages' ``console_scripts``): the
node executables, and ``highway-record``, which ``highway-run`` starts beside them."""


def _executable(name):
    def main():
        return run_guarded(EXECUTABLES[name], name)
    main.__name__ = main.__qualname__ = name
    main.__doc__ = f'The ``{name}`` executable ({EXECUTABLES[name]}), guarded while it loads.'
    return main


highway_sim = _executable('highway_sim')
dqn_policy = _executable('dqn_policy')
trajectory_planner = _executable('trajectory_planner')
longitudinal_controller = _executable('longitudinal_controller')
bag_recorder = _executable('bag_recorder')
foxglove_view = _executable('foxglove_view')
graph_watch = _executable('graph_watch')
discovery_server = _executable('discovery_server')
highway_record = _executable('highway-record')


def main(argv=None):
    """``python -m highway_ros.entry NAME [ARGS...]``: run executable NAME with ARGS, guarded.

    This is how ``highway-run`` starts its nodes with its own interpreter.
    """
    argv = sys.argv if argv is None else argv
    if len(argv) < 2 or argv[1] not in EXECUTABLES:
        print(f'usage: python -m highway_ros.entry {{{",".join(EXECUTABLES)}}} [ARGS...]',
              file=sys.stderr)
        return 2
    name = argv[1]
    sys.argv = [name, *argv[2:]]
    return run_guarded(EXECUTABLES[name], name)


if __name__ == '__main__':
    sys.exit(main())
