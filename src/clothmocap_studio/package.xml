<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>clothmocap_studio</name>
  <version>0.1.0</version>
  <description>Synthetic studio: renders a 4-camera rig filming a subject in a skirt or shorts with ground truth, as rosbag2 sequences.</description>
  <maintainer email="clothmocap@example.com">clothmocap developers</maintainer>
  <license>Apache-2.0</license>

  <depend>clothmocap_msgs</depend>
  <depend>clothmocap_core</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
