<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>probemde_nodes</name>
  <version>0.1.0</version>
  <description>ProbeMDE ROS 2 nodes (scene publisher, MDE ensemble server, SVGD probe planner, arm driver, session recorder), the session launcher and the probemde CLI.</description>
  <maintainer email="maintainers@probemde.org">ProbeMDE maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>probemde_core</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
