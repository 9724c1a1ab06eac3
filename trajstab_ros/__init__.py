"""trajstab_ros: stabilisation of a robot's motion on implicitly defined paths (ROS 2 Jazzy)."""

__version__ = "0.1.0"
