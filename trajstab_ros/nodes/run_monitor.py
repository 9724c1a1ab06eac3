"""The helper node of ``trajstab run``: announces the attitude target, watches the path error.

It publishes the scenario's attitude target once on ``attitude/setpoint`` (QuaternionStamped,
stamp 0, frame ``world``, latched: the attitude controller and a recorder may match it after
it was sent) so that a bag describes what
the attitude controller aimed at, and keeps the latest ``trajectory/error`` (raw bytes,
decoded only when asked) for the progress line.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from trajstab_ros.nodes import qos
from trajstab_ros.nodes.conversions import array_to_quaternion, ns_to_stamp


def attitude_setpoint_msg(quaternion: np.ndarray, t_ns: int = 0,
                          frame_id: str = "world") -> QuaternionStamped:
    """attitude/setpoint for a target quaternion (x, y, z, w, body→world)."""
    msg = QuaternionStamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    array_to_quaternion(quaternion, msg.quaternion)
    return msg


class RunMonitorNode(Node):
    """Publishes ``target_quaternion`` (None: nothing) once; ``path_error`` = ‖(φ1, φ2)‖ of
    the latest trajectory/error, or None before the first. Every ``tick_period`` wall
    seconds (steady clock) it calls ``on_tick`` (set it to a callable; None = nothing)."""

    def __init__(self, target_quaternion: np.ndarray | None, node_name: str = "trajstab_run",
                 frame_id: str = "world", tick_period: float = 0.25, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._latest: bytes | None = None
        self.on_tick: Callable[[], None] | None = None
        self._setpoint_pub = None
        if target_quaternion is not None:
            self._setpoint_pub = self.create_publisher(
                QuaternionStamped, "attitude/setpoint", qos.LATCHED)
            self._setpoint_pub.publish(attitude_setpoint_msg(target_quaternion, 0, frame_id))
        self.create_subscription(Vector3Stamped, "trajectory/error", self._on_error,
                                 qos.CHAIN_SUBSCRIPTION, raw=True)
        # Created here, not later: an executor picks up a node's entities when it is added.
        self.create_timer(tick_period, self._on_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_tick(self) -> None:
        if self.on_tick is not None:
            self.on_tick()

    def _on_error(self, data: bytes) -> None:
        self._latest = data

    @property
    def path_error(self) -> float | None:
        if self._latest is None:
            return None
        vector = deserialize_message(self._latest, Vector3Stamped).vector
        return math.hypot(vector.x, vector.y)
