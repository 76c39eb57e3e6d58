"""The summary of a ``highway-run``: the runner's figures added to the simulator's, printed."""

import json


def complete_summary(files, graph, respawns, shield, record, filmstrip=False):
    """Add the runner's figures (CPU, respawns, shield, bag, filmstrip) to the summary file.

    Returns the summary. ``filmstrip``: whether this run drew one (a PNG an earlier run left
    in the folder is not this run's).
    """
    summary = json.loads(files['summary'].read_text())
    summary['cpu_s'] = graph.cpu
    summary['respawns'] = respawns
    summary['shield'] = shield
    summary['cpu_pct'] = graph.cpu_percent(summary.get('started_unix_s', 0.0),
                                           summary.get('ended_unix_s', 0.0))
    if record:
        summary['bag'] = str(files['bag'])
    if filmstrip and files['filmstrip'].exists():
        summary['filmstrip'] = str(files['filmstrip'])
    files['summary'].write_text(json.dumps(summary, indent=2) + '\n')
    return summary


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
    if summary.get('filmstrip'):
        print(f"  filmstrip of the first episode: {summary['filmstrip']}")
    if summary.get('bag'):
        print(f"  bag: {summary['bag']} (inspect with: highway-bag info {summary['bag']})")
