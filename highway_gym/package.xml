<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>highway_gym</name>
  <version>0.1.0</version>
  <description>Decision environment: observations, reward, actions, shield, Gymnasium envs.</description>
  <maintainer email="maintainers@highway-dqn.dev">Highway DQN maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>highway_common</exec_depend>
  <exec_depend>sim_node</exec_depend>
  <exec_depend>planner_node</exec_depend>
  <exec_depend>controller_node</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <!-- Optional: render_mode='human' opens a pygame window. -->
  <exec_depend>python3-pygame</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
