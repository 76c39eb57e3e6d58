# rosdep keys of the pip-only libraries that rosdistro does not define (the others used by the
# package.xml files are rosdistro's). The image lists this file as a rosdep source:
#   echo "yaml file:///etc/ros/rosdep/highway.yaml" > /etc/ros/rosdep/sources.list.d/50-highway.list
# On any ROS machine the same two lines make `rosdep install --from-paths` resolve them.
python3-torch-pip:
  '*':
    pip:
      packages: [torch]
python3-numba-pip:
  '*':
    pip:
      packages: [numba]
python3-osqp-pip:
  '*':
    pip:
      packages: [osqp]
python3-safetensors-pip:
  '*':
    pip:
      packages: [safetensors]
python3-threadpoolctl-pip:
  '*':
    pip:
      packages: [threadpoolctl]
python3-mcap-pip:
  '*':
    pip:
      packages: [mcap]
python3-mcap-ros2-support-pip:
  '*':
    pip:
      packages: [mcap-ros2-support]
python3-lz4-pip:
  '*':
    pip:
      packages: [lz4]
python3-zstandard-pip:
  '*':
    pip:
      packages: [zstandard]
python3-foxglove-sdk-pip:
  '*':
    pip:
      packages: [foxglove-sdk]
python3-ray-pip:
  '*':
    pip:
      packages: [ray]
python3-optuna-pip:
  '*':
    pip:
      packages: [optuna]
