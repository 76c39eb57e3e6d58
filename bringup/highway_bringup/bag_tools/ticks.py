"""The graph's per-tick messages of a bag, decoded and matched by stamp.

The messages are decoded with mcap_ros2 from the bag's own schemas (attribute access like the
ROS messages), so the graph's own readers apply to them: ``highway_ros.conversions`` for the
ego's odometry and the planned path, ``highway_ros.traffic`` for the episode status and
``highway_ros.stamps`` for stamps. They validate as in the nodes: a message that the graph's
nodes would refuse (wrong frame, a quaternion that is not a yaw, an unknown status) is a
:class:`BagError` naming the field. ``highway_ros`` (and the message packages it imports, not
rclpy) is imported when a command runs, so that importing the tools stays free of ROS.

The cloud of ``traffic/objects`` is read field by field (:func:`cloud_points`) rather than with
``highway_ros.traffic.vehicles_of_cloud``, which needs the run's number of vehicle slots: a bag
does not hold it (``hardware_id`` names the scenario, not the parameters a run overrode).
"""

import numpy as np

from highway_bringup.rosbag import BagError, normalize_topic

EPISODE_TOPIC = 'sim/episode'
ODOMETRY_TOPIC = 'ego/odometry'
OBJECTS_TOPIC = 'traffic/objects'
TRAJECTORY_TOPIC = 'planning/trajectory'
POINT_DTYPES = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}
"""sensor_msgs/PointField datatypes -> numpy type codes."""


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


def _tick_readers(reader, with_path):
    """Dict topic -> (slot name, reader of a decoded message) of the per-tick topics."""
    from highway_ros.conversions import ego_of_odometry, path_of_msg

    readers = {find_topic(reader, ODOMETRY_TOPIC): ('ego', ego_of_odometry)}
    objects_topic = find_topic(reader, OBJECTS_TOPIC, required=False)
    if objects_topic:
        readers[objects_topic] = ('objects', cloud_points)
    path_topic = find_topic(reader, TRAJECTORY_TOPIC, required=False) if with_path else None
    if path_topic:
        readers[path_topic] = ('path', path_of_msg)
    return readers


def load_ticks(reader, with_path=False):
    """Decode the graph's per-tick messages: dict stamp_ns -> tick dict, sorted by stamp.

    A tick dict has ``values`` (the ``sim/episode`` values, numbers parsed), ``status`` (its
    name), ``scenario`` and, where recorded, ``ego`` (x, y, vx, vy in ``map``), ``objects``
    (dict of point fields) and ``path`` ((QuinticPath, end x, end y) of
    ``planning/trajectory``). Only the first message per stamp counts.
    """
    from highway_ros.conversions import MessageError
    from highway_ros.stamps import ns_of_stamp
    from highway_ros.traffic import STATUS_NAMES, episode_of_msg

    episode_topic = find_topic(reader, EPISODE_TOPIC)
    readers = _tick_readers(reader, with_path)
    ticks, extra = {}, {}
    try:
        for message, msg in reader.read([episode_topic, *readers]):
            if message.topic == episode_topic:
                values = episode_of_msg(msg)
                ticks.setdefault(values['stamp_ns'], {
                    'values': values, 'status': STATUS_NAMES[values['status']],
                    'scenario': msg.hardware_id})
                continue
            slot = extra.setdefault(ns_of_stamp(msg.header.stamp), {})
            name, read = readers[message.topic]
            if name not in slot:
                slot[name] = read(msg)
    except MessageError as exc:
        raise BagError(f'{reader.path}: {exc}') from None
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
