"""``highway-run``: start the node graph, run episodes, print the summary, shut down.

Starts ``highway_sim``, ``dqn_policy``, ``trajectory_planner`` and ``longitudinal_controller``
as separate processes (and the MCAP recorder, unless ``--no-record``) with the shipped params
file, on a ``ROS_DOMAIN_ID`` of their own unless one is set and with discovery kept on this
machine. The simulator starts the first tick once the graph is connected, runs the episodes
and exits; the runner then prints the summary (completion, collisions, average velocity,
real-time factor, tick latency, CPU use per node; ``summary.json`` and one line per decision
in ``decisions.jsonl`` in ``--out``), stops the other nodes (SIGINT, then
SIGKILL after a grace period) and exits non-zero if a node died. What ``ros2 launch
highway_bringup highway.launch.py`` does on a ROS install.
"""

import argparse
import json
import os
import pathlib
import sys
import time

from . import LOCKSTEP_WAITS, hosts, params_file
from .processes import Graph
from .run_summary import complete_summary, print_summary

NODES = ('highway_sim', 'dqn_policy', 'trajectory_planner', 'longitudinal_controller')
"""Executable names of the four nodes (``highway_ros.entry.EXECUTABLES`` has their modules)."""

ENTRY_MODULE = 'highway_ros.entry'
"""Every node is started as ``python -m highway_ros.entry NAME``: a Ctrl-C while it still
imports ends it quietly (status 0), as it does once it runs."""

RECORDER_MODULE = 'highway_bringup.record'
FOXGLOVE_PORT = 8765


def graph_environment(domain_id=None, split=False, **discovery):
    """The environment of the graph's processes: own domain, discovery on localhost only.

    A ``split`` graph (part of it on other hosts) discovers beyond this host instead; the
    ``discovery`` settings given (range, static peers, server) win over the environment
    (``hosts.discovery_environment``).
    """
    env = dict(os.environ)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    elif 'ROS_DOMAIN_ID' not in env:
        env['ROS_DOMAIN_ID'] = str(100 + os.getpid() % 100)
    hosts.discovery_environment(env, split, **discovery)
    env.setdefault('PYTHONUNBUFFERED', '1')
    # The nodes multiply tiny matrices; a BLAS thread pool only spins (measured: the decision
    # node used 48 % of a core with OpenBLAS's default threads in a lockstep run).
    for name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        env.setdefault(name, '1')
    return env


