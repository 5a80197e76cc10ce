<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- Installed by the `stsr` Python distribution (pip), not built by colcon: this file and the ament index marker make
     `ros2 run sim_node <exe>` and `ros2 pkg` find the package under the environment's prefix. -->
<package format="3">
  <name>sim_node</name>
  <version>0.1.0</version>
  <description>STSR skirmish simulator as a ROS 2 node: publishes per-robot observations, steps on their actions.</description>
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
