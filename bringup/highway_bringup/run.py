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
import signal
import subprocess
import sys
import time

from . import params_file

NODES = {
    'highway_sim': 'sim_node.highway_sim_node',
    'dqn_policy': 'decision_node.dqn_policy_node',
    'trajectory_planner': 'planner_node.trajectory_planner_node',
    'longitudinal_controller': 'controller_node.longitudinal_controller_node',
}
"""Executable name -> module of the four nodes."""

RECORDER_MODULE = 'highway_bringup.record'
FOXGLOVE_MODULE = 'highway_bringup.foxglove_view_node'
FOXGLOVE_PORT = 8765
LOCKSTEP_PATH_WAIT_S = 1.0
"""How long the decision node waits for the previous tick's path in lockstep [s, wall]."""
CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid):
    """User + system CPU time of a running process [s] (None if it is gone)."""
    try:
        fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def graph_environment(domain_id=None):
    """The environment of the graph's processes: own domain, discovery on localhost only."""
    env = dict(os.environ)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    elif 'ROS_DOMAIN_ID' not in env:
        env['ROS_DOMAIN_ID'] = str(100 + os.getpid() % 100)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('PYTHONUNBUFFERED', '1')
    # The nodes multiply tiny matrices; a BLAS thread pool only spins (measured: the decision
    # node used 48 % of a core with OpenBLAS's default threads in a lockstep run).
    for name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        env.setdefault(name, '1')
    return env


