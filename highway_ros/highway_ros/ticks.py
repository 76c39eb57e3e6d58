"""Tick sync: the messages of one tick, matched across topics by exact stamp."""

from .stamps import ns_of_stamp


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
