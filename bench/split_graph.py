"""Benchmark of the node graph split over two hosts: tick latency across a network link.

Runs the same lockstep episodes (the shipped oncoming policy, shield on) three ways, in turn,
``--repeats`` times:
- one host: ``highway-run`` with the four nodes here (discovery on localhost);
- split, UDP: two network namespaces joined by a veth pair (``highway_bringup.netns``), the
  simulator and the controller in one (``highway-run --nodes sim,controller``), the decision
  node and the planner in the other (``--nodes decision,planner``), discovery by static peers
  without multicast, Fast DDS restricted to UDPv4 (``FASTDDS_BUILTIN_TRANSPORTS``), so every
  sample crosses the link;
- split, default transports: the same with Fast DDS's default transports (shared memory and
  UDPv4).
Prints per run the real-time factor, the tick latency (the simulator's publish of a tick to
the arrival of its path and command) p50 / p99 and the bytes that crossed the link. Needs root
and iproute2; the figures go to docs/benchmarks.md by hand.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

from highway_bringup import netns


def runner(out, nodes, domain_id, args, peer=None):
    """The command line of one host's ``highway-run``."""
    command = [sys.executable, '-m', 'highway_bringup.run', '--out', out, '--nodes', nodes,
               '--domain-id', str(domain_id), '--episodes', str(args.episodes), '--seed',
               str(args.seed), '--no-record', '--no-filmstrip', '--json']
    if peer:
        command += ['--discovery-range', 'localhost', '--static-peers', peer]
    return command


def one_host(args, domain_id):
    """Summary of the graph on this host."""
    with tempfile.TemporaryDirectory() as out:
        result = subprocess.run(runner(out, 'all', domain_id, args), capture_output=True,
                                text=True, timeout=1200)
        if result.returncode != 0:
            raise SystemExit(f'highway-run failed:\n{result.stderr[-3000:]}')
        with open(os.path.join(out, 'summary.json')) as f:
            return json.load(f), 0


def split(args, domain_id, pair, env_extra):
    """Summary of the graph split over ``pair``, and the bytes that crossed the link."""
    env = {**os.environ, **env_extra}
    a, b = pair.addresses
    before = pair.link_bytes(0) + pair.link_bytes(1)
    with tempfile.TemporaryDirectory() as out:
        other = subprocess.Popen(pair.command(1, runner(out + '/b', 'decision,planner',
                                                        domain_id, args, a)),
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                 env=env)
        result = subprocess.run(pair.command(0, runner(out + '/a', 'sim,controller',
                                                       domain_id, args, b)),
                                capture_output=True, text=True, env=env, timeout=1200)
        _, err = other.communicate(timeout=120)
        if result.returncode != 0 or other.returncode != 0:
            raise SystemExit(f'split run failed:\n{result.stderr[-3000:]}\n{err[-3000:]}')
        with open(os.path.join(out, 'a', 'summary.json')) as f:
            summary = json.load(f)
    return summary, pair.link_bytes(0) + pair.link_bytes(1) - before


def report(label, summary, crossed):
    lat = summary['tick_latency_ms']
    ticks = sum(r['steps'] for r in summary['results'])
    link = f', {crossed / 1e6:.2f} MB over the link' if crossed else ''
    print(f"{label}: {summary['episodes']} episodes, {ticks} ticks, real-time factor "
          f"{summary['realtime_factor']:.1f}; tick latency p50 {lat['p50']:.2f} ms, "
          f"p99 {lat['p99']:.2f} ms{link}", flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--episodes', type=int, default=5)
    parser.add_argument('--seed', type=int, default=2_000_000_000)
    parser.add_argument('--repeats', type=int, default=2)
    parser.add_argument('--domain-id', type=int, default=150 + os.getpid() % 50)
    args = parser.parse_args(argv)
    reason = netns.unavailable_reason()
    if reason:
        raise SystemExit(f'split_graph: {reason}')
    with netns.host_pair() as pair:
        for _ in range(args.repeats):
            report('one host', *one_host(args, args.domain_id))
            report('split, UDPv4 only', *split(args, args.domain_id, pair,
                                               {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}))
            report('split, default transports', *split(args, args.domain_id, pair, {}))


if __name__ == '__main__':
    main()
