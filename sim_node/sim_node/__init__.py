"""Batched highway simulator core and its ROS 2 node."""
