"""Offline tools for recorded bags, without rclpy: ``highway-bag info|metrics|render|compare``.

- ``info BAG``: like ``ros2 bag info``: files, size, duration, start and end, message count,
  chunk compression, and per topic its type, count and serialization format.
- ``metrics BAG``: per episode, recomputed from the recorded messages (docs/interfaces.md):
  episode index, seed, status, steps, completed, collision, average velocity, minimum gap to
  another vehicle and maximum lateral acceleration of the ego; then the totals.
- ``render BAG --episode K -o OUT``: the episode drawn by the simulator's own renderer
  (:func:`sim_node.render.render_frame`), as PNG frames in a directory or as one GIF.
- ``compare OLD NEW --topic T``: the messages of topic T in two bags, matched by stamp.
- ``reindex BAG -o NEW``: rewrite an unfinished bag (a killed recorder, a cut file) into a
  complete one with the messages up to its last complete chunk.

Every command takes ``--json`` where it prints figures. Errors are one line on stderr and exit
code 2 (``compare`` exits 1 when the bags differ, like ``cmp``).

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

import argparse
from datetime import datetime, timezone
import json
import math
import pathlib
import sys

import numpy as np

from highway_bringup.rosbag import BagError, BagReader, normalize_topic, reindex

EPISODE_TOPIC = 'sim/episode'
ODOMETRY_TOPIC = 'ego/odometry'
OBJECTS_TOPIC = 'traffic/objects'
TRAJECTORY_TOPIC = 'planning/trajectory'
CRASH_STATUSES = ('collision', 'off_road')
POINT_DTYPES = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}
"""sensor_msgs/PointField datatypes -> numpy type codes."""


# -- decoding ---------------------------------------------------------------------------------

def stamp_ns(stamp):
    """A builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def diagnostic_values(status):
    """The ``values`` of a DiagnosticStatus as a dict key -> string."""
    return {kv.key: kv.value for kv in status.values}


def cloud_points(cloud):
    """The points of a PointCloud2 as a dict field name -> (n,) float64 array."""
    n = int(cloud.width) * int(cloud.height)
    order = '>' if cloud.is_bigendian else '<'
    names, formats, offsets = [], [], []
    for field in cloud.fields:
        if field.datatype not in POINT_DTYPES or field.count != 1:
            continue
        names.append(field.name)
        formats.append(order + POINT_DTYPES[field.datatype])
        offsets.append(field.offset)
    if n == 0 or not names:
        return {name: np.zeros(0) for name in names}
    dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                      'itemsize': int(cloud.point_step)})
    data = bytes(cloud.data)
    if len(data) < n * cloud.point_step:
        raise BagError(f'a PointCloud2 holds {len(data)} bytes, fewer than its {n} points')
    points = np.frombuffer(data, dtype=dtype, count=n)
    return {name: points[name].astype(np.float64) for name in names}


def yaw_of(q):
    """Yaw about z [rad] of a geometry_msgs/Quaternion."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def odometry_state(odom):
    """(x, y, vx, vy) of the ego in the map frame from a nav_msgs/Odometry."""
    p = odom.pose.pose.position
    yaw = yaw_of(odom.pose.pose.orientation)
    lin = odom.twist.twist.linear
    c, s = math.cos(yaw), math.sin(yaw)
    return float(p.x), float(p.y), c * lin.x - s * lin.y, s * lin.x + c * lin.y


def to_plain(value):
    """A decoded message as nested dicts and lists of plain Python values."""
    if hasattr(value, '__slots__') and not isinstance(value, (bytes, str)):
        return {name: to_plain(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    return value


def find_topic(reader, name, required=True):
    """The bag's topic that is ``name`` or ends with ``/name`` (a namespaced graph)."""
    absolute = normalize_topic(name)
    if absolute in reader.topics:
        return absolute
    matches = [t for t in reader.topics if t.endswith(absolute)]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise BagError(f'{reader.path}: several topics end with {absolute}: '
                       f'{", ".join(sorted(matches))}; this tool reads one graph per bag')
    if required:
        have = ', '.join(sorted(reader.topics)) or 'none'
        raise BagError(f'{reader.path}: foreign bag: no {absolute} topic, not a recording of '
                       f'the highway graph (the bag has: {have})')
    return None


