cmake_minimum_required(VERSION 3.8)
project(lprf_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/LaserLine.msg"
  "msg/TableState.msg"
  "msg/CalibrationBoard.msg"
  "msg/CalibrationFrame.msg"
  "srv/Capture.srv"
  "srv/CalibrateCamera.srv"
  "srv/CalibrateLaserPlane.srv"
  "srv/CalibrateTableAxis.srv"
  "srv/SaveCalibration.srv"
  "srv/LoadCalibration.srv"
  "srv/SaveScan.srv"
  "srv/Evaluate.srv"
  "action/RotateTable.action"
  "action/Scan.action"
  DEPENDENCIES std_msgs sensor_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
