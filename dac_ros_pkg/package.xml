<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dac_ros</name>
  <version>0.1.0</version>
  <description>Demonstration Actor Critic (DAC) and its baselines: the ROS-free library (algorithms, training core, sim loop, bags, Rerun), the ROS side (topics, launcher, bag tools) (launch with dac-launch: launch_ros is not among the PyPI wheels the project installs from).</description>
  <maintainer email="maintainers@dac-ros.dev">dac_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>dac_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- torch, mujoco, gymnasium, mcap, mcap-ros2-support, rerun-sdk, safetensors: pip (requirements.txt) -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
