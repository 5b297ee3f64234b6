<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lprf_bringup</name>
  <version>0.1.0</version>
  <description>Bringing the lprf node set up: lprf up, its profiles, the launch file, the demo, RViz, the live view.</description>
  <maintainer email="lprf@example.org">lprf developers</maintainer>
  <license>Apache-2.0</license>

  <!-- the nodes a profile starts -->
  <exec_depend>lprf_camera</exec_depend>
  <exec_depend>lprf_table</exec_depend>
  <exec_depend>lprf_tracker</exec_depend>
  <exec_depend>lprf_calibration</exec_depend>
  <exec_depend>lprf_reconstruction</exec_depend>
  <exec_depend>lprf_inspection</exec_depend>
  <exec_depend>foxglove-sdk</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>lprf</exec_depend>
  <exec_depend>lprf_interfaces</exec_depend>
  <exec_depend>lprf_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>rclpy</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>std_msgs</test_depend>
  <test_depend>std_srvs</test_depend>
  <test_depend>action_msgs</test_depend>
  <test_depend>python3-mcap-ros2-support</test_depend>
  <test_depend>python3-mcap</test_depend>
  <test_depend>python3-websockets</test_depend>
  <test_depend>sensor_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
