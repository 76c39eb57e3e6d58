#!/usr/bin/env bash
# Source ROS 2 and the workspace, add the venv's packages behind ROS's, then run the command.
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
# colcon builds the executables with the system python3 (what `ros2 run` starts). The venv's
# packages (torch, numba, osqp, mcap, ...) go after ROS's on its path, and the venv holds no
# numpy: the image's numpy is the one ROS's message modules were compiled against.
VENV_SITE=$(/opt/venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
export PYTHONPATH=${PYTHONPATH:+$PYTHONPATH:}$VENV_SITE
export PATH=$PATH:/opt/venv/bin
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
exec "$@"
