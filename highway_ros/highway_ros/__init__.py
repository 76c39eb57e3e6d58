"""The ROS runtime of the node graph: QoS, stamps, tick sync, conversions, health, main().

Every node module imports from here; no core module does.
"""