class Graph:
    """The node processes of one run."""

    def __init__(self, out_dir, env):
        self.out_dir = pathlib.Path(out_dir)
        self.log_dir = self.out_dir / 'logs'
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.procs = {}
        self.commands = {}
        self.cpu = {}
        self.cpu_trace = []          # (unix time, {name: CPU seconds}) while running

    def start(self, name, command):
        """Start one process with its output in ``logs/<name>.log``."""
        log = open(self.log_dir / f'{name}.log', 'ab')       # noqa: SIM115 (lives with proc)
        self.commands[name] = command
        self.procs[name] = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                            env=self.env, start_new_session=True)
        log.close()

    def restart(self, name):
        """Start a process again with the command it was started with."""
        self.start(name, self.commands[name])
        self.write_pids()

    def write_pids(self):
        """Write ``logs/pids.json`` (node -> pid), for tools that watch or signal the nodes."""
        pids = {n: p.pid for n, p in self.procs.items()}
        (self.log_dir / 'pids.json').write_text(json.dumps(pids, indent=2) + '\n')

    def dead(self, exclude=()):
        """Names of processes that have exited, with their codes."""
        return {n: p.returncode for n, p in self.procs.items()
                if n not in exclude and p.poll() is not None}

    def sample_cpu(self):
        """Remember each live process's CPU time."""
        for name, proc in self.procs.items():
            value = cpu_seconds(proc.pid)
            if value is not None:
                self.cpu[name] = value
        self.cpu_trace.append((time.time(), dict(self.cpu)))

    def cpu_percent(self, start, end):
        """CPU use [% of one core] of each process between two unix times."""
        inside = [(t, c) for t, c in self.cpu_trace if start <= t <= end]
        if len(inside) < 2 or inside[-1][0] - inside[0][0] <= 0:
            return {}
        (t0, c0), (t1, c1) = inside[0], inside[-1]
        return {n: 100.0 * (c1[n] - c0.get(n, 0.0)) / (t1 - t0) for n in c1 if n in c0}

    def stop(self, grace_s=5.0):
        """SIGINT every live process, then SIGKILL what is left after ``grace_s``."""
        live = [p for p in self.procs.values() if p.poll() is None]
        for proc in live:
            try:
                os.killpg(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        for proc in live:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()

    def log_tail(self, name, lines=15):
        """Last lines of a process's log."""
        path = self.log_dir / f'{name}.log'
        text = path.read_text(errors='replace') if path.exists() else ''
        return '\n'.join(text.splitlines()[-lines:])


def node_command(name, params, overrides):
    """Command line of one node: python -m module --ros-args --params-file F -p name:k:=v ...

    The overrides name the node: a plain ``-p k:=v`` is a wildcard rule, which the node's own
    section of the params file would beat.
    """
    module = NODES[name]
    command = [sys.executable, '-m', module, '--ros-args', '--params-file', str(params)]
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
    parser.add_argument('--scenario', choices=['overtake', 'oncoming'], default='oncoming')
    parser.add_argument('--episodes', type=int, default=3, help='episodes to run (>= 1)')
    parser.add_argument('--seed', type=int, default=2_000_000_000,
                        help='episode i runs seed + i (default: the first test seed)')
    parser.add_argument('--policy', default='',
                        help='shipped policy name or checkpoint path (default: the best '
                             'shipped policy of the scenario)')
    parser.add_argument('--clock-mode', choices=['lockstep', 'realtime'], default='lockstep')
    parser.add_argument('--realtime-factor', type=float, default=1.0,
                        help='realtime mode: speed relative to wall time')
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
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error('--episodes must be >= 1')
    if not args.realtime_factor > 0:
        parser.error('--realtime-factor must be > 0')
    return args


def recorder_available():
    """Whether the MCAP recorder module is installed."""
    import importlib.util
    return importlib.util.find_spec(RECORDER_MODULE) is not None


def run_files(out):
    """Create the output folder; return the paths of what a run writes there, by role.

    What a previous run left there that this one writes again is removed first (the bag is
    removed when the recorder starts).
    """
    (out / 'logs').mkdir(parents=True, exist_ok=True)
    # The recorder's handshake files are internal: they go with the logs.
    files = {'summary': out / 'summary.json',
             'ready': (out / 'logs' / 'recorder.ready').resolve(),
             'ack': (out / 'logs' / 'recorder.ack').resolve(),
             'decisions': out / 'decisions.jsonl', 'bag': out / 'bag',
             'filmstrip': (out / 'episode0.png').resolve()}
    for role in ('summary', 'ready', 'ack', 'decisions'):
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
    if args.clock_mode == 'lockstep':
        # The previous tick's path was published before this tick existed: waiting for it is
        # bounded by its delivery, and a shorter wait would let the load decide the action.
        policy['path_wait_s'] = LOCKSTEP_PATH_WAIT_S
    return {'dqn_policy': policy, 'trajectory_planner': {**common, 'solver': args.solver},
            'longitudinal_controller': common, 'highway_sim': sim}


def start_graph(graph, params, overrides, files, record):
    """Start the recorder (if ``record``), then the nodes; write ``logs/pids.json``."""
    if record:
        if files['bag'].exists():
            import shutil
            shutil.rmtree(files['bag'])
        graph.start('recorder', [sys.executable, '-m', RECORDER_MODULE, '-o', str(files['bag']),
                                 '--ready-file', str(files['ready']), '--ack-file',
                                 str(files['ack']), '--skip-repeats'])
    for name, values in overrides.items():
        graph.start(name, node_command(name, params, values))
    graph.write_pids()


def supervise(graph, timeout_s, max_respawns, respawns):
    """Wait until the simulator exits; restart another node that dies, ``max_respawns`` times.

    ``respawns`` (node -> restarts) is updated in place. Returns the nodes that died and were
    not restarted (node -> exit status), or {} once the simulator has exited or the
    ``timeout_s`` passed.
    """
    failed = {}
    deadline = time.monotonic() + timeout_s
    while graph.procs['highway_sim'].poll() is None:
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


def report_failure(graph, failed, sim_code, timeout_s):
    """Print why a run gave no summary: the nodes that died, with their logs' ends."""
    died = failed or {'highway_sim': sim_code}
    for name, code in died.items():
        print(f'highway-run: node {name} exited with status {code}; its log ends:\n'
              f'{graph.log_tail(name)}', file=sys.stderr)
    if not died or all(code == 0 for code in died.values()):
        print(f'highway-run: no summary after {timeout_s:.0f} s', file=sys.stderr)


def complete_summary(files, graph, respawns, shield, record):
    """Add the runner's figures (CPU, respawns, shield, bag) to the summary file; return it."""
    summary = json.loads(files['summary'].read_text())
    summary['cpu_s'] = graph.cpu
    summary['respawns'] = respawns
    summary['shield'] = shield
    summary['cpu_pct'] = graph.cpu_percent(summary.get('started_unix_s', 0.0),
                                           summary.get('ended_unix_s', 0.0))
    if record:
        summary['bag'] = str(files['bag'])
    files['summary'].write_text(json.dumps(summary, indent=2) + '\n')
    return summary


def main(argv=None):
    """Entry point of ``highway-run``."""
    # 1. Arguments, the output folder, the nodes' parameters.
    args = parse_args(argv)
    params = args.params_file or params_file()
    if not pathlib.Path(params).is_file():
        print(f'highway-run: params file {params} not found', file=sys.stderr)
        return 2
    files = run_files(args.out)
    env = graph_environment(args.domain_id)
    graph = Graph(args.out, env)
    record = args.record and recorder_available()
    overrides = node_overrides(args, files, record)
    if args.foxglove is not None:
        # The view subscribes to the odometry too: the simulator waits for it as well.
        overrides['highway_sim']['min_subscribers'] += 1
    print(f"highway-run: {args.episodes} episode(s) of {args.scenario!r}, {args.clock_mode}, "
          f"shield {'on' if args.shield else 'off'}, "
          f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, logs in {graph.log_dir}",
          file=sys.stderr if args.json else sys.stdout)
    # 2. Start the graph and watch it until the simulator is done; then stop every node.
    interrupted = False
    failed = {}
    respawns = {}
    try:
        if args.foxglove is not None:
            graph.start('foxglove_view', [sys.executable, '-m', FOXGLOVE_MODULE, '--ros-args',
                                          '-p', f'foxglove_view:port:={args.foxglove}',
                                          '-p', f'foxglove_view:scenario:={args.scenario}'])
        start_graph(graph, params, overrides, files, record)
        failed = supervise(graph, args.timeout, args.respawn, respawns)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        graph.sample_cpu()
        graph.stop()
    # 3. The outcome: the summary, or why there is none.
    sim_code = graph.procs['highway_sim'].returncode
    if interrupted:
        print('highway-run: interrupted; nodes stopped', file=sys.stderr)
        return 130
    if failed or sim_code != 0 or not files['summary'].exists():
        report_failure(graph, failed, sim_code, args.timeout)
        return 1
    summary = complete_summary(files, graph, respawns, args.shield, record)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print_summary(summary, args.out)
    return 0


def print_summary(summary, out):
    """Human-readable summary of a run."""
    for r in summary['results']:
        print(f"  episode {r['episode']} (seed {r['seed']}): {r['status']:9s} after "
              f"{r['steps'] * 0.2:5.1f} s, mean speed {r['mean_speed_mps']:5.2f} m/s")
    lat = summary['tick_latency_ms']
    print(f"summary: {summary['episodes']} episodes, completed {summary['completion_pct']:.0f} %,"
          f" collisions {summary['collision_pct']:.0f} %, mean speed "
          f"{summary['mean_speed_mps']:.2f} m/s")
    print(f"  {summary['sim_s']:.1f} s simulated in {summary['wall_s']:.1f} s wall time: "
          f"real-time factor {summary['realtime_factor']:.1f}; tick latency p50 "
          f"{lat['p50'] or 0:.2f} ms, p99 {lat['p99'] or 0:.2f} ms")
    cpu = ', '.join(f'{k} {v:.1f} s' for k, v in summary.get('cpu_s', {}).items())
    print(f'  CPU time (start-up included): {cpu}')
    pct = summary.get('cpu_pct') or {}
    if pct:
        print(f'  CPU while running: {sum(pct.values()):.0f} % of one core ('
              + ', '.join(f'{k} {v:.0f} %' for k, v in pct.items()) + ')')
    print(f'  summary: {out / "summary.json"}, decisions: {out / "decisions.jsonl"}')
    if (out / 'episode0.png').exists():
        print(f'  filmstrip of the first episode: {out / "episode0.png"}')
    if summary.get('bag'):
        print(f"  bag: {summary['bag']} (inspect with: highway-bag info {summary['bag']})")


if __name__ == '__main__':
    sys.exit(main())
