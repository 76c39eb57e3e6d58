<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>highway_bringup</name>
  <version>0.1.0</version>
  <description>Parameters, launch file and graph tools for the highway DQN stack.</description>
  <maintainer email="maintainers@highway-dqn.dev">Highway DQN maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>highway_common</exec_depend>
  <exec_depend>highway_ros</exec_depend>
  <!-- The launch file and highway-run start the four nodes. -->
  <exec_depend>sim_node</exec_depend>
  <exec_depend>planner_node</exec_depend>
  <exec_depend>controller_node</exec_depend>
  <exec_depend>decision_node</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- ros2 bag record -s mcap (docker/README.md). -->
  <exec_depend>rosbag2_storage_mcap</exec_depend>
  <!-- The recorder and player load every topic type of the graph. -->
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-zstandard-pip</exec_depend>
  <exec_depend>python3-lz4-pip</exec_depend>
  <!-- The Foxglove live view (foxglove_view). -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
