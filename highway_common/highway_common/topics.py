"""The topics of the node graph and their message types (``docs/interfaces.md``).

One table for every tool that subscribes to the graph by name without its nodes: the recorder,
the live view. Relative names resolve in the subscriber's namespace.
"""

GRAPH_TOPICS = {
    '/clock': 'rosgraph_msgs/msg/Clock',
    'ego/odometry': 'nav_msgs/msg/Odometry',
    'traffic/objects': 'sensor_msgs/msg/PointCloud2',
    'sim/episode': 'diagnostic_msgs/msg/DiagnosticStatus',
    'decision/target': 'geometry_msgs/msg/PointStamped',
    'planning/trajectory': 'nav_msgs/msg/Path',
    'control/command': 'geometry_msgs/msg/AccelStamped',
    'viz/markers': 'visualization_msgs/msg/MarkerArray',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
"""Topic -> message type of every topic of the graph."""

TICK_TOPICS = tuple(t for t in GRAPH_TOPICS if t != '/diagnostics')
"""The topics that carry a message every tick (the rest report once a second)."""
