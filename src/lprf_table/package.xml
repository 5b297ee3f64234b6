<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lprf_table</name>
  <version>0.1.0</version>
  <description>Rotary table node and drivers (PiKRON MARS 8 over serial).</description>
  <maintainer email="lprf@example.org">lprf developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>lprf</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>lprf_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
