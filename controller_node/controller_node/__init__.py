"""Longitudinal controller (paper eq. 10) and its ROS 2 node."""
