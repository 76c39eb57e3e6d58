"""The simulator's messages: the traffic point cloud, the world it rebuilds, the episode status.

The formats are fixed in ``docs/interfaces.md``. The decision and controller nodes rebuild a
:class:`highway_common.world.WorldState` of one environment from the odometry and the cloud
with :func:`world_of`, so that they run the same observation and controller code as training.
"""

import math

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from highway_common.world import (EGO_LENGTH, EGO_VX, EGO_VY, EGO_WIDTH, EGO_X, EGO_Y,
                                  NO_GOAL, VEH_COLUMNS, VEH_LENGTH, VEH_TARGET_Y, VEH_VDES,
                                  VEH_VX, VEH_VY, VEH_WIDTH, VEH_X, VEH_Y, EpisodeStatus,
                                  WorldState)

from .conversions import MAP_FRAME, MessageError, check_frame
from .stamps import stamp_of_ns

CLOUD_FIELDS = ('id', 'x', 'y', 'vx', 'vy', 'length', 'width', 'v_desired')
"""Fields of ``traffic/objects``, float64 each, in this order."""
REQUIRED_FIELDS = CLOUD_FIELDS[:7]
"""Fields a reader needs; ``v_desired`` is only for offline reward computation."""

STATUS_NAMES = {EpisodeStatus.RUNNING: 'running', EpisodeStatus.COMPLETED: 'completed',
                EpisodeStatus.COLLISION: 'collision', EpisodeStatus.OFF_ROAD: 'off_road',
                EpisodeStatus.TIMEOUT: 'timeout'}
"""``sim/episode`` message text of each episode status."""
STATUS_OF_NAME = {v: k for k, v in STATUS_NAMES.items()}
EPISODE_NAME = 'highway_sim/episode'
_CLOUD_DTYPE = np.dtype([(name, '<f8') for name in CLOUD_FIELDS])


LANE_CHANGE_MPS = 0.05
"""A car whose lateral speed exceeds this [m/s] is taken as changing lanes, towards the next
lane centre in the direction it moves (the shield's lateral band)."""


def cloud_msg(stamp_ns, vehicles, present):
    """sensor_msgs/PointCloud2 of one environment's vehicles (N, 8) where ``present``."""
    slots = np.flatnonzero(present)
    points = np.empty(len(slots), dtype=_CLOUD_DTYPE)
    points['id'] = slots
    points['x'] = vehicles[slots, VEH_X]
    points['y'] = vehicles[slots, VEH_Y]
    points['vx'] = vehicles[slots, VEH_VX]
    points['vy'] = vehicles[slots, VEH_VY] if vehicles.shape[1] > VEH_VY else 0.0
    points['length'] = vehicles[slots, VEH_LENGTH]
    points['width'] = vehicles[slots, VEH_WIDTH]
    points['v_desired'] = vehicles[slots, VEH_VDES]
    msg = PointCloud2()
    msg.header.stamp = stamp_of_ns(stamp_ns)
    msg.header.frame_id = MAP_FRAME
    msg.height = 1
    msg.width = len(slots)
    msg.fields = [PointField(name=name, offset=8 * k, datatype=PointField.FLOAT64, count=1)
                  for k, name in enumerate(CLOUD_FIELDS)]
    msg.is_bigendian = False
    msg.point_step = _CLOUD_DTYPE.itemsize
    msg.row_step = msg.point_step * msg.width
    msg.data = points.tobytes()
    msg.is_dense = True
    return msg


