<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmp_impedance</name>
  <version>0.1.0</version>
  <description>
    Learning variable-impedance skills from human demonstration: sEMG stiffness estimation,
    a phase-synchronised trajectory + stiffness DMP, a joint impedance bridge for Baxter's
    torque mode, a fake Baxter with left-arm rigid-body dynamics and a cutting task, and
    rosbag2-compatible MCAP recording and replay.
  </description>
  <maintainer email="dmp-impedance@example.org">dmp_impedance developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <!-- rosbags: the Jazzy type store behind canonical CDR and the message templates (run time);
       the tests also use it as an independent bag reader -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-rich</exec_depend>
  <!-- pylsl: emg_publisher source:=lsl and the live calibration (its PyPI wheel bundles liblsl) -->
  <exec_depend>python3-pylsl-pip</exec_depend>
  <!-- launch/*.launch.py (`ros2 launch`); not needed by `dmp-impedance up`, which starts the same nodes -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
