<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>clothmocap_bringup</name>
  <version>0.1.0</version>
  <description>The clothmocap command-line tool, bag player and recorder, launch of the node graph and the shipped Fast DDS profiles.</description>
  <maintainer email="clothmocap@example.com">clothmocap developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>std_msgs</depend>
  <depend>clothmocap_msgs</depend>
  <depend>clothmocap_core</depend>
  <depend>clothmocap_segmentation</depend>
  <depend>clothmocap_tracker</depend>
  <depend>clothmocap_studio</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
