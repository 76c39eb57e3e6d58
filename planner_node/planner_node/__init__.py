"""Quintic curvature-minimising trajectory planner (OSQP) and its ROS 2 node."""
