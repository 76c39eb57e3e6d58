"""Tick acceptance and tick sync: which messages a node takes, and how a tick's are matched.

The rule (``docs/interfaces.md``, "Tick acceptance"): a message is validated, and its stamp
checked, when it arrives, and only a valid message with an acceptable stamp is ever stored.
A stamp is acceptable when it lies on the tick grid (a whole multiple of the decision step)
and inside the window around the current tick: from ``behind_ticks`` ticks before the latest
``/clock`` to ``ahead_ticks`` after it (the messages of tick k may overtake ``/clock`` k on
their way). So no publisher can fill a node's buffers, move its last-answered stamp into the
future or make it ignore the genuine ticks: whatever it sends is rejected and counted on
``/diagnostics``, or lies in the window that the genuine graph fills as well. Where two valid
messages of one topic carry the same stamp, the first one received is kept and the second is
counted as a duplicate (unless it is the same message again: the lockstep simulator repeats a
tick it got no answer to).
"""

import functools

from .conversions import MessageError, path_of_msg
from .qos import QOS
from .stamps import TICK_NS, ns_of_stamp


class TickWindow:
    """The stamps a node accepts now: on the tick grid, near the latest ``/clock``.

    ``clock_ns`` is a function that returns the node's sim time [ns] (the latest ``/clock``,
    0 before the first); ``None`` (a node without sim time) checks the grid only.
    """

    def __init__(self, dt_ns, clock_ns=None, ahead_ticks=1, behind_ticks=2):
        """Accept stamps k * dt_ns within [now - behind, now + ahead] ticks."""
        if dt_ns <= 0 or ahead_ticks < 1 or behind_ticks < 0:
            raise ValueError('TickWindow needs dt_ns > 0, ahead_ticks >= 1, behind_ticks >= 0')
        self.dt_ns = int(dt_ns)
        self.clock_ns = clock_ns
        self.ahead_ticks = int(ahead_ticks)
        self.behind_ticks = int(behind_ticks)

    @property
    def capacity(self):
        """How many distinct stamps the window can hold at once."""
        return self.ahead_ticks + self.behind_ticks + 1

    def bounds(self):
        """(lowest, highest) acceptable stamp now [ns]; None where unbounded."""
        if self.clock_ns is None:
            return None, None
        now = self.clock_ns() // self.dt_ns * self.dt_ns
        return now - self.behind_ticks * self.dt_ns, now + self.ahead_ticks * self.dt_ns

    def check(self, topic, stamp_ns):
        """Raise MessageError naming ``topic`` unless ``stamp_ns`` is acceptable now."""
        if stamp_ns < 0:
            raise MessageError(f'{topic}: stamp {stamp_ns} ns is negative (sim time starts at 0)')
        if stamp_ns % self.dt_ns:
            raise MessageError(f'{topic}: stamp {stamp_ns} ns is not on the tick grid '
                               f'(multiples of {self.dt_ns} ns)')
        low, high = self.bounds()
        if low is not None and not low <= stamp_ns <= high:
            raise MessageError(f'{topic}: stamp {stamp_ns} ns is outside the accepted window '
                               f'[{low}, {high}] ns around the current tick')


def tick_window(node):
    """The :class:`TickWindow` of a node: its scenario's decision step, its sim clock.

    A node without ``use_sim_time`` has no common clock with the graph; it checks the grid
    only (and says so).
    """
    scenario = getattr(node, 'scenario', None)
    dt_ns = round(scenario.dt_s * 1e9) if scenario is not None else TICK_NS
    if not node.get_parameter('use_sim_time').value:
        node.get_logger().warn('use_sim_time is off: stamps are checked against the tick grid '
                               'only, not against /clock')
        return TickWindow(dt_ns)
    return TickWindow(dt_ns, lambda: node.get_clock().now().nanoseconds)


class TickSync:
    """Match the messages of one tick across topics by exact stamp (like ExactTime sync).

    ``add`` returns ``{topic: value}`` once every topic has a value with the stamp just added,
    else None. Complete ticks and anything older are forgotten, so a tick that is sent again
    (the lockstep simulator repeats a tick after a timeout) completes again and the node can
    answer it with its cached output. At most ``depth`` stamps are kept per topic (the
    window's capacity, so that a genuine tick is never evicted by anything acceptable).
    """

    def __init__(self, topics, depth=8):
        self.topics = tuple(topics)
        self.depth = depth
        self._pending = {t: {} for t in self.topics}

    def add(self, topic, stamp_ns, value, same=None):
        """Store ``value``; return the complete set of tick ``stamp_ns`` if it is complete.

        A second value for a (topic, stamp) already held is not stored: if ``same(old, new)``
        says it is the same message, the tick is checked again as if it had come anew (a
        repeated tick); otherwise ``add`` raises :class:`DuplicateStamp`.
        """
        pending = self._pending[topic]
        if stamp_ns in pending and not (same is not None and same(pending[stamp_ns], value)):
            raise DuplicateStamp(f'{topic}: a second, different message stamped {stamp_ns} ns '
                                 'was ignored (the first one received is kept)')
        pending.setdefault(stamp_ns, value)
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


