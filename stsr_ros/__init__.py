"""STSR robot-side runtime: ONNX type policies, the agent/recorder nodes, the team launcher and the bag schema.

Importing ``stsr_ros`` needs neither ROS nor torch. Modules that run nodes import rclpy through
``stsr_ros._rclpy``, which fails with the install command when rclpy or stsr_msgs is missing.
"""
