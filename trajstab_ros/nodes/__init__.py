"""rclpy nodes: thin adapters between ROS parameters/messages and ``trajstab_ros.core``.

One Node class per module (plant, trajectory_manager, translational_controller,
attitude_controller; collector for tests/CLI/bench; recorder, player for bags). Shared
plumbing: ``conversions`` (messages <-> numpy/core), ``qos`` (the topic contract's
profiles), ``params`` (ROS parameters from the core schema), ``lockstep`` (pairing by
stamp), ``diagnostics`` (throttled /diagnostics), ``markers`` (reference paths for RViz),
``runner`` (the executables' main), ``graph`` (the four nodes in one process).
"""
