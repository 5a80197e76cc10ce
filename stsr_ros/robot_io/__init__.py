"""Robots that speak standard ROS: observation providers, command adapters and /diagnostics for the agent node.

- ``skirmish``: the skirmish observation from the units' states, by the simulator's own rules (numpy only);
- ``provider``: the plug-in point (:class:`~stsr_ros.robot_io.provider.ObservationProvider`) and the reference
  provider that reads nav_msgs/Odometry, sensor_msgs/BatteryState and sensor_msgs/JointState;
- ``commands``: the chosen action as geometry_msgs/Twist on ``cmd_vel`` and geometry_msgs/PoseStamped on
  ``target_pose``;
- ``diagnostics``: the agent's counters as diagnostic_msgs/DiagnosticArray on ``/diagnostics``.

docs/DEPLOYMENT.md "On your robots" says what to wire.
"""
