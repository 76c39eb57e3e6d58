<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>decision_node</name>
  <version>0.1.0</version>
  <description>Observations, reward, Gymnasium environments and the DQN decision maker.</description>
  <maintainer email="maintainers@highway-dqn.dev">Highway DQN maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>highway_common</exec_depend>
  <exec_depend>highway_ros</exec_depend>
  <exec_depend>highway_gym</exec_depend>
  <exec_depend>sim_node</exec_depend>
  <exec_depend>planner_node</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-torch-pip</exec_depend>
  <exec_depend>python3-safetensors-pip</exec_depend>
  <exec_depend>python3-threadpoolctl-pip</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Optional: the trainer logs tb/ when present. -->
  <exec_depend>python3-tensorboard-pip</exec_depend>
  <!-- Optional: highway-reproduce's Ray engine and highway-sweep (Ray Tune, Optuna). -->
  <exec_depend>python3-ray-pip</exec_depend>
  <exec_depend>python3-optuna-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