def vehicles_of_cloud(msg, n_slots, bounds=None, lane_width_m=3.5):
    """Return (vehicles (N, 8), present (N,)) of a ``traffic/objects`` cloud, validated.

    A car moving laterally faster than LANE_CHANGE_MPS heads for the next lane centre (of
    lanes ``lane_width_m`` wide) in the direction it moves; any other car keeps its y.

    Raises MessageError naming the field for a wrong frame, missing or non-float64 fields,
    sizes that do not add up (``row_step`` included), more points than ``n_slots`` (checked
    before the data is read: a cloud of 10^5 points costs nothing), non-finite values, ids
    that are not slot numbers 0..N-1 or that repeat, and, with ``bounds`` (a
    :class:`~highway_ros.conversions.MessageBounds`), implausible positions, speeds or sizes.
    """
    offsets, count = _cloud_layout(msg, n_slots)
    raw = np.frombuffer(msg.data, dtype=np.uint8).reshape(count, msg.point_step)

    def column(name):
        off = offsets[name]
        return raw[:, off:off + 8].copy().view('<f8')[:, 0]

    cols = {name: column(name) for name in REQUIRED_FIELDS}
    _check_columns(cols, n_slots, bounds)
    slots = cols['id'].astype(np.int64)
    vehicles = np.zeros((n_slots, VEH_COLUMNS))
    present = np.zeros(n_slots, dtype=bool)
    vehicles[slots, VEH_X] = cols['x']
    vehicles[slots, VEH_Y] = cols['y']
    vehicles[slots, VEH_VX] = cols['vx']
    vehicles[slots, VEH_VDES] = cols['vx']
    vehicles[slots, VEH_LENGTH] = cols['length']
    vehicles[slots, VEH_WIDTH] = cols['width']
    vy = cols['vy']
    vehicles[slots, VEH_VY] = vy
    lane = cols['y'] / lane_width_m - 0.5              # in lane numbers
    target = np.where(vy > LANE_CHANGE_MPS, np.floor(lane + 1e-9) + 1.0,
                      np.where(vy < -LANE_CHANGE_MPS, np.ceil(lane - 1e-9) - 1.0, lane))
    vehicles[slots, VEH_TARGET_Y] = (target + 0.5) * lane_width_m
    present[slots] = True
    return vehicles, present


def _cloud_layout(msg, n_slots):
    """({field: byte offset}, number of points) of a cloud whose sizes add up, or raise."""
    check_frame(msg.header, MAP_FRAME, 'traffic/objects')
    if msg.is_bigendian:
        raise MessageError('traffic/objects: is_bigendian must be false')
    count = msg.width * msg.height
    if count > n_slots:
        raise MessageError(f'traffic/objects: {count} points, at most {n_slots} vehicles')
    offsets = {}
    for field in msg.fields:
        if field.name in REQUIRED_FIELDS:
            if field.datatype != PointField.FLOAT64 or field.count != 1:
                raise MessageError(f'traffic/objects: field {field.name!r} must be one FLOAT64')
            offsets[field.name] = field.offset
    missing = [name for name in REQUIRED_FIELDS if name not in offsets]
    if missing:
        raise MessageError(f'traffic/objects: fields {missing} are missing')
    step = msg.point_step
    if step < 8 or max(offsets.values()) + 8 > step:
        raise MessageError(f'traffic/objects: point_step {step} is too small for the fields')
    if msg.row_step != step * msg.width:
        raise MessageError(f'traffic/objects: row_step {msg.row_step} does not equal '
                           f'point_step * width ({step} * {msg.width})')
    if len(msg.data) != count * step:
        raise MessageError(f'traffic/objects: data has {len(msg.data)} bytes, expected '
                           f'{count} points x {step}')
    return offsets, count


def _check_columns(cols, n_slots, bounds):
    """Raise MessageError naming the field unless the decoded columns make a world."""
    for name, values in cols.items():
        if not np.all(np.isfinite(values)):
            raise MessageError(f'traffic/objects: field {name!r} has non-finite values')
    ids = cols['id']
    if np.any(ids != np.round(ids)) or np.any(ids < 0) or np.any(ids >= n_slots):
        raise MessageError(f"traffic/objects: field 'id' must hold slot numbers 0..{n_slots - 1}")
    if len(np.unique(ids)) != len(ids):
        raise MessageError("traffic/objects: field 'id' repeats a vehicle id")
    if np.any(cols['length'] <= 0) or np.any(cols['width'] <= 0):
        raise MessageError('traffic/objects: fields length and width must be > 0')
    if bounds is None:
        return
    for k in range(len(ids)):
        bounds.check_position(cols['x'][k], cols['y'][k], f'traffic/objects: point {k}')
        bounds.check_speed(math.hypot(cols['vx'][k], cols['vy'][k]),
                           f'traffic/objects: point {k} (vx, vy)')
    if (np.any(cols['length'] > bounds.max_vehicle_length_m)
            or np.any(cols['width'] > bounds.max_vehicle_width_m)):
        limit = f'{bounds.max_vehicle_length_m:g} m x {bounds.max_vehicle_width_m:g} m'
        raise MessageError(f'traffic/objects: fields length/width are implausible (at most '
                           f'{limit})')


