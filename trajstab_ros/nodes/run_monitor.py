"""The helper node of ``trajstab run``: announces the attitude target, watches the path error.

It publishes the scenario's attitude target once on ``attitude/setpoint`` (stamp 0, frame
``world``, latched: the attitude controller and a recorder may match it after it was sent) so
that a bag describes what the attitude controller aimed at, and keeps the latest
``trajectory/error`` (raw bytes, decoded only when asked) for the progress line.
"""
from __future__ import annotations

import math

import numpy as np
from rclpy.node import Node

from trajstab_ros.contract import codec, ports, topics


class RunMonitorNode(Node):
    """Publishes ``target_quaternion`` (None: nothing) once; ``path_error`` = ‖(φ1, φ2)‖ of
    the latest trajectory/error, or None before the first."""

    def __init__(self, target_quaternion: np.ndarray | None, node_name: str = "trajstab_run",
                 frame_id: str = "world", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._latest: bytes | None = None
        self._setpoint_pub = None
        if target_quaternion is not None:
            self._setpoint_pub = ports.publisher(self, topics.ATTITUDE_SETPOINT)
            self._setpoint_pub.publish(
                codec.attitude_setpoint_to_cdr(target_quaternion, 0, frame_id))
        ports.subscription(self, topics.PATH_ERROR, self._on_error)

    def _on_error(self, data: bytes) -> None:
        self._latest = data

    @property
    def path_error(self) -> float | None:
        if self._latest is None:
            return None
        phi1, phi2, _ = codec.decode(topics.PATH_ERROR, self._latest).values
        return math.hypot(phi1, phi2)
