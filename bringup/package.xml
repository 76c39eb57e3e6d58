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
  <exec_depend>highway_gym</exec_depend>
  <exec_depend>sim_node</exec_depend>
  <exec_depend>planner_node</exec_depend>
  <exec_depend>controller_node</exec_depend>
  <exec_depend>decision_node</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
