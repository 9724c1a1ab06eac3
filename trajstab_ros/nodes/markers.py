"""The reference paths for RViz / Foxglove, traced by ``core.curves.sample_path``: every
segment as a visualization_msgs/MarkerArray (one LINE_STRIP each), and one segment as a
nav_msgs/Path (poses along it, each one's x axis on the tangent).

``TracedPaths`` traces each segment once and prebuilds its nav_msgs/Path, so that a segment
switch only restamps it: tracing Q2's curve and building its 612 poses takes ≈ 170 ms, which
the trajectory manager paid inside its first answer (t_0), i.e. inside the lockstep run
(≈ 40 µs a step of a 4,000-step benchmark run). ``traced`` shares each distinct path's trace
(≈ 80 ms) between the markers, the nav_msgs/Path and the runs of a sweep."""
from __future__ import annotations

from collections.abc import Sequence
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
    """``sample_path(path)`` (read-only), traced once per distinct path."""
    try:
        return _cached_trace(path)
    except TypeError:  # an unhashable path: traced every time
        return sample_path(path)


def path_markers(paths: list[tuple[str, Path]], frame_id: str, namespace: str = "paths",
                 line_width: float = 0.1) -> MarkerArray:
    """A MarkerArray with one LINE_STRIP per (segment name, path); ``ns`` = namespace,
    ``id`` = segment index, and a DELETEALL first so a re-publish replaces older markers."""
    return _markers([(name, traced(path)) for name, path in paths], frame_id, namespace,
                    line_width)


def _markers(traced: Sequence[tuple[str, np.ndarray]], frame_id: str, namespace: str = "paths",
             line_width: float = 0.1) -> MarkerArray:
    """``path_markers`` of (segment name, traced points (n, 3)) pairs."""
    array = MarkerArray()
    array.markers.append(Marker(action=Marker.DELETEALL, ns=namespace))
    for index, (name, points) in enumerate(traced):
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
        marker.points = [Point(x=x, y=y, z=z) for x, y, z in points.tolist()]
        array.markers.append(marker)
    return array


def path_message(path: Path, frame_id: str, stamp_ns: int = 0) -> PathMessage:
    """``path`` as a nav_msgs/Path in ``frame_id``: the traced points in order (a closed
    curve ends on its first point), each pose oriented along the direction of travel, every
    header stamped ``stamp_ns``."""
    return restamped(_path_message(traced(path)), frame_id, stamp_ns)


def _path_message(points: np.ndarray) -> PathMessage:
    """The nav_msgs/Path of traced ``points`` (n, 3), header not yet set (``restamped``)."""
    message = PathMessage()
    for (x, y, z), (qx, qy, qz, qw) in zip(points.tolist(),
                                              tangent_orientations(points).tolist(),
                                              strict=True):
        pose = PoseStamped()
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, z
        orientation = pose.pose.orientation
        orientation.x, orientation.y, orientation.z, orientation.w = qx, qy, qz, qw
        message.poses.append(pose)
    return message


def restamped(message: PathMessage, frame_id: str, stamp_ns: int) -> PathMessage:
    """``message`` with its header and every pose's header set to ``frame_id`` and
    ``stamp_ns`` (in place; returned for convenience)."""
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    message.header.frame_id = frame_id
    message.header.stamp = Time(sec=sec, nanosec=nanosec)
    for pose in message.poses:
        pose.header = message.header
    return message


class TracedPaths:
    """Segments' paths traced once (``traced``), with each one's nav_msgs/Path prebuilt:
    ``markers`` and ``path`` then cost no tracing (see the module docstring)."""

    def __init__(self, paths: Sequence[tuple[str, Path]]) -> None:
        self._points = [(name, traced(path)) for name, path in paths]
        self._messages = {name: _path_message(points) for name, points in self._points}

    def markers(self, frame_id: str) -> MarkerArray:
        """``path_markers`` of every segment."""
        return _markers(self._points, frame_id)

    def path(self, name: str, frame_id: str, stamp_ns: int) -> PathMessage:
        """``path_message`` of segment ``name`` (the prebuilt message, restamped)."""
        return restamped(self._messages[name], frame_id, stamp_ns)
