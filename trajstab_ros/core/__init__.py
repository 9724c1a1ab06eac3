"""ROS-free mathematics of the package: paths, laws, plant, schedule, reference loops.

Nothing in this package imports rclpy; the nodes and the reference loop call the same code.
The per-step modules may run compiled (mypyc, from the same source): ``core.build`` chooses
before any of them is imported.
"""
from trajstab_ros.core import build as _build

_build.select()
