# The stack on the official ROS 2 Jazzy image (Ubuntu 24.04, Python 3.12), built with colcon.
#   docker build -f docker/Dockerfile -t highway-dqn .
#   docker run --rm -it highway-dqn ros2 launch highway_bringup highway.launch.py
#   docker run --rm -it highway-dqn ros2 run decision_node dqn_policy
#   docker run --rm -it highway-dqn ros2 run highway_bringup highway-run --episodes 3
FROM ros:jazzy

ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3-venv python3-pip \
    && rm -rf /var/lib/apt/lists/*

# Python dependencies in a venv that also sees the ROS packages of the image (rclpy, msgs).
COPY requirements-runtime.txt /tmp/requirements-runtime.txt
RUN python3 -m venv --system-site-packages /opt/venv \
    && /opt/venv/bin/pip install --no-cache-dir -r /tmp/requirements-runtime.txt

# The eight packages as a colcon workspace.
WORKDIR /ws
COPY highway_common src/highway_common
COPY highway_ros src/highway_ros
COPY sim_node src/sim_node
COPY planner_node src/planner_node
COPY controller_node src/controller_node
COPY highway_gym src/highway_gym
COPY decision_node src/decision_node
COPY bringup src/bringup
RUN . /opt/ros/jazzy/setup.sh \
    && PATH=/opt/venv/bin:$PATH colcon build --event-handlers console_direct-

COPY docker/entrypoint.sh /entrypoint.sh
RUN chmod +x /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash"]
