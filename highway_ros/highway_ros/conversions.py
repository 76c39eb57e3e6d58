"""The ego's and the planner's messages as core values, and back: odometry, target, path.

Every reader validates what it converts: a message that the node must not compute anything
from raises :class:`MessageError`, whose text names the field. Frames follow REP 105: poses in
``map`` (x along the road, y lateral), the ego's twist in ``base_link``.
"""

from dataclasses import dataclass
import functools
import math

from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import Odometry, Path
import numpy as np

from highway_common.path import N_COEFFS, QuinticPath

from .stamps import stamp_of_ns

MAP_FRAME = 'map'
EGO_FRAME = 'base_link'


class MessageError(ValueError):
    """A message that the node must not compute anything from; the text names the field."""


@dataclass(frozen=True)
class MessageBounds:
    """Plausibility bounds of the world messages (``docs/interfaces.md``): beyond, rejected.

    Finite is not enough: a position of 1e300 m is finite and turns every observation and
    Q-value into NaN. The bounds are far from anything a highway run produces, so that no
    genuine message is ever refused.
    """

    road_width_m: float = 7.0
    """Width of the road [m] (n_lanes * lane_width_m of the scenario)."""

    lateral_margin_m: float = 10.0
    """How far beside the road a position may lie [m]."""

    max_abs_x_m: float = 1.0e6
    """Largest |x| of any position [m] (the road is straight; runs are tens of km at most)."""

    max_speed_mps: float = 100.0
    """Largest |speed| of any vehicle [m/s] (360 km/h)."""

    max_vehicle_length_m: float = 30.0
    """Largest vehicle length [m]."""

    max_vehicle_width_m: float = 5.0
    """Largest vehicle width [m]."""

    @classmethod
    def for_scenario(cls, scenario):
        """The bounds of a :class:`~highway_common.scenarios.ScenarioParams`' road."""
        return cls(road_width_m=float(scenario.road_width_m))

    def check_position(self, x, y, field):
        """Raise MessageError naming ``field`` unless (x, y) [m] is plausible."""
        if abs(x) > self.max_abs_x_m:
            raise MessageError(f'{field}.x is implausible ({x:g} m; |x| <= '
                               f'{self.max_abs_x_m:g} m)')
        if not -self.lateral_margin_m <= y <= self.road_width_m + self.lateral_margin_m:
            raise MessageError(f'{field}.y is implausible ({y:g} m; the road is 0 to '
                               f'{self.road_width_m:g} m wide)')

    def check_speed(self, v, field):
        """Raise MessageError naming ``field`` unless |v| [m/s] is plausible."""
        if abs(v) > self.max_speed_mps:
            raise MessageError(f'{field} is implausible ({v:g} m/s; |v| <= '
                               f'{self.max_speed_mps:g} m/s)')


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


def ego_of_odometry(msg, bounds=None):
    """Return (x, y, vx, vy) in ``map`` of an ego odometry message, validated.

    With ``bounds`` (a :class:`MessageBounds`) the position and speed must be plausible too.
    """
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
    if bounds is not None:
        bounds.check_position(x, y, 'ego/odometry: pose.position')
        bounds.check_speed(math.hypot(vbx, vby), 'ego/odometry: twist.linear')
    return x, y, c * vbx - s * vby, s * vbx + c * vby


def target_msg(stamp_ns, x_m, y_m):
    """geometry_msgs/PointStamped of a target point in ``map``."""
    msg = PointStamped()
    msg.header.stamp = stamp_of_ns(stamp_ns)
    msg.header.frame_id = MAP_FRAME
    msg.point.x = float(x_m)
    msg.point.y = float(y_m)
    return msg


def target_of_msg(msg, bounds=None):
    """Return (x, y) of a target point message, validated (plausible with ``bounds``)."""
    check_frame(msg.header, MAP_FRAME, 'decision/target')
    x = _finite(msg.point.x, 'decision/target: point.x')
    y = _finite(msg.point.y, 'decision/target: point.y')
    if bounds is not None:
        bounds.check_position(x, y, 'decision/target: point')
    return x, y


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
