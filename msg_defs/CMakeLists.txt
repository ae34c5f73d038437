cmake_minimum_required(VERSION 3.19)
project(prs3_calibration_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

# Only needed for ROS 2 taken from PyPI wheels; does nothing on a regular ROS 2 install.
include(cmake/pypi_wheel_include_fix.cmake)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/KinematicParameters.msg"
  "msg/ExtendedParameters.msg"
  "msg/SingularReading.msg"
  "msg/CalibrationProgress.msg"
  "srv/Calibrate.srv"
  "srv/Verify.srv"
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
