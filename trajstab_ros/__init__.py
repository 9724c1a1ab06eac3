"""trajstab_ros: stabilisation of a robot's motion on implicitly defined paths (ROS 2 Jazzy)."""

__version__ = "0.1.0"

# Chooses, before any of them is imported, whether the compiled modules (mypyc) or their
# Python source run (core.build): the core's per-step modules and bag.recording.
from trajstab_ros import core as _core  # noqa: E402, F401