def node_command(name, params, overrides):
    """Command line of one node: ``python -m highway_ros.entry name --ros-args ...``.

    ``--params-file F -p name:k:=v ...`` follow; the overrides name the node: a plain
    ``-p k:=v`` is a wildcard rule, which the node's own section of the params file would
    beat.
    """
    if name not in NODES:
        raise ValueError(f'unknown node {name!r}: one of {NODES}')
    command = [sys.executable, '-m', ENTRY_MODULE, name, '--ros-args', '--params-file',
               str(params)]
    for key, value in overrides.items():
        if value == '':
            continue                  # rcl cannot parse 'k:='; the params file has ''
        if isinstance(value, bool):
            value = 'true' if value else 'false'
        command += ['-p', f'{name}:{key}:={value}']
    return command


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults in the help, but not for switches nor where the help names its default."""

    def _get_help_string(self, action):
        keep = action.nargs == 0 or 'default' in (action.help or '')
        return action.help if keep else super()._get_help_string(action)


def parse_args(argv):
    parser = argparse.ArgumentParser(
        prog='highway-run', description=__doc__, formatter_class=_HelpFormatter)
    parser.add_argument('--scenario', choices=['overtake', 'oncoming', 'highway', 'mixed'],
                        default='oncoming',
                        help="scenario (default: oncoming; highway and mixed are driven by the "
                             "'mixed' generalist unless --policy names another)")
    parser.add_argument('--episodes', type=int, default=3, help='episodes to run (>= 1)')
    parser.add_argument('--seed', type=int, default=2_000_000_000,
                        help='episode i runs seed + i (default: the first test seed)')
    parser.add_argument('--policy', default='',
                        help='shipped policy name or checkpoint path (default: the best '
                             'shipped policy of the scenario)')
    parser.add_argument('--clock-mode', choices=['lockstep', 'realtime'], default='lockstep')
    parser.add_argument('--realtime-factor', type=float, default=1.0,
                        help='realtime mode: speed relative to wall time')
    parser.add_argument('--lockstep-wait', type=float, default=None, metavar='S',
                        help="lockstep mode: how long each node waits for a tick's late path "
                             'before it goes on without it [s, wall] (default: decision 1.0, '
                             'controller and simulator 0.5); a long wait makes a run equal '
                             'the in-process episode on any load, but a node that is down '
                             'then costs S per tick')
    parser.add_argument('--solver', choices=['osqp', 'closed_form'], default='osqp',
                        help='how the planner solves its QP')
    parser.add_argument('--params-file', type=pathlib.Path, default=None,
                        help='ROS params YAML (default: the shipped highway.yaml)')
    parser.add_argument('--out', type=pathlib.Path, default=pathlib.Path('out/run'),
                        help='folder for the summary, the logs, the filmstrip and the bag')
    parser.add_argument('--no-shield', dest='shield', action='store_false',
                        help="turn the safety shield of the decision node off (the paper's "
                             'agent alone)')
    parser.add_argument('--no-record', dest='record', action='store_false',
                        help='do not record the run to an MCAP bag')
    parser.add_argument('--no-filmstrip', dest='filmstrip', action='store_false',
                        help='do not write the filmstrip PNG of the first episode')
    parser.add_argument('--timeout', type=float, default=600.0,
                        help='give up after this many seconds of wall time')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else one of its own)')
    parser.add_argument('--respawn', type=int, default=0, metavar='N',
                        help='restart a node other than the simulator that dies, at most N '
                             'times per node (it rejoins the running episode)')
    parser.add_argument('--json', action='store_true',
                        help='print the summary as JSON on stdout instead of the text (the '
                             'start line goes to stderr)')
    parser.add_argument('--foxglove', type=int, nargs='?', const=FOXGLOVE_PORT, default=None,
                        metavar='PORT', help='serve the run live to Foxglove on ws://localhost:'
                        f'PORT (default {FOXGLOVE_PORT}); see docs/visualisation.md')
    parser.add_argument('--foxglove-wait', type=float, default=0.0, metavar='S',
                        help='with --foxglove: hold the first tick until a Foxglove client '
                             'subscribes, at most S seconds (default 0: start at once)')
    hosts.add_arguments(parser)
    args = parser.parse_args(argv)
    hosts.check_arguments(args, parser)
    check_arguments(args, parser)
    return args


def check_arguments(args, parser):
    """Exit with a usage error naming the flag whose value is out of range."""
    if args.episodes < 1:
        parser.error('--episodes must be >= 1')
    if not args.realtime_factor > 0:
        parser.error('--realtime-factor must be > 0')
    if args.lockstep_wait is not None and not 0 < args.lockstep_wait < float('inf'):
        parser.error('--lockstep-wait must be a number of seconds > 0')
    if not 0 <= args.foxglove_wait < float('inf'):
        parser.error('--foxglove-wait must be a number of seconds >= 0')
    if args.foxglove_wait > 0 and args.foxglove is None:
        parser.error('--foxglove-wait needs --foxglove')


def recorder_available():
    """Whether the MCAP recorder module is installed."""
    import importlib.util
    return importlib.util.find_spec(RECORDER_MODULE) is not None


def run_files(out, filmstrip=True):
    """Create the output folder; return the paths of what a run writes there, by role.

    What a previous run left there that this one writes again is removed first (the bag is
    removed when the recorder starts; the filmstrip only where this run draws one).
    """
    (out / 'logs').mkdir(parents=True, exist_ok=True)
    # The recorder's handshake files are internal: they go with the logs.
    files = {'summary': out / 'summary.json',
             'ready': (out / 'logs' / 'recorder.ready').resolve(),
             'ack': (out / 'logs' / 'recorder.ack').resolve(),
             'decisions': out / 'decisions.jsonl', 'bag': out / 'bag',
             'filmstrip': (out / 'episode0.png').resolve()}
    for role in ('summary', 'ready', 'ack', 'decisions') + (('filmstrip',) if filmstrip else ()):
        files[role].unlink(missing_ok=True)
    return files


def node_overrides(args, files, record):
    """The parameters each node gets on its command line, by node, in the order of starting."""
    common = {'scenario.name': args.scenario}
    sim = {**common, 'episodes': args.episodes, 'seed': args.seed,
           'start_file': str(files['ready']) if record else '',
           'start_ack_file': str(files['ack']) if record else '',
           'clock_mode': args.clock_mode, 'realtime_factor': args.realtime_factor,
           'summary_path': str(files['summary'].resolve()),
           'min_subscribers': 4 if record else 3,
           'filmstrip_path': str(files['filmstrip']) if args.filmstrip else ''}
    policy = {**common, 'policy': args.policy, 'decision_log': str(files['decisions'].resolve()),
              'shield.enabled': args.shield}
    controller = dict(common)
    if args.clock_mode == 'lockstep':
        for values, node in ((policy, 'dqn_policy'), (controller, 'longitudinal_controller'),
                             (sim, 'highway_sim')):
            values.update({name: args.lockstep_wait or seconds
                           for name, seconds in LOCKSTEP_WAITS[node].items()})
    from decision_node.trained_with import trained_node_parameters  # its path end, traffic
    trained = trained_node_parameters(args.policy)
    planner = {**common, 'solver': args.solver, **trained['trajectory_planner']}
    return {'dqn_policy': policy, 'trajectory_planner': planner,
            'longitudinal_controller': controller,
            'highway_sim': {**sim, **trained['highway_sim']}}


def foxglove_command(args):
    """Command line of the ``foxglove_view`` node of ``--foxglove``."""
    return [sys.executable, '-m', ENTRY_MODULE, 'foxglove_view', '--ros-args',
            '-p', f'foxglove_view:port:={args.foxglove}',
            '-p', f'foxglove_view:scenario:={args.scenario}',
            '-p', f'foxglove_view:wait_for_client_s:={float(args.foxglove_wait)}']


def start_graph(graph, params, overrides, files, record):
    """Start the recorder (if ``record``), then the nodes; write ``logs/pids.json``."""
    if record:
        if files['bag'].exists():
            import shutil
            shutil.rmtree(files['bag'])
        graph.start('recorder', [sys.executable, '-m', ENTRY_MODULE, 'highway-record', '-o',
                                 str(files['bag']), '--ready-file', str(files['ready']),
                                 '--ack-file', str(files['ack']), '--skip-repeats'])
    for name, values in overrides.items():
        graph.start(name, node_command(name, params, values))
    graph.write_pids()


def supervise(graph, timeout_s, max_respawns, respawns, running=None):
    """Wait until the run ends; restart another node than the simulator that dies.

    Each node is restarted at most ``max_respawns`` times. The run ends when the simulator
    exits, or when ``running()`` turns false (a graph whose simulator is elsewhere).
    ``respawns`` (node -> restarts) is updated in place. Returns the nodes that died and were
    not restarted (node -> exit status), or {} once the run has ended or the ``timeout_s``
    passed.
    """
    if running is None:
        def running():
            return graph.procs['highway_sim'].poll() is None
    failed = {}
    deadline = time.monotonic() + timeout_s
    while running():
        failed = graph.dead(exclude=('highway_sim',))
        for name in list(failed):
            if respawns.get(name, 0) < max_respawns:
                respawns[name] = respawns.get(name, 0) + 1
                print(f'highway-run: node {name} exited with status {failed.pop(name)}; '
                      f'restarting it ({respawns[name]} of {max_respawns})', file=sys.stderr)
                graph.restart(name)
        if failed or time.monotonic() > deadline:
            break
        graph.sample_cpu()
        time.sleep(0.05)
    return failed


def supervise_split(graph, args, env, respawns, start_nodes):
    """``supervise`` for a graph of which only ``args.nodes`` run here.

    Watches the graph, calls ``start_nodes()``, then waits (``--wait-timeout``) for the other
    nodes on the graph; raises ``hosts.GraphError`` naming those still missing. Without the
    simulator here the run ends when it has left the graph.
    """
    from .graph_watch_node import GraphWatch
    # The watch joins the graph before the nodes do: a short run could otherwise begin and
    # end (the simulator come and go) before the watch has discovered it.
    watch = GraphWatch(env, name=f'highway_run_{os.getpid()}')
    try:
        start_nodes()
        start = time.monotonic()
        missing = watch.wait_for(args.remote, args.wait_timeout,
                                 keep_going=lambda: not graph.dead())
        if graph.dead():
            return graph.dead()
        if missing:
            raise hosts.GraphError(hosts.missing_message(
                missing, args.nodes, env, time.monotonic() - start, watch.seen - {watch.name}))
        if 'highway_sim' in args.nodes:
            return supervise(graph, args.timeout, args.respawn, respawns)
        failed = supervise(graph, args.timeout, args.respawn, respawns,
                           running=lambda: not watch.gone('highway_sim'))
        if not failed and not watch.gone('highway_sim'):
            raise hosts.GraphError(f'highway-run: highway_sim still on the graph after '
                                   f'{args.timeout:.0f} s')
        return failed
    finally:
        watch.close()


def report_failure(graph, failed, sim_code, timeout_s):
    """Print why a run gave no summary: the nodes that died, with their logs' ends."""
    died = failed or {'highway_sim': sim_code}
    for name, code in died.items():
        print(f'highway-run: node {name} exited with status {code}; its log ends:\n'
              f'{graph.log_tail(name)}', file=sys.stderr)
    if not died or all(code == 0 for code in died.values()):
        print(f'highway-run: no summary after {timeout_s:.0f} s', file=sys.stderr)


