<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>clothmocap_core</name>
  <version>0.1.0</version>
  <description>Shared pure-numpy core of clothmocap: data contract readers and validators, camera and subject models, kinematics (twists, exponential map, kinematic chains).</description>
  <maintainer email="clothmocap@example.com">clothmocap developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
