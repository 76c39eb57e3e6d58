"""``highway-bag metrics``: per-episode figures recomputed from the recorded messages.

How the metrics are computed (ticks are matched by their stamp; a tick republished by the
simulator counts once):

- *status*, *steps*: ``message`` and ``step`` of the episode's last ``sim/episode`` tick;
  *completed*: status ``completed``; *collision*: status ``collision`` or ``off_road``.
- *average velocity*: mean of the ego's map-frame x velocity (from ``ego/odometry``: the
  base_link twist rotated by the yaw) over the ticks after step 0, i.e. after each decision
  step, as the in-process evaluation averages it.
- *minimum gap*: the smallest bumper-to-bumper distance ``|x_other - x_ego| - (l_other +
  l_ego) / 2`` to a car (``traffic/objects``) in the ego's lane (lane index floor(y / lane
  width), from the scenario named in ``hardware_id``), ahead or behind, over the episode.
- *maximum lateral acceleration*: the largest ``|v_y(k) - v_y(k-1)| / dt`` of the ego's
  map-frame lateral velocity between consecutive ticks of the episode (a 5 Hz finite
  difference of the odometry, so peaks shorter than a tick are smoothed).
"""

import numpy as np

from .ticks import episodes_of, load_ticks, scenario_params

CRASH_STATUSES = ('collision', 'off_road')


def _same_lane_gap(ego, objects, lane_w, ego_len):
    """The smallest bumper-to-bumper gap [m] to a car in the ego's lane, or None."""
    if objects is None or not len(objects.get('x', ())):
        return None
    same = np.floor(objects['y'] / lane_w) == np.floor(ego[1] / lane_w)
    if not same.any():
        return None
    length = objects.get('length', np.full(objects['x'].shape, ego_len))
    gaps = np.abs(objects['x'] - ego[0]) - 0.5 * (length + ego_len)
    return float(gaps[same].min())


def _int_or_none(value):
    try:
        return int(value)
    except (TypeError, ValueError):
        return None


def _motion_figures(items, lane_w, ego_len):
    """(speeds after step 0, minimum same-lane gap, maximum lateral acceleration) of ticks."""
    speeds, gaps, lats = [], [], []
    prev = None
    for stamp, tick in items:
        step = int(tick['values']['step'])
        ego = tick.get('ego')
        if ego is None:
            prev = None
            continue
        if step >= 1:
            speeds.append(ego[2])
        gap = _same_lane_gap(ego, tick.get('objects'), lane_w, ego_len)
        if gap is not None:
            gaps.append(gap)
        if prev is not None and step == prev[0] + 1 and stamp > prev[1]:
            lats.append(abs(ego[3] - prev[2]) / ((stamp - prev[1]) * 1e-9))
        prev = (step, stamp, ego[3])
    return speeds, min(gaps) if gaps else None, max(lats) if lats else None


def episode_metrics(index, items):
    """The metrics of one episode from its (stamp, tick) list (see the module docstring)."""
    last = items[-1][1]
    values = last['values']
    scenario = scenario_params(last['scenario'])
    speeds, min_gap, max_lat = _motion_figures(items, scenario.lane_width_m,
                                               scenario.vehicle_length_m)
    status = last['status']
    reported = values.get('mean_speed_mps')
    return {'episode': index, 'scenario': last['scenario'],
            'seed': _int_or_none(values.get('seed')),
            'seed_episode': _int_or_none(values.get('seed_episode')),
            'status': status, 'finished': status != 'running',
            'steps': int(values['step']), 'ticks': len(items),
            'completed': status == 'completed', 'collision': status in CRASH_STATUSES,
            'avg_speed_mps': float(np.mean(speeds)) if speeds else None,
            'reported_mean_speed_mps': float(reported) if reported not in (None, '') else None,
            'min_gap_m': min_gap, 'max_lateral_accel_mps2': max_lat}


def _pct(episodes, predicate):
    return 100.0 * sum(map(predicate, episodes)) / len(episodes) if episodes else None


def bag_metrics(reader):
    """Per-episode metrics and totals of a bag: dict with ``episodes`` and ``totals``."""
    episodes = [episode_metrics(k, items) for k, items in episodes_of(load_ticks(reader)).items()]
    finished = [e for e in episodes if e['finished']]
    speeds = [e['avg_speed_mps'] for e in finished if e['avg_speed_mps'] is not None]
    gaps = [e['min_gap_m'] for e in episodes if e['min_gap_m'] is not None]
    lats = [e['max_lateral_accel_mps2'] for e in episodes
            if e['max_lateral_accel_mps2'] is not None]
    totals = {'episodes': len(episodes), 'finished': len(finished),
              'completion_pct': _pct(finished, lambda e: e['completed']),
              'collision_pct': _pct(finished, lambda e: e['collision']),
              'timeout_pct': _pct(finished, lambda e: e['status'] == 'timeout'),
              'mean_speed_mps': float(np.mean(speeds)) if speeds else None,
              'mean_steps': float(np.mean([e['steps'] for e in finished])) if finished else None,
              'min_gap_m': min(gaps) if gaps else None,
              'max_lateral_accel_mps2': max(lats) if lats else None}
    return {'bag': str(reader.path), 'episodes': episodes, 'totals': totals}


def _fmt(value, spec):
    return '-' if value is None else format(value, spec)


def print_metrics(result):
    """Print the metrics table and the totals."""
    print(f'{"episode":>7} {"seed":>12} {"status":>10} {"steps":>5} {"done":>4} {"crash":>5} '
          f'{"avg v [m/s]":>11} {"min gap [m]":>11} {"max |a_y| [m/s2]":>16}')
    for e in result['episodes']:
        print(f'{e["episode"]:>7} {_fmt(e["seed"], "d"):>12} {e["status"]:>10} '
              f'{e["steps"]:>5} {("yes" if e["completed"] else "no"):>4} '
              f'{("yes" if e["collision"] else "no"):>5} {_fmt(e["avg_speed_mps"], ".3f"):>11} '
              f'{_fmt(e["min_gap_m"], ".2f"):>11} '
              f'{_fmt(e["max_lateral_accel_mps2"], ".3f"):>16}')
    t = result['totals']
    print(f'episodes: {t["episodes"]} ({t["finished"]} finished); completion '
          f'{_fmt(t["completion_pct"], ".1f")} %, collision {_fmt(t["collision_pct"], ".1f")} '
          f'%, timeout {_fmt(t["timeout_pct"], ".1f")} %; mean speed '
          f'{_fmt(t["mean_speed_mps"], ".3f")} m/s; min gap {_fmt(t["min_gap_m"], ".2f")} m; '
          f'max |a_y| {_fmt(t["max_lateral_accel_mps2"], ".3f")} m/s^2')
