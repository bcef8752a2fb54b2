<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>grinding_force_estimator</name>
  <version>0.1.0</version>
  <description>
    Drift-free grinding contact-force estimation from the vibration frequency of a wrist
    force/torque signal (Mel spectrogram + TDNN), an impedance controller with a disturbance
    observer, and a MuJoCo grinding simulator standing in for the robot.
  </description>
  <maintainer email="maintainers@grinding-force-estimator.invalid">grinding_force_estimator maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- Not in rosdep's base keys on every platform: install with pip on the robot PC. -->
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-mujoco</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>
  <exec_depend>python3-mcap</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-librosa</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
