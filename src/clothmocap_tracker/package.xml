<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>clothmocap_tracker</name>
  <version>0.1.0</version>
  <description>Pose tracker: skeleton with twists, cloth draping with fixed points and wind, fitting the projected model to the silhouettes of all cameras.</description>
  <maintainer email="clothmocap@example.com">clothmocap developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>shape_msgs</depend>
  <depend>std_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>clothmocap_msgs</depend>
  <depend>clothmocap_core</depend>
  <exec_depend>clothmocap_core</exec_depend>
  <!-- the in-frame Fig. 5 loop re-segments with the level set (clothmocap_tracker.inframe) -->
  <exec_depend>clothmocap_segmentation</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
