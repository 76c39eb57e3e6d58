"""Wall-clock timers of the nodes: waits that must run while sim time stands still."""

from rclpy.clock import Clock, ClockType


def steady_timer(node, period_s, callback):
    """A timer of ``node`` on the steady clock (sim time may not advance while it waits)."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def cancel_timer(node, timer):
    """Cancel and destroy ``timer`` if there is one; return None, the timer's new value."""
    if timer is not None:
        timer.cancel()
        node.destroy_timer(timer)
    return None
