"""The reference paths for RViz / Foxglove, traced by ``core.curves.sample_path``: every
segment as a visualization_msgs/MarkerArray (one LINE_STRIP each), and one segment as a
nav_msgs/Path (poses along it, each one's x axis on the tangent)."""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path as PathMessage
from visualization_msgs.msg import Marker, MarkerArray

from trajstab_ros.contract.codec import NS_PER_S
from trajstab_ros.core.curves import Path, sample_path, tangent_orientations

# A colour per segment (RGBA), cycled.
_COLOURS = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
            (0.58, 0.4, 0.74)]


@lru_cache(maxsize=64)
def _cached_trace(path: Path) -> np.ndarray:
    points = sample_path(path)
    points.setflags(write=False)  # shared by every caller
    return points


def traced(path: Path) -> np.ndarray:
    """``sample_path(path)`` (read-only), traced once per distinct path: the markers and the
    nav_msgs/Path of a segment, and the runs of a sweep, share it (a trace costs ~80 ms)."""
    try:
        return _cached_trace(path)
    except TypeError:  # an unhashable path: traced every time
        return sample_path(path)


def path_markers(paths: list[tuple[str, Path]], frame_id: str, namespace: str = "paths",
                 line_width: float = 0.1) -> MarkerArray:
    """A MarkerArray with one LINE_STRIP per (segment name, path); ``ns`` = namespace,
    ``id`` = segment index, and a DELETEALL first so a re-publish replaces older markers."""
    array = MarkerArray()
    array.markers.append(Marker(action=Marker.DELETEALL, ns=namespace))
    for index, (name, path) in enumerate(paths):
        marker = Marker()
        marker.header.frame_id = frame_id
        marker.ns = namespace
        marker.id = index
        marker.type = Marker.LINE_STRIP
        marker.action = Marker.ADD
        marker.pose.orientation.w = 1.0
        marker.scale.x = line_width
        red, green, blue = _COLOURS[index % len(_COLOURS)]
        marker.color.r, marker.color.g, marker.color.b, marker.color.a = red, green, blue, 1.0
        marker.text = name
        marker.points = [Point(x=float(x), y=float(y), z=float(z))
                         for x, y, z in traced(path)]
        array.markers.append(marker)
    return array


def path_message(path: Path, frame_id: str, stamp_ns: int = 0) -> PathMessage:
    """``path`` as a nav_msgs/Path in ``frame_id``: the traced points in order (a closed
    curve ends on its first point), each pose oriented along the direction of travel, every
    header stamped ``stamp_ns``."""
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    message = PathMessage()
    message.header.frame_id = frame_id
    message.header.stamp = Time(sec=sec, nanosec=nanosec)
    points = traced(path)
    for (x, y, z), (qx, qy, qz, qw) in zip(points, tangent_orientations(points),
                                              strict=True):
        pose = PoseStamped()
        pose.header = message.header
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
            float(x), float(y), float(z))
        orientation = pose.pose.orientation
        orientation.x, orientation.y, orientation.z, orientation.w = (
            float(qx), float(qy), float(qz), float(qw))
        message.poses.append(pose)
    return message
