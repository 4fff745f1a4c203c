<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pushcell_common</name>
  <version>0.1.0</version>
  <description>Shared ROS-free rigid-body math, object shapes, trial bags and the pushcell CLI.</description>
  <maintainer email="dev@pushcell.invalid">PushCell developers</maintainer>
  <license>Apache-2.0</license>


  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