def load_ticks(reader, with_path=False):
    """Decode the graph's per-tick messages: dict stamp_ns -> tick dict, sorted by stamp.

    A tick dict has ``values`` (the ``sim/episode`` values), ``status``, ``scenario`` and,
    where recorded, ``ego`` (x, y, vx, vy), ``objects`` (dict of point fields) and ``path``
    ((xs, ys) of ``planning/trajectory``). Only the first message per stamp counts.
    """
    episode_topic = find_topic(reader, EPISODE_TOPIC)
    odom_topic = find_topic(reader, ODOMETRY_TOPIC)
    objects_topic = find_topic(reader, OBJECTS_TOPIC, required=False)
    path_topic = find_topic(reader, TRAJECTORY_TOPIC, required=False) if with_path else None
    topics = [t for t in (episode_topic, odom_topic, objects_topic, path_topic) if t]
    ticks, extra = {}, {}
    for message, msg in reader.read(topics):
        if message.topic == episode_topic:
            values = diagnostic_values(msg)
            try:
                stamp = int(values['stamp_ns'])
                int(values['episode'])
                int(values['step'])
            except (KeyError, ValueError):
                raise BagError(f'{reader.path}: a {episode_topic} message lacks the values '
                               'stamp_ns, episode and step of docs/interfaces.md') from None
            if stamp not in ticks:
                ticks[stamp] = {'values': values, 'status': values.get('status', msg.message),
                                'scenario': msg.hardware_id}
            continue
        stamp = stamp_ns(msg.header.stamp)
        slot = extra.setdefault(stamp, {})
        if message.topic == odom_topic and 'ego' not in slot:
            slot['ego'] = odometry_state(msg)
        elif message.topic == objects_topic and 'objects' not in slot:
            slot['objects'] = cloud_points(msg)
        elif message.topic == path_topic and 'path' not in slot:
            slot['path'] = (np.array([p.pose.position.x for p in msg.poses]),
                            np.array([p.pose.position.y for p in msg.poses]))
    if not ticks:
        raise BagError(f'{reader.path}: no {episode_topic} messages: nothing to analyse')
    for stamp, tick in ticks.items():
        tick.update(extra.get(stamp, {}))
    return dict(sorted(ticks.items()))


def episodes_of(ticks):
    """Group ticks by their ``episode`` value: dict episode -> list of (stamp, tick)."""
    groups = {}
    for stamp, tick in ticks.items():
        groups.setdefault(int(tick['values']['episode']), []).append((stamp, tick))
    return dict(sorted(groups.items()))


def scenario_params(name):
    """The ScenarioParams of a scenario name (the default scenario for an unknown name)."""
    from highway_common.scenarios import SCENARIOS, ScenarioParams

    return SCENARIOS.get(name, ScenarioParams())


# -- metrics ----------------------------------------------------------------------------------

def episode_metrics(index, items):
    """The metrics of one episode from its (stamp, tick) list (see the module docstring)."""
    last = items[-1][1]
    values = last['values']
    scenario = scenario_params(last['scenario'])
    lane_w = scenario.lane_width_m
    ego_len = scenario.vehicle_length_m
    speeds, min_gap, max_lat = [], None, None
    prev = None
    for stamp, tick in items:
        step = int(tick['values']['step'])
        ego = tick.get('ego')
        if ego is None:
            prev = None
            continue
        if step >= 1:
            speeds.append(ego[2])
        objects = tick.get('objects')
        if objects is not None and len(objects.get('x', ())):
            lane = np.floor(ego[1] / lane_w)
            same = np.floor(objects['y'] / lane_w) == lane
            length = objects.get('length', np.full(objects['x'].shape, ego_len))
            gaps = np.abs(objects['x'] - ego[0]) - 0.5 * (length + ego_len)
            if same.any():
                g = float(gaps[same].min())
                min_gap = g if min_gap is None else min(min_gap, g)
        if prev is not None and step == prev[0] + 1 and stamp > prev[1]:
            a = abs(ego[3] - prev[2]) / ((stamp - prev[1]) * 1e-9)
            max_lat = a if max_lat is None else max(max_lat, a)
        prev = (step, stamp, ego[3])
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


def _int_or_none(text):
    try:
        return int(text)
    except (TypeError, ValueError):
        return None


