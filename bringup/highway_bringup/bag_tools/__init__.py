"""Offline tools for recorded bags, without rclpy: ``highway-bag info|metrics|render|compare``.

- ``info BAG`` (:mod:`.info`): like ``ros2 bag info``: files, size, duration, start and end,
  message count, chunk compression, and per topic its type, count and serialization format.
- ``metrics BAG`` (:mod:`.metrics`): per episode, recomputed from the recorded messages
  (docs/interfaces.md): episode index, seed, status, steps, completed, collision, average
  velocity, minimum gap to another vehicle and maximum lateral acceleration of the ego; then
  the totals. The module docstring gives the exact definitions.
- ``render BAG --episode K -o OUT`` (:mod:`.render`): the episode drawn by the simulator's own
  renderer (:func:`sim_node.render.render_frame`), as PNG frames in a directory or as one GIF.
- ``compare OLD NEW --topic T`` (:mod:`.compare`): the messages of topic T in two bags,
  matched by stamp.
- ``reindex BAG -o NEW``: rewrite an unfinished bag (a killed recorder, a cut file) into a
  complete one with the messages up to its last complete chunk
  (:func:`highway_bringup.rosbag.reindex`).

:mod:`.ticks` decodes the graph's per-tick messages for metrics and render; :mod:`.cli` is the
command line (``python -m highway_bringup.bag_tools`` runs it too).
"""

from .cli import main

__all__ = ['main']