def main(argv=None):
    """Entry point of ``highway-run``."""
    # 1. Arguments, the output folder, the nodes' parameters (of the nodes started here).
    args = parse_args(argv)
    params = args.params_file or params_file()
    if not pathlib.Path(params).is_file():
        print(f'highway-run: params file {params} not found', file=sys.stderr)
        return 2
    files = run_files(args.out, args.filmstrip)
    env = graph_environment(args.domain_id, bool(args.remote),
                            discovery_range=args.discovery_range,
                            static_peers=args.static_peers,
                            discovery_server=args.discovery_server)
    graph = Graph(args.out, env)
    sim_here = 'highway_sim' in args.nodes
    record = args.record and sim_here and recorder_available()   # its handshake is the sim's
    overrides = {name: values for name, values in node_overrides(args, files, record).items()
                 if name in args.nodes}
    if sim_here and args.remote:
        overrides['highway_sim']['start_timeout_s'] = (args.wait_timeout
                                                       + hosts.SPLIT_START_MARGIN_S)
    if sim_here and args.foxglove is not None:
        # The view subscribes to the odometry too: the simulator waits for it as well (and,
        # with --foxglove-wait, for as long as the view waits for its client).
        sim = overrides['highway_sim']
        sim['min_subscribers'] += 1
        if args.foxglove_wait > 0:
            from sim_node.runs import PARAMETERS
            default = next(value for name, value, _ in PARAMETERS if name == 'start_timeout_s')
            sim['start_timeout_s'] = max(sim.get('start_timeout_s', default),
                                         args.foxglove_wait + hosts.SPLIT_START_MARGIN_S)
    print_start(args, env, graph)
    # 2. Start the graph and watch it until the run is done; then stop every node.
    interrupted, failed, respawns, error = False, {}, {}, None
    try:
        if args.foxglove is not None:
            graph.start('foxglove_view', foxglove_command(args))
        if args.remote:
            failed = supervise_split(graph, args, env, respawns, lambda: start_graph(
                graph, params, overrides, files, record))
        else:
            start_graph(graph, params, overrides, files, record)
            failed = supervise(graph, args.timeout, args.respawn, respawns)
    except KeyboardInterrupt:
        interrupted = True
    except hosts.GraphError as problem:
        error = str(problem)
    finally:
        graph.sample_cpu()
        graph.stop()
    # 3. The outcome: the summary, or why there is none.
    if interrupted:
        print('highway-run: interrupted; nodes stopped', file=sys.stderr)
        return 130
    if error:
        print(error, file=sys.stderr)
        return 1
    return outcome(args, graph, files, failed, respawns, record)