def bag_metrics(reader):
    """Per-episode metrics and totals of a bag: dict with ``episodes`` and ``totals``."""
    episodes = [episode_metrics(k, items) for k, items in episodes_of(load_ticks(reader)).items()]
    finished = [e for e in episodes if e['finished']]
    n = len(finished)
    speeds = [e['avg_speed_mps'] for e in finished if e['avg_speed_mps'] is not None]
    gaps = [e['min_gap_m'] for e in episodes if e['min_gap_m'] is not None]
    lats = [e['max_lateral_accel_mps2'] for e in episodes
            if e['max_lateral_accel_mps2'] is not None]
    totals = {'episodes': len(episodes), 'finished': n,
              'completion_pct': 100.0 * sum(e['completed'] for e in finished) / n if n else None,
              'collision_pct': 100.0 * sum(e['collision'] for e in finished) / n if n else None,
              'timeout_pct': (100.0 * sum(e['status'] == 'timeout' for e in finished) / n
                              if n else None),
              'mean_speed_mps': float(np.mean(speeds)) if speeds else None,
              'mean_steps': float(np.mean([e['steps'] for e in finished])) if n else None,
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


# -- info -------------------------------------------------------------------------------------

def _size_text(n):
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{n} B'
        n /= 1024.0


def _time_text(ns):
    if ns is None:
        return '-'
    t = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc)
    return f'{t.strftime("%b %d %Y %H:%M:%S.%f")[:-3]} UTC ({ns // 10**9}.{ns % 10**9:09d})'


def bag_info(reader):
    """The figures ``info`` prints, as a dict."""
    meta = reader.metadata or {}
    return {'path': str(reader.path), 'files': [f.name for f in reader.files],
            'size_bytes': reader.size_bytes, 'storage_id': 'mcap',
            'ros_distro': meta.get('ros_distro'), 'version': meta.get('version'),
            'duration_ns': reader.duration_ns, 'start_ns': reader.start_ns,
            'end_ns': reader.end_ns, 'messages': reader.message_count,
            'chunks': reader.chunk_count, 'compression': reader.compression,
            'recovered': reader.recovered,
            'topics': [{'name': t.name, 'type': t.type, 'count': t.count,
                        'serialization_format': 'cdr'}
                       for t in sorted(reader.topics.values())]}


def print_info(info):
    """Print ``info`` in the layout of ``ros2 bag info``."""
    print(f'Files:             {", ".join(info["files"])}')
    print(f'Bag size:          {_size_text(info["size_bytes"])}')
    print(f'Storage id:        {info["storage_id"]}')
    print(f'ROS Distro:        {info["ros_distro"] or "-"}')
    d = info['duration_ns']
    print(f'Duration:          {d // 10**9}.{d % 10**9:09d}s')
    print(f'Start:             {_time_text(info["start_ns"])}')
    print(f'End:               {_time_text(info["end_ns"])}')
    print(f'Messages:          {info["messages"]}')
    print(f'Chunks:            {info["chunks"]} (compression: '
          f'{", ".join(info["compression"]) or "-"})')
    if info['recovered']:
        print('Recovered:         yes (unfinished bag, read up to its last complete chunk)')
    width = max((len(t['name']) for t in info['topics']), default=0)
    for i, t in enumerate(info['topics']):
        label = 'Topic information: ' if i == 0 else ' ' * 19
        print(f'{label}Topic: {t["name"]:<{width}} | Type: {t["type"]} | Count: {t["count"]} '
              f'| Serialization Format: {t["serialization_format"]}')


# -- render -----------------------------------------------------------------------------------

def fit_path(xs, ys):
    """A QuinticPath through sampled poses (least squares in s = (x - x0) / L, degree 5)."""
    from highway_common.path import QuinticPath

    xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    length = float(xs[-1] - xs[0]) if xs.size >= 2 else 0.0
    if xs.size < 6 or not length > 0.0:
        return QuinticPath.straight([xs[0] if xs.size else 0.0], [ys[-1] if ys.size else 0.0])
    s = (xs - xs[0]) / length
    coeffs = np.linalg.lstsq(np.vander(s, 6, increasing=True), ys - ys[0], rcond=None)[0]
    return QuinticPath([xs[0]], [length], [ys[0]], coeffs[None, :])


def tick_world(tick, scenario):
    """A one-environment WorldState of a decoded tick."""
    from highway_common.world import WorldState

    objects = tick.get('objects') or {}
    ids = objects.get('id', np.zeros(0)).astype(int)
    n = int(ids.max()) + 1 if ids.size else 1
    world = WorldState.empty(1, n)
    x, y, vx, vy = tick['ego']
    world.ego[0, :4] = (x, y, vx, vy)
    world.ego[0, 6:8] = (scenario.vehicle_length_m, scenario.vehicle_width_m)
    for j, slot in enumerate(ids):
        world.vehicles[0, slot] = (objects['x'][j], objects['y'][j], objects['vx'][j],
                                   objects.get('v_desired', objects['vx'])[j],
                                   objects.get('length', [scenario.vehicle_length_m] * n)[j],
                                   objects.get('width', [scenario.vehicle_width_m] * n)[j])
        world.present[0, slot] = True
    world.step[0] = int(tick['values']['step'])
    return world


