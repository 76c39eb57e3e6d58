"""What every node of the graph shares: QoS, tick stamps, parameters, tick sync, main().

The interfaces are fixed in ``docs/interfaces.md``. Tick k of a run is stamped k * 0.2 s in
whole nanoseconds, so the nodes match the messages of one tick by exact stamp equality
(:class:`TickSync`). The conversions of the messages every package reads (odometry, target
point, path) live here because ``planner_node`` is the package the others build on.
"""

import dataclasses
import functools
import math
import os
import sys

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .params import build, coerce, field_docs
from .quintic import N_COEFFS, QuinticPath

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                 reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
"""The QoS of every topic of the graph (docs/interfaces.md)."""

MAP_FRAME = 'map'
EGO_FRAME = 'base_link'
NS_PER_S = 1_000_000_000


class MessageError(ValueError):
    """A message that the node must not compute anything from; the text names the field."""


# -- stamps ---------------------------------------------------------------------------------

def stamp_of_ns(ns):
    """builtin_interfaces/Time of ``ns`` nanoseconds."""
    ns = int(ns)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def ns_of_stamp(stamp):
    """Nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


class TickSync:
    """Match the messages of one tick across topics by exact stamp (like ExactTime sync).

    ``add`` returns ``{topic: message}`` once every topic has a message with the stamp just
    added, else None. Complete ticks and anything older are forgotten, so a tick that is sent
    again (the lockstep simulator repeats a tick after a timeout) completes again and the node
    can answer it with its cached output.
    """

    def __init__(self, topics, depth=8):
        self.topics = tuple(topics)
        self.depth = depth
        self._pending = {t: {} for t in self.topics}

    def add(self, topic, stamp_ns, msg):
        """Store ``msg``; return the complete set of tick ``stamp_ns`` if it is complete."""
        pending = self._pending[topic]
        pending[stamp_ns] = msg
        if len(pending) > self.depth:
            del pending[min(pending)]
        if not all(stamp_ns in self._pending[t] for t in self.topics):
            return None
        complete = {t: self._pending[t][stamp_ns] for t in self.topics}
        for t in self.topics:
            for old in [s for s in self._pending[t] if s <= stamp_ns]:
                del self._pending[t][old]
        return complete

    def clear(self):
        """Forget everything pending."""
        for pending in self._pending.values():
            pending.clear()


def answered_before(node, stamp, publisher):
    """Handle a tick the node has seen: repeat its cached answer, or reject an older one.

    Returns True when the tick needs no more work. ``node`` keeps ``last_stamp``,
    ``last_msg`` (its answer to that tick) and ``health``.
    """
    if stamp == node.last_stamp and node.last_msg is not None:
        publisher.publish(node.last_msg)             # the tick was sent again
        return True
    if stamp < node.last_stamp:
        node.health.reject('time went backwards; tick ignored')
        return True
    return False


class TickInputs:
    """Mixin of the nodes that act once a tick's messages are all in (matched by stamp).

    The node provides ``self.sync`` (a :class:`TickSync`), ``self.health`` (a
    :class:`Health`) and ``on_tick(stamp_ns, {topic: message})``.
    """

    def on_episode(self, msg):
        """sim/episode has no header: its stamp is a value."""
        stamp = next((kv.value for kv in msg.values if kv.key == 'stamp_ns'), None)
        try:
            self.on_msg('episode', msg, int(stamp))
        except (TypeError, ValueError):
            self.health.reject('sim/episode: no integer stamp_ns value')

    def on_msg(self, topic, msg, stamp):
        """Collect a tick's message; call ``on_tick`` when the tick is complete."""
        stamp = stamp if isinstance(stamp, int) else ns_of_stamp(stamp)
        tick = self.sync.add(topic, stamp, msg)
        if tick is not None:
            self.on_tick(stamp, tick)


# -- parameters -----------------------------------------------------------------------------

def declare_dataclass(node, cls, prefix, base=None, skip=()):
    """Declare every field of ``cls`` as the ROS parameter ``prefix.field``; return the instance.

    Defaults come from ``base`` (default ``cls()``), descriptions from the fields' docstrings;
    the fields in ``skip`` keep the value of ``base`` and are not declared.
    Parameters are dynamically typed so that ``-p prefix.x_m:=2`` works for a float field;
    the value is converted and checked by :func:`planner_node.params.build`, which raises
    ValueError naming the parameter.
    """
    base = base if base is not None else cls()
    docs = field_docs(cls)
    values = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        name = f'{prefix}.{f.name}'
        descriptor = ParameterDescriptor(description=docs.get(f.name, ''), dynamic_typing=True)
        value = node.declare_parameter(name, getattr(base, f.name), descriptor).value
        values[f.name] = value
    return build(cls, values, prefix, base)


def declare_value(node, name, default, description):
    """Declare one plain parameter and return its value, converted like the dataclass fields."""
    descriptor = ParameterDescriptor(description=description, dynamic_typing=True)
    value = node.declare_parameter(name, default, descriptor).value
    return coerce(value, default, name)


# -- messages -------------------------------------------------------------------------------