class DuplicateStamp(MessageError):
    """A second, different message of one topic and stamp (the first one is kept)."""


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

    The node provides ``self.sync`` (a :class:`TickSync`), ``self.window`` (a
    :class:`TickWindow`), ``self.health`` (a :class:`~highway_ros.health.Health`),
    ``self.decoders`` ({topic: function(msg) -> value, raising MessageError naming the field})
    and ``on_tick(stamp_ns, {topic: value})``. Every message is checked and decoded when it
    arrives; what fails is counted as rejected and never stored.
    """

    def subscribe_ticks(self, inputs):
        """Subscribe to the inputs of a tick and set up their window, decoders and sync.

        ``inputs``: {key: (message type, topic, decoder)}; the key ``episode`` is
        ``sim/episode``, whose stamp is a value rather than a header.
        """
        self.window = tick_window(self)
        self.sync = TickSync(tuple(inputs), depth=self.window.capacity)
        self.decoders = {key: decoder for key, (_, _, decoder) in inputs.items()}
        self.topic_names = {key: topic for key, (_, topic, _) in inputs.items()}
        for key, (msg_type, topic, _) in inputs.items():
            callback = (self.on_episode if key == 'episode'
                        else functools.partial(self._on_stamped, key))
            self.create_subscription(msg_type, topic, callback, QOS)

    def _on_stamped(self, key, msg):
        self.on_msg(key, msg, msg.header.stamp)

    def on_episode(self, msg):
        """sim/episode has no header: its stamp is a value."""
        stamp = next((kv.value for kv in msg.values if kv.key == 'stamp_ns'), None)
        try:
            stamp = int(stamp)
        except (TypeError, ValueError):
            self.health.reject('sim/episode: no integer stamp_ns value')
            return
        self.on_msg('episode', msg, stamp)

    def on_msg(self, key, msg, stamp):
        """Check, decode and collect a tick's message; call ``on_tick`` when it is complete."""
        stamp = stamp if isinstance(stamp, int) else ns_of_stamp(stamp)
        try:
            self.window.check(self.topic_names[key], stamp)
            value = self.decoders[key](msg)
            tick = self.sync.add(key, stamp, value, same=_same_value)
        except DuplicateStamp as exc:
            self.health.count('duplicates', exc)
            return
        except MessageError as exc:
            self.health.reject(exc)
            return
        if tick is not None:
            self.on_tick(stamp, tick)

    def receive_path(self, msg):
        """Check a ``planning/trajectory`` message and keep it in ``self.paths`` by stamp.

        Returns its stamp, or None when it is rejected (reported). ``self.paths`` maps the
        recent stamps to (QuinticPath, end point).
        """
        stamp = self.accept_stamp('planning/trajectory', msg)
        if stamp is None:
            return None
        try:
            path, end_x, end_y = path_of_msg(msg)
        except MessageError as exc:
            self.health.reject(exc)
            return None
        keep_recent(self.paths, stamp, (path, (end_x, end_y)))
        return stamp

    def accept_stamp(self, topic, msg):
        """The stamp [ns] of a message outside the tick sync, or None (then rejected)."""
        stamp = ns_of_stamp(msg.header.stamp)
        try:
            self.window.check(topic, stamp)
        except MessageError as exc:
            self.health.reject(exc)
            return None
        return stamp


def keep_recent(mapping, stamp_ns, value, depth=8):
    """Store ``value`` under ``stamp_ns``; forget all but the ``depth`` newest stamps."""
    mapping[stamp_ns] = value
    for old in sorted(mapping)[:-depth]:
        del mapping[old]


def _same_value(old, new):
    """Whether two decoded values are equal (numbers, tuples, dicts and numpy arrays)."""
    import numpy as np
    if isinstance(old, (tuple, list)) and isinstance(new, (tuple, list)):
        return len(old) == len(new) and all(_same_value(a, b) for a, b in zip(old, new))
    if isinstance(old, dict) and isinstance(new, dict):
        return old.keys() == new.keys() and all(_same_value(old[k], new[k]) for k in old)
    if isinstance(old, np.ndarray) or isinstance(new, np.ndarray):
        return np.array_equal(old, new)
    try:
        return bool(old == new)
    except (TypeError, ValueError):
        return False
