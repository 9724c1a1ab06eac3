"""rclpy nodes: thin adapters between ROS parameters/messages and ``trajstab_ros.core``.

One Node class per module: plant, trajectory_manager, translational_controller,
attitude_controller (the loop); recorder, player (bags); run_monitor (``trajstab run``'s
attitude target and progress); collector (what the tests read of a run). What only nodes
need: ``parameters`` (ROS parameters from ``core.schema``: descriptions, ranges, refusals),
``lockstep`` (pairing inputs by stamp, gating outputs), ``diagnostics`` (throttled
/diagnostics), ``markers`` (reference paths as a MarkerArray), ``runner`` (every
executable's main and its signal handling), ``graph`` (the four nodes in one process and the
one lockstep spin loop). Topics, QoS and the chain codec are ``trajstab_ros.contract``'s.
"""
