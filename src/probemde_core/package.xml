<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>probemde_core</name>
  <version>0.1.0</version>
  <description>ProbeMDE functional core without ROS: simulated airway scenes, depth ensemble, uncertainty gradient, SVGD planners, concentric-tube arm model, metrics and bag I/O.</description>
  <maintainer email="maintainers@probemde.org">ProbeMDE maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