def render_episode(reader, episode, out, stride=1, fps=5.0):
    """Draw episode ``episode`` to ``out``: a ``.gif`` file or a directory of PNG frames."""
    from highway_common.path import QuinticPath
    from sim_node.render import label, render_frame

    groups = episodes_of(load_ticks(reader, with_path=True))
    if episode not in groups:
        raise BagError(f'{reader.path}: no episode {episode} (the bag has episodes '
                       f'{", ".join(str(k) for k in groups)})')
    items = [(s, t) for s, t in groups[episode] if 'ego' in t][::max(1, int(stride))]
    if not items:
        raise BagError(f'{reader.path}: episode {episode} has no ego/odometry messages')
    frames = []
    for _, tick in items:
        scenario = scenario_params(tick['scenario'])
        world = tick_world(tick, scenario)
        path = (fit_path(*tick['path']) if 'path' in tick
                else QuinticPath.straight([tick['ego'][0]], [tick['ego'][1]]))
        frame = render_frame(world, scenario, path, 0)
        text = (f'episode {episode}  step {tick["values"]["step"]}  {tick["status"]}  '
                f'v {tick["ego"][2] * 3.6:.0f} km/h')
        frames.append(label(frame, text))
    out = pathlib.Path(out)
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    try:
        if out.suffix.lower() == '.gif':
            out.parent.mkdir(parents=True, exist_ok=True)
            images[0].save(out, save_all=True, append_images=images[1:], loop=0,
                           duration=int(round(1000.0 * max(1, int(stride)) / fps)))
            written = [out]
        else:
            out.mkdir(parents=True, exist_ok=True)
            written = []
            for i, img in enumerate(images):
                written.append(out / f'frame_{i:04d}.png')
                img.save(written[-1])
    except OSError as exc:
        raise BagError(f'cannot write {out}: {exc.strerror or exc}') from None
    return written


# -- compare ----------------------------------------------------------------------------------

def message_stamp(msg):
    """The stamp [ns] a message is matched by: header.stamp, clock, or a stamp_ns value."""
    if hasattr(msg, 'header'):
        return stamp_ns(msg.header.stamp)
    if hasattr(msg, 'clock'):
        return stamp_ns(msg.clock)
    if hasattr(msg, 'values'):
        values = diagnostic_values(msg)
        if 'stamp_ns' in values:
            return int(values['stamp_ns'])
    return None


