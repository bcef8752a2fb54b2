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

  <!-- Every key below is a Jazzy rosdep key (test/test_package_xml.py checks them against
       test/data/rosdep-jazzy-keys.txt). docs/ros.md has the rosdep commands: a robot PC
       installs the dependency types buildtool and exec (build and run the nodes); a
       development PC all types with GFE_SIM=1 GFE_TOOLS=1 (simulator, tools, tests). -->
  <buildtool_depend>python3-setuptools</buildtool_depend>

  <!-- The nodes force_estimator, force_estimator_managed and impedance_controller import
       exactly these at run time (test/test_package_xml.py starts them and lists the imported
       modules), the launch files import launch and launch_ros. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <!-- The simulator (fake_ft_sensor, grinding.launch.py, gfe simulate/demo): GFE_SIM=1. -->
  <exec_depend condition="$GFE_SIM == 1">python3-mujoco-pip</exec_depend>
  <exec_depend condition="$GFE_SIM == 1">python3-scipy</exec_depend>
  <!-- The tools (gfe train/evaluate/replay/reproduce: bags, training, figures): GFE_TOOLS=1. -->
  <exec_depend condition="$GFE_TOOLS == 1">python3-pytorch-pip</exec_depend>
  <exec_depend condition="$GFE_TOOLS == 1">python3-rosbags-pip</exec_depend>
  <exec_depend condition="$GFE_TOOLS == 1">mcap-ros2-support</exec_depend>
  <exec_depend condition="$GFE_TOOLS == 1">python3-scipy</exec_depend>
  <exec_depend condition="$GFE_TOOLS == 1">python3-matplotlib</exec_depend>

  <!-- The tests use the simulator and the tools; librosa (a reference for the features) and
       pytest-rerunfailures have no rosdep key: pip install -r requirements-dev.txt. -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>pyflakes3</test_depend>
  <test_depend>python3-yaml</test_depend>
  <test_depend>python3-mujoco-pip</test_depend>
  <test_depend>python3-scipy</test_depend>
  <test_depend>python3-pytorch-pip</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>
  <test_depend>mcap-ros2-support</test_depend>
  <test_depend>python3-matplotlib</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