def _finite(value, field):
    value = float(value)
    if not math.isfinite(value):
        raise MessageError(f'{field} is not finite ({value})')
    return value


def check_frame(header, frame, topic):
    """Raise MessageError unless ``header.frame_id`` is ``frame``."""
    if header.frame_id != frame:
        raise MessageError(f'{topic}: header.frame_id is {header.frame_id!r}, expected {frame!r}')


def odometry_msg(stamp_ns, x_m, y_m, vx_mps, vy_mps):
    """nav_msgs/Odometry of the ego: pose in ``map``, twist in ``base_link`` (REP 105)."""
    msg = Odometry()
    msg.header.stamp = stamp_of_ns(stamp_ns)
    msg.header.frame_id = MAP_FRAME
    msg.child_frame_id = EGO_FRAME
    yaw = math.atan2(vy_mps, vx_mps)
    c, s = math.cos(yaw), math.sin(yaw)
    msg.pose.pose.position.x = float(x_m)
    msg.pose.pose.position.y = float(y_m)
    msg.pose.pose.orientation.z = math.sin(0.5 * yaw)
    msg.pose.pose.orientation.w = math.cos(0.5 * yaw)
    msg.twist.twist.linear.x = c * vx_mps + s * vy_mps
    msg.twist.twist.linear.y = -s * vx_mps + c * vy_mps
    return msg


def ego_of_odometry(msg):
    """Return (x, y, vx, vy) in ``map`` of an ego odometry message, validated."""
    check_frame(msg.header, MAP_FRAME, 'ego/odometry')
    if msg.child_frame_id != EGO_FRAME:
        raise MessageError(f'ego/odometry: child_frame_id is {msg.child_frame_id!r}, '
                           f'expected {EGO_FRAME!r}')
    p, q, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear
    x = _finite(p.x, 'ego/odometry: pose.position.x')
    y = _finite(p.y, 'ego/odometry: pose.position.y')
    qz = _finite(q.z, 'ego/odometry: pose.orientation.z')
    qw = _finite(q.w, 'ego/odometry: pose.orientation.w')
    norm = qz * qz + qw * qw
    if abs(norm - 1.0) > 1e-6 or abs(q.x) > 1e-9 or abs(q.y) > 1e-9:
        raise MessageError('ego/odometry: pose.orientation is not a unit yaw quaternion')
    c, s = (qw * qw - qz * qz) / norm, 2.0 * qw * qz / norm
    vbx = _finite(v.x, 'ego/odometry: twist.linear.x')
    vby = _finite(v.y, 'ego/odometry: twist.linear.y')
    return x, y, c * vbx - s * vby, s * vbx + c * vby


def target_msg(stamp_ns, x_m, y_m):
    """geometry_msgs/PointStamped of a target point in ``map``."""
    msg = PointStamped()
    msg.header.stamp = stamp_of_ns(stamp_ns)
    msg.header.frame_id = MAP_FRAME
    msg.point.x = float(x_m)
    msg.point.y = float(y_m)
    return msg


def target_of_msg(msg):
    """Return (x, y) of a target point message, validated."""
    check_frame(msg.header, MAP_FRAME, 'decision/target')
    return (_finite(msg.point.x, 'decision/target: point.x'),
            _finite(msg.point.y, 'decision/target: point.y'))


def path_msg(stamp_ns, path, n_samples=11, out=None):
    """nav_msgs/Path of the single path ``path`` (a QuinticPath of one), ``n_samples`` poses.

    The first pose is the start (x0, y0), the last exactly the end point (``end_x_m``,
    ``end_y_m``), so that a reader gets the target of the path bit for bit. ``out``: a Path
    message of this function to fill again (building the pose objects costs more than
    the rest of a planner tick).
    """
    x, y = path.sample(n_samples)
    x, y = x[0].tolist(), y[0].tolist()
    x[-1], y[-1] = float(path.end_x_m[0]), float(path.end_y_m[0])
    s = np.linspace(0.0, 1.0, n_samples)
    dq = np.polynomial.polynomial.polyval(s, np.polynomial.polynomial.polyder(path.coeffs[0]))
    half_yaw = 0.5 * np.arctan(dq / path.length_m[0])
    qz, qw = np.sin(half_yaw).tolist(), np.cos(half_yaw).tolist()
    msg = out if out is not None and len(out.poses) == n_samples else Path()
    msg.header.stamp = stamp_of_ns(stamp_ns)
    msg.header.frame_id = MAP_FRAME
    if msg is not out:
        msg.poses = [PoseStamped() for _ in range(n_samples)]
    for k, pose in enumerate(msg.poses):
        pose.header = msg.header
        position, orientation = pose.pose.position, pose.pose.orientation
        position.x, position.y = x[k], y[k]
        orientation.z, orientation.w = qz[k], qw[k]
    return msg