def _max_difference(a, b, tol):
    """(equal within tol, largest absolute numeric difference) of two plain values."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return False, math.inf
        results = [_max_difference(a[k], b[k], tol) for k in a]
        return all(r[0] for r in results), max((r[1] for r in results), default=0.0)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return False, math.inf
        results = [_max_difference(x, y, tol) for x, y in zip(a, b)]
        return all(r[0] for r in results), max((r[1] for r in results), default=0.0)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and \
            not isinstance(a, bool) and not isinstance(b, bool):
        d = abs(float(a) - float(b))
        if math.isnan(d):
            same = math.isnan(float(a)) and math.isnan(float(b))
            return same, 0.0 if same else math.inf
        return d <= tol, d
    return a == b, 0.0 if a == b else math.inf


def stamped_messages(reader, topic):
    """Dict stamp -> plain message of a topic (the first message per stamp) and duplicates."""
    name = find_topic(reader, topic)
    out, duplicates, unstamped = {}, 0, 0
    for _, msg in reader.read([name]):
        stamp = message_stamp(msg)
        if stamp is None:
            unstamped += 1
            continue
        if stamp in out:
            duplicates += 1
            continue
        out[stamp] = to_plain(msg)
    if unstamped and not out:
        raise BagError(f'{reader.path}: the messages of {name} carry no stamp to match by')
    return out, duplicates


def compare_bags(old, new, topic, tol=0.0):
    """Per-stamp comparison of ``topic`` in two bags: dict of counts and differing stamps."""
    a, dup_a = stamped_messages(old, topic)
    b, dup_b = stamped_messages(new, topic)
    common = sorted(a.keys() & b.keys())
    differing, max_diff = [], 0.0
    for stamp in common:
        same, diff = _max_difference(a[stamp], b[stamp], tol)
        if not same:
            differing.append(stamp)
            max_diff = max(max_diff, diff)
    return {'topic': normalize_topic(topic), 'old': str(old.path), 'new': str(new.path),
            'old_stamps': len(a), 'new_stamps': len(b), 'common_stamps': len(common),
            'matching': len(common) - len(differing), 'differing': len(differing),
            'only_old': len(a.keys() - b.keys()), 'only_new': len(b.keys() - a.keys()),
            'duplicates_old': dup_a, 'duplicates_new': dup_b, 'tolerance': tol,
            'max_abs_difference': max_diff if differing else 0.0,
            'first_differing_stamps_ns': differing[:10]}


def print_compare(r):
    """Print the comparison in a few lines."""
    print(f'topic {r["topic"]}: {r["old_stamps"]} stamps in {r["old"]}, {r["new_stamps"]} in '
          f'{r["new"]}, {r["common_stamps"]} in both')
    print(f'matching: {r["matching"]}  differing: {r["differing"]}  only in old: '
          f'{r["only_old"]}  only in new: {r["only_new"]}  (tolerance {r["tolerance"]:g})')
    if r['differing']:
        stamps = ', '.join(f'{s / 1e9:.1f} s' for s in r['first_differing_stamps_ns'])
        print(f'largest numeric difference: {r["max_abs_difference"]:g}; first differing '
              f'stamps: {stamps}')


# -- command line -----------------------------------------------------------------------------

def build_parser():
    """Command-line options of ``highway-bag``."""
    p = argparse.ArgumentParser(prog='highway-bag',
                                description='Inspect, analyse, render and compare bags.')
    sub = p.add_subparsers(dest='command', required=True)
    s = sub.add_parser('info', help='topics, types, counts, duration, size, compression')
    s.add_argument('bag')
    s.add_argument('--json', action='store_true')
    s = sub.add_parser('metrics', help='per-episode metrics recomputed from the messages')
    s.add_argument('bag')
    s.add_argument('--json', action='store_true')
    s = sub.add_parser('render', help='one episode to PNG frames or a GIF')
    s.add_argument('bag')
    s.add_argument('--episode', type=int, default=0, help='episode index (default 0)')
    s.add_argument('-o', '--output', required=True,
                   help='a .gif file, or a directory for PNG frames')
    s.add_argument('--stride', type=int, default=1, help='draw every N-th tick')
    s.add_argument('--fps', type=float, default=5.0, help='GIF frames per second of ticks')
    s = sub.add_parser('compare', help='per-stamp comparison of one topic in two bags')
    s.add_argument('old')
    s.add_argument('new')
    s.add_argument('--topic', default='decision/target')
    s.add_argument('--tol', type=float, default=0.0,
                   help='absolute tolerance on numbers (default 0: exact)')
    s.add_argument('--json', action='store_true')
    s = sub.add_parser('reindex', help='rewrite an unfinished bag into a complete one')
    s.add_argument('bag')
    s.add_argument('-o', '--output', required=True, help='new bag directory')
    s.add_argument('--compression', choices=('none', 'zstd', 'lz4'), default='zstd')
    return p


def _print_json(data):
    print(json.dumps(data, indent=2, default=lambda v: v.hex() if isinstance(v, bytes)
                     else str(v)))


def run(args):
    """Run one command; returns the exit code."""
    if args.command == 'info':
        info = bag_info(BagReader(args.bag))
        _print_json(info) if args.json else print_info(info)
    elif args.command == 'metrics':
        result = bag_metrics(BagReader(args.bag))
        _print_json(result) if args.json else print_metrics(result)
    elif args.command == 'render':
        written = render_episode(BagReader(args.bag), args.episode, args.output,
                                 stride=args.stride, fps=args.fps)
        print(f'wrote {len(written)} file(s): {written[0]}'
              + (f' .. {written[-1].name}' if len(written) > 1 else ''))
    elif args.command == 'compare':
        result = compare_bags(BagReader(args.old), BagReader(args.new), args.topic, args.tol)
        _print_json(result) if args.json else print_compare(result)
        same = (result['differing'] == 0 and result['only_old'] == 0
                and result['only_new'] == 0)
        return 0 if same else 1
    elif args.command == 'reindex':
        reader = reindex(args.bag, args.output, compression=args.compression)
        print(f'wrote {reader.message_count} messages on {len(reader.topics)} topics to '
              f'{args.output}')
    return 0


def main(argv=None):
    """``highway-bag``: errors are one line on stderr and exit code 2, never a traceback."""
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except BagError as exc:
        print(f'highway-bag: {exc}', file=sys.stderr)
    except KeyboardInterrupt:
        print('highway-bag: interrupted', file=sys.stderr)
    except Exception as exc:      # a tool for users: one line, never a traceback dump
        text = ' '.join(str(exc).split())[:300]
        print(f'highway-bag: unexpected {type(exc).__name__}: {text}', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
