"""The reference paths as a visualization_msgs/MarkerArray (for RViz / Foxglove): one
LINE_STRIP per segment, its points traced by ``core.curves.sample_path``."""
from __future__ import annotations

from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from trajstab_ros.core.curves import Path, sample_path

# A colour per segment (RGBA), cycled.
_COLOURS = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
            (0.58, 0.4, 0.74)]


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
                         for x, y, z in sample_path(path)]
        array.markers.append(marker)
    return array
