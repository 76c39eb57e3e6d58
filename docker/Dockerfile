# The stack on the official ROS 2 Jazzy image (Ubuntu 24.04, Python 3.12), built with colcon.
#   docker build -f docker/Dockerfile -t highway-dqn .          (from the repository root)
#   docker run --rm -it highway-dqn ros2 launch highway_bringup highway.launch.py
# docker/README.md explains the choices: CPU torch, the venv behind ROS's Python, rosdep.
FROM ros:jazzy

ENV DEBIAN_FRONTEND=noninteractive
SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# The distribution's packages move with the image's snapshot: pinning them breaks the build
# as soon as the archive rolls over, so versions are left to the base image.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3-venv python3-pip \
    && rm -rf /var/lib/apt/lists/*

# Pip-only libraries in a venv that sees the image's Python packages (--system-site-packages)
# and has no numpy of its own: ROS's message modules are compiled against the image's numpy.
# torch: the CPU build from PyTorch's CPU index (PyPI's Linux wheels are the CUDA ones).
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG TORCH_VERSION=2.13.0+cpu
COPY requirements-runtime.txt /tmp/requirements-runtime.txt
RUN python3 -m venv --system-site-packages /opt/venv \
    && /opt/venv/bin/pip install --no-cache-dir --index-url "$TORCH_INDEX_URL" \
        "torch==$TORCH_VERSION" \
    && grep -v '^numpy==' /tmp/requirements-runtime.txt > /tmp/requirements-venv.txt \
    && /opt/venv/bin/pip install --no-cache-dir -r /tmp/requirements-venv.txt \
    && if /opt/venv/bin/pip list --path "$(/opt/venv/bin/python -c \
        'import sysconfig; print(sysconfig.get_paths()["purelib"])')" | grep -qi '^numpy '; \
       then echo 'the venv must not hold a numpy of its own' >&2; exit 1; fi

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

# The package.xml dependencies: ROS and apt keys from rosdistro, the pip keys rosdistro lacks
# from docker/rosdep.yaml. With the venv first on PATH rosdep's pip is the venv's, which
# already holds every pip key (pinned above), so rosdep installs only apt packages.
COPY docker/rosdep.yaml /etc/ros/rosdep/highway.yaml
RUN echo 'yaml file:///etc/ros/rosdep/highway.yaml' \
        > /etc/ros/rosdep/sources.list.d/50-highway.list \
    && apt-get update \
    && rosdep update --rosdistro "$ROS_DISTRO" \
    && PATH=/opt/venv/bin:$PATH rosdep install --from-paths src --ignore-src -y \
        --rosdistro "$ROS_DISTRO" \
    && rm -rf /var/lib/apt/lists/*

RUN . /opt/ros/jazzy/setup.sh \
    && colcon build --event-handlers console_direct+

# The console scripts (highway-run, highway-train, dqn_policy, ...) on PATH; they still need
# the environment of the entrypoint (ROS, the workspace and the venv on PYTHONPATH).
RUN for lib in /ws/install/*/lib/*/; do \
        case "$lib" in */python3*) continue ;; esac; \
        ln -sf "$lib"* /usr/local/bin/; \
    done

COPY docker/entrypoint.sh /entrypoint.sh
RUN chmod +x /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash"]
