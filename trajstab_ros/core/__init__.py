"""ROS-free mathematics of the package: paths, laws, plant, schedule, reference loops.

Nothing in this package imports rclpy; the nodes and the reference loop call the same code.
"""
