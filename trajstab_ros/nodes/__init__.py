"""rclpy nodes: thin adapters between ROS parameters/messages and ``trajstab_ros.core``.

One Node class per module; shared plumbing lives in ``conversions``, ``qos``, ``params``,
``lockstep`` and ``diagnostics``; ``graph`` runs the four nodes in one process.
"""
