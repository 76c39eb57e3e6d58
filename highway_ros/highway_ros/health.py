"""A node's health on ``/diagnostics``: ticks handled, messages rejected, level and message."""

import re

from .qos import QOS

MAX_LOGGED_KINDS = 200
"""Distinct kinds of rejection logged unthrottled (bounded: a publisher may invent kinds)."""
FINAL_ACK_S = 0.5
"""How long a node's last report waits for its readers' acknowledgements at exit [s]."""
_NUMBERS = re.compile(r'[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?|nan|inf', re.I)


class Health:
    """A node's health on ``/diagnostics`` (DiagnosticArray): once a second, and as it exits.

    The last report comes from :meth:`final`, which :func:`highway_ros.runtime.main_of`
    calls as the node stops.

    Counts the ticks handled and the messages rejected (with the last reason), and carries a
    level and a message set by the node (for example a watchdog's fallback). The timer runs
    on the steady clock, so the report comes even when sim time stands still, and every
    node stamps its report with the system (wall) clock: diagnostics describe the processes,
    not the simulated world, and a report before the first ``/clock`` has a real stamp too.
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
        self._kinds = set()
        self._array = DiagnosticArray
        self._wall = Clock(clock_type=ClockType.SYSTEM_TIME)
        self.pub = node.create_publisher(DiagnosticArray, '/diagnostics', QOS)
        node.create_timer(period_s, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def reject(self, reason):
        """Count a rejected message and log the reason.

        The first rejection of each kind (the reason with its numbers taken out) is logged at
        once, so that every kind of bad input leaves a line naming its field; repeats of a
        kind are logged at most once a second.
        """
        self.rejected += 1
        self.last_reject = str(reason)
        kind = _NUMBERS.sub('#', self.last_reject)
        if kind not in self._kinds and len(self._kinds) < MAX_LOGGED_KINDS:
            self._kinds.add(kind)
            self.node.get_logger().warn(f'rejected: {reason}')
        else:
            self.node.get_logger().warn(f'rejected: {reason}', throttle_duration_sec=1.0)

    def count(self, key, reason):
        """Count an event under ``values[key]`` (not a rejection) and log it, throttled."""
        self.values[key] = self.values.get(key, 0) + 1
        self.node.get_logger().warn(f'{key}: {reason}', throttle_duration_sec=1.0)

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
        """Publish the status (steady-clock timer callback), stamped with the wall clock."""
        msg = self._array(status=[self.status()])
        msg.header.stamp = self._wall.now().to_msg()
        self.pub.publish(msg)

    def final(self, timeout_s=FINAL_ACK_S):
        """Publish the status once more as the node exits, and wait for its readers' acks.

        What the node counted since its last report would otherwise be lost with the process:
        a reader of ``/diagnostics`` sees the node's complete counts in its last report. The
        wait is bounded (``timeout_s``), so a reader that does not acknowledge cannot hold
        the exit.
        """
        from rclpy.duration import Duration
        self.publish()
        self.pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))
