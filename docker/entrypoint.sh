#!/usr/bin/env bash
# Source ROS 2 and the workspace, put the venv's packages on the path, then run the command.
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
export PATH=/opt/venv/bin:$PATH
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
exec "$@"
