<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- Installed by the `stsr` Python distribution (pip), not built by colcon: this file and the ament index marker make
     `ros2 run stsr_ros <exe>` and `ros2 pkg` find the package under the environment's prefix. -->
<package format="3">
  <name>stsr_ros</name>
  <version>0.1.0</version>
  <description>STSR robot-side runtime: agent node (ONNX policies), team launcher, bag recorder.</description>
  <maintainer email="stsr@example.org">STSR maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>stsr_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
