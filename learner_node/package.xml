<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>learner_node</name>
  <version>0.1.0</version>
  <description>dac_ros learner_node</description>
  <maintainer email="maintainers@dac-ros.dev">dac_ros maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>dac_ros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>dac_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
