<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>prs3_calibration</name>
  <version>0.1.0</version>
  <description>
    Self-calibration of 3-PRS parallel manipulators from their actuator encoders alone, by
    driving them through direct kinematic singularities: simulator, singular-reading detector and
    Levenberg-Marquardt calibrator nodes over a pure numpy/scipy core.
  </description>
  <maintainer email="prs3-calibration@example.com">The prs3_calibration authors</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>sensor_msgs</depend>
  <depend>std_srvs</depend>
  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>prs3_calibration_msgs</depend>

  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>domain_coordinator</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- threadpoolctl (optional, pip): one BLAS thread for the core; rosdep has no key. -->
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