def print_start(args, env, graph):
    """The run's first line: what runs, where its logs go (stderr with ``--json``)."""
    where = (f'; nodes here: {", ".join(args.nodes)}, elsewhere: {", ".join(args.remote)} '
             f'({hosts.discovery_summary(env)})' if args.remote
             else f", ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}")
    print(f"highway-run: {args.episodes} episode(s) of {args.scenario!r}, {args.clock_mode}, "
          f"shield {'on' if args.shield else 'off'}{where}, logs in {graph.log_dir}",
          file=sys.stderr if args.json else sys.stdout)


def outcome(args, graph, files, failed, respawns, record):
    """Print the summary (or why there is none); return the exit status."""
    if 'highway_sim' not in args.nodes:
        if failed:
            report_failure(graph, failed, 0, args.timeout)
            return 1
        local = {'nodes': args.nodes, 'cpu_s': graph.cpu, 'respawns': respawns,
                 'decisions': str(files['decisions'])}
        print(json.dumps(local, indent=2) if args.json else
              'highway-run: the simulator has left the graph (its host has the summary); '
              f"CPU time here: {', '.join(f'{k} {v:.1f} s' for k, v in graph.cpu.items())}; "
              f"decisions: {files['decisions']}")
        return 0
    sim_code = graph.procs['highway_sim'].returncode
    if failed or sim_code != 0 or not files['summary'].exists():
        report_failure(graph, failed, sim_code, args.timeout)
        return 1
    summary = complete_summary(files, graph, respawns, args.shield, record, args.filmstrip)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print_summary(summary, args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
