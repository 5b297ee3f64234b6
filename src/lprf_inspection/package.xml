<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lprf_inspection</name>
  <version>0.1.0</version>
  <description>Inspection of scans: precision evaluation against known artifacts, its reports, the Evaluate service.</description>
  <maintainer email="lprf@example.org">lprf developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>lprf</exec_depend>
  <exec_depend>lprf_sim</exec_depend>
  <exec_depend>lprf_calibration</exec_depend>
  <exec_depend>lprf_reconstruction</exec_depend>
  <exec_depend>lprf_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
