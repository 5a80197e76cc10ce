"""The ROS 2 face of the simulator: the only part of ``sim_node`` that imports rclpy."""