def path_of_msg(msg):
    """Return (QuinticPath of one, end_x, end_y) recovered from a path message, validated.

    The six coefficients are the least-squares fit of the samples in the normalised coordinate
    s = (x - x0) / L, exact to rounding for a path written by :func:`path_msg`. ``end_x`` and
    ``end_y`` are the last pose's coordinates, unchanged.
    """
    check_frame(msg.header, MAP_FRAME, 'planning/trajectory')
    n = len(msg.poses)
    if n < N_COEFFS:
        raise MessageError(f'planning/trajectory: poses has {n} entries, needs >= {N_COEFFS}')
    xy = np.empty((n, 2))
    for k, pose in enumerate(msg.poses):
        xy[k, 0] = pose.pose.position.x
        xy[k, 1] = pose.pose.position.y
    if not np.all(np.isfinite(xy)):
        raise MessageError('planning/trajectory: poses[].pose.position is not finite')
    x0, y0 = xy[0]
    length = xy[-1, 0] - x0
    s = (xy[:, 0] - x0) / length if length > 0 else None
    if s is None or np.any(np.diff(s) <= 0):
        raise MessageError('planning/trajectory: poses[].pose.position.x must increase')
    with np.errstate(all='ignore'):
        coeffs = _fit_matrix(n, s) @ (xy[:, 1] - y0)
    if not np.all(np.isfinite(coeffs)):
        raise MessageError('planning/trajectory: poses[].pose.position gives no finite path')
    return QuinticPath([x0], [length], [y0], [coeffs]), float(xy[-1, 0]), float(xy[-1, 1])


@functools.cache
def _uniform_pinv(n):
    return np.linalg.pinv(np.vander(np.linspace(0.0, 1.0, n), N_COEFFS, increasing=True))


def _fit_matrix(n, s):
    """Least-squares fit matrix of the samples at ``s``; cached for uniform samples."""
    if np.max(np.abs(s - np.linspace(0.0, 1.0, n))) < 1e-12:
        return _uniform_pinv(n)
    return np.linalg.pinv(np.vander(s, N_COEFFS, increasing=True))


# -- health -----------------------------------------------------------------------------

class Health:
    """A node's health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray), once a second.

    Counts the ticks handled and the messages rejected (with the last reason), and carries a
    level and a message set by the node (for example a watchdog's fallback). The timer runs
    on the steady clock, so the report comes even when sim time stands still.
    """

    def __init__(self, node, period_s=1.0):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType
        self.node = node
        self.ticks = 0
        self.rejected = 0
        self.last_reject = ''
        self.level = 0
        self.message = 'ok'
        self.values = {}
        self._array = DiagnosticArray
        self.pub = node.create_publisher(DiagnosticArray, '/diagnostics', QOS)
        node.create_timer(period_s, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def reject(self, reason):
        """Count a rejected message and log the reason, throttled."""
        self.rejected += 1
        self.last_reject = str(reason)
        self.node.get_logger().warn(f'rejected: {reason}', throttle_duration_sec=1.0)

    def set(self, level, message):
        """Set the reported level (0 OK, 1 WARN, 2 ERROR) and message."""
        self.level, self.message = level, message

    def status(self):
        """The node's DiagnosticStatus now."""
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
        values = {'ticks': self.ticks, 'rejected': self.rejected,
                  'last_rejected': self.last_reject, **self.values}
        return DiagnosticStatus(level=bytes([self.level]), name=self.node.get_name(),
                                message=self.message, hardware_id='highway_dqn',
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def publish(self):
        """Publish the status (steady-clock timer callback)."""
        msg = self._array(status=[self.status()])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)


# -- main -----------------------------------------------------------------------------------

def default_environment():
    """Keep discovery on this machine unless the user chose otherwise (DESIGN.md)."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def make_executor():
    """Return the executor the nodes spin in.

    rclpy's EventsExecutor where it exists (measured: tick latency p50 6.5 ms against 17 ms
    with the SingleThreadedExecutor in the four-node graph), else the single-threaded one;
    ``HIGHWAY_EXECUTOR=single`` forces the latter.
    """
    if os.environ.get('HIGHWAY_EXECUTOR', 'events') == 'events':
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:       # older rclpy
            pass
    return SingleThreadedExecutor()


def main_of(node_class, args=None):
    """The Jazzy ``main()`` idiom: init, spin until Ctrl-C or the node is done, clean up.

    A node signals the end of its work by setting ``node.done`` (and ``node.exit_code``). A
    parameter error (ValueError while constructing the node) is printed as one line and the
    process exits with status 2. An error raised by a callback after SIGINT or SIGTERM shut
    the context down (a publisher whose context is gone) is part of the shutdown, not a failure.
    """
    default_environment()
    rclpy.init(args=args if args is not None else sys.argv)
    try:
        node = node_class()
    except (KeyboardInterrupt, ExternalShutdownException):
        rclpy.try_shutdown()
        return 0
    except Exception as exc:
        if not rclpy.ok():              # SIGINT while the node was being built
            rclpy.try_shutdown()
            return 0
        if not isinstance(exc, ValueError):
            raise
        print(f'{node_class.__name__}: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = make_executor()
    status = 0
    try:
        executor.add_node(node)
        while rclpy.ok() and not getattr(node, 'done', False):
            executor.spin_once(timeout_sec=0.1)
        status = getattr(node, 'exit_code', 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return status
