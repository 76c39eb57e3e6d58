"""Benchmark of the node graph: real-time factor, tick latency and CPU use, as a user runs it.

Runs ``highway-run`` (four node processes over Fast DDS) and prints what its summaries measure:
- lockstep: real-time factor over the episodes (target >= 20: a 70 s episode in < 3.5 s),
  wall time per 70 s of simulated driving, tick latency from the simulator's publish of a tick
  to the arrival of its path and command (target p99 < 10 ms); with rclpy's EventsExecutor
  (the default), with the run recorded to an MCAP bag, and with the SingleThreadedExecutor;
- real time (5 Hz): CPU use of each node while the episode runs.
Figures go to docs/benchmarks.md by hand; run on an otherwise idle machine.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile


def run(args, env_extra=None, record=False):
    """Run highway-run with ``args``; return its summary dict."""
    with tempfile.TemporaryDirectory() as out:
        env = {**os.environ, **(env_extra or {})}
        flags = [] if record else ['--no-record']
        result = subprocess.run([sys.executable, '-m', 'highway_bringup.run', '--out', out,
                                 *flags, '--no-filmstrip', '--json', *args],
                                capture_output=True, text=True, env=env, timeout=1200)
        if result.returncode != 0:
            raise SystemExit(f'highway-run failed:\n{result.stderr[-3000:]}')
        with open(os.path.join(out, 'summary.json')) as f:
            return json.load(f)


def report_lockstep(label, summary):
    lat = summary['tick_latency_ms']
    ticks = sum(r['steps'] for r in summary['results'])
    print(f"lockstep, {label}: {summary['episodes']} episodes, {ticks} ticks, "
          f"{summary['sim_s']:.1f} s simulated in {summary['wall_s']:.2f} s: real-time factor "
          f"{summary['realtime_factor']:.1f} (a 70 s episode in "
          f"{70.0 / summary['realtime_factor']:.2f} s); tick latency p50 {lat['p50']:.2f} ms, "
          f"p99 {lat['p99']:.2f} ms")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--episodes', type=int, default=5)
    parser.add_argument('--seed', type=int, default=2_000_000_000)
    parser.add_argument('--realtime-seed', type=int, default=2_000_000_001,
                        help='the real-time run drives this one episode (24 s with the '
                             'shipped oncoming-full policy)')
    args = parser.parse_args(argv)
    common = ['--episodes', str(args.episodes), '--seed', str(args.seed)]
    report_lockstep('EventsExecutor', run(common))
    report_lockstep('EventsExecutor, recorded to MCAP', run(common, record=True))
    report_lockstep('SingleThreadedExecutor', run(common, {'HIGHWAY_EXECUTOR': 'single'}))
    rt = run(['--episodes', '1', '--seed', str(args.realtime_seed), '--clock-mode',
              'realtime'])
    pct = rt['cpu_pct']
    print(f"real time (5 Hz), {rt['sim_s']:.1f} s: CPU while running "
          f"{sum(pct.values()):.1f} % of one core: "
          + ', '.join(f'{k} {v:.1f} %' for k, v in sorted(pct.items())))


if __name__ == '__main__':
    main()
