#!/usr/bin/env bash
# Source ROS 2 and the workspace, put the venv's packages on the path, then run the command.
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
export PATH=/opt/venv/bin:$PATH
# colcon builds the executables with the system python3 (what `ros2 run` starts); the venv's
# packages (torch, numba, osqp, mcap, ...) must be on its path too.
VENV_SITE=$(/opt/venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
export PYTHONPATH=$VENV_SITE${PYTHONPATH:+:$PYTHONPATH}
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
exec "$@"