def world_of(ego, vehicles, present, target_xy, length_m, width_m, step=0, n_lanes=2,
             goal_x_m=NO_GOAL):
    """A WorldState of one environment from the decoded messages.

    ``ego`` is (x, y, vx, vy) from the odometry; ``target_xy`` the end of the current path;
    ``vehicles`` (N, 8) or the first 6 columns (the cars then keep their lanes); ``n_lanes``
    and ``goal_x_m`` the episode's road. The ego's accelerations are not in the messages and
    are zero here (no observation or controller reads them).
    """
    world = WorldState.empty(1, len(present), n_lanes)
    world.goal_x_m[0] = goal_x_m
    world.ego[0, [EGO_X, EGO_Y, EGO_VX, EGO_VY]] = ego
    world.ego[0, EGO_LENGTH] = length_m
    world.ego[0, EGO_WIDTH] = width_m
    vehicles = np.asarray(vehicles, dtype=np.float64)
    world.vehicles[0, :, :vehicles.shape[1]] = vehicles
    if vehicles.shape[1] <= VEH_TARGET_Y:
        world.vehicles[0, :, VEH_TARGET_Y] = world.vehicles[0, :, VEH_Y]
    world.present[0] = present
    world.target_x_m[0], world.target_y_m[0] = target_xy
    world.step[0] = step
    return world


def episode_msg(stamp_ns, scenario, values, status):
    """diagnostic_msgs/DiagnosticStatus of one tick (``values``: name -> number)."""
    level = {EpisodeStatus.RUNNING: DiagnosticStatus.OK,
             EpisodeStatus.COMPLETED: DiagnosticStatus.OK,
             EpisodeStatus.TIMEOUT: DiagnosticStatus.WARN}.get(status, DiagnosticStatus.ERROR)
    msg = DiagnosticStatus(level=level, name=EPISODE_NAME, message=STATUS_NAMES[status],
                           hardware_id=scenario)
    items = {'stamp_ns': stamp_ns, **values, 'status': STATUS_NAMES[status]}
    msg.values = [KeyValue(key=k, value=_fmt(v)) for k, v in items.items()]
    return msg


def _fmt(value):
    if isinstance(value, float):
        return repr(float(value))             # round-trips exactly (also for numpy floats)
    return str(value)


def episode_of_msg(msg):
    """Return the values of a ``sim/episode`` message as a dict (numbers parsed), validated."""
    if msg.name != EPISODE_NAME:
        raise MessageError(f'sim/episode: name is {msg.name!r}, expected {EPISODE_NAME!r}')
    values = {kv.key: kv.value for kv in msg.values}
    out = {}
    try:
        for key in ('stamp_ns', 'episode', 'step'):
            out[key] = int(values[key])
    except KeyError as exc:
        raise MessageError(f'sim/episode: value {exc.args[0]!r} is missing') from None
    except ValueError:
        raise MessageError(f'sim/episode: value {key!r} is not an integer') from None
    if values.get('status') not in STATUS_OF_NAME:
        raise MessageError(f'sim/episode: status {values.get("status")!r} is unknown')
    out['status'] = STATUS_OF_NAME[values['status']]
    for key, value in values.items():
        if key not in out:
            try:
                out[key] = int(value)
            except ValueError:
                try:
                    out[key] = float(value)
                except ValueError:
                    out[key] = value
    return out
