"""A listener node that records the lockstep chain of one run, for tests, CLI and bench.

Subscribes plant/pose, plant/twist, trajectory/error, control/force, control/torque and
trajectory/segment (relative names: put it in the graph's namespace) and keeps every
message's stamp and values in arrival order. ``data()`` returns numpy arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
from rclpy.node import Node
from std_msgs.msg import String

from trajstab_ros.nodes import qos
from trajstab_ros.nodes.conversions import stamp_to_ns


@dataclass
class RunData:
    """What the collector saw, per topic in arrival order (world frame unless noted).

    ``*_stamps`` (int ns) align with the rows of the arrays of the same topic: position (m),
    quaternion (x, y, z, w), velocity (m/s), angular_velocity (rad/s, world), error
    (φ1, φ2, ṡ_des − ṡ), force (N, world), torque (N·m, body). ``segments``: names in the
    order trajectory/segment announced them."""

    pose_stamps: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    twist_stamps: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    error_stamps: np.ndarray
    error: np.ndarray
    force_stamps: np.ndarray
    force: np.ndarray
    torque_stamps: np.ndarray
    torque: np.ndarray
    segments: list[str] = field(default_factory=list)

    @property
    def t(self) -> np.ndarray:
        """Pose stamps in seconds."""
        return self.pose_stamps / 1e9


def _rows(rows: list[tuple[float, ...]], width: int) -> np.ndarray:
    return np.array(rows, dtype=float).reshape(-1, width)


class CollectorNode(Node):
    """Records the chain topics (see module docstring)."""

    def __init__(self, node_name: str = "collector", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._pose: list[tuple[float, ...]] = []
        self._twist: list[tuple[float, ...]] = []
        self._error: list[tuple[float, ...]] = []
        self._force: list[tuple[float, ...]] = []
        self._torque: list[tuple[float, ...]] = []
        self._stamps: dict[str, list[int]] = {
            name: [] for name in ("pose", "twist", "error", "force", "torque")}
        self.segments: list[str] = []
        sub = qos.CHAIN_SUBSCRIPTION
        self.create_subscription(PoseStamped, "plant/pose", self._on_pose, sub)
        self.create_subscription(TwistStamped, "plant/twist", self._on_twist, sub)
        self.create_subscription(Vector3Stamped, "trajectory/error", self._on_error, sub)
        self.create_subscription(WrenchStamped, "control/force", self._on_force, sub)
        self.create_subscription(WrenchStamped, "control/torque", self._on_torque, sub)
        self.create_subscription(String, "trajectory/segment", self._on_segment, qos.LATCHED)

    def count(self, topic: str) -> int:
        """Messages received on 'pose', 'twist', 'error', 'force' or 'torque'."""
        return len(self._stamps[topic])

    def _on_pose(self, msg: PoseStamped) -> None:
        self._stamps["pose"].append(stamp_to_ns(msg.header.stamp))
        p, q = msg.pose.position, msg.pose.orientation
        self._pose.append((p.x, p.y, p.z, q.x, q.y, q.z, q.w))

    def _on_twist(self, msg: TwistStamped) -> None:
        self._stamps["twist"].append(stamp_to_ns(msg.header.stamp))
        v, w = msg.twist.linear, msg.twist.angular
        self._twist.append((v.x, v.y, v.z, w.x, w.y, w.z))

    def _on_error(self, msg: Vector3Stamped) -> None:
        self._stamps["error"].append(stamp_to_ns(msg.header.stamp))
        self._error.append((msg.vector.x, msg.vector.y, msg.vector.z))

    def _on_force(self, msg: WrenchStamped) -> None:
        self._stamps["force"].append(stamp_to_ns(msg.header.stamp))
        f = msg.wrench.force
        self._force.append((f.x, f.y, f.z))

    def _on_torque(self, msg: WrenchStamped) -> None:
        self._stamps["torque"].append(stamp_to_ns(msg.header.stamp))
        m = msg.wrench.torque
        self._torque.append((m.x, m.y, m.z))

    def _on_segment(self, msg: String) -> None:
        self.segments.append(msg.data)

    def data(self) -> RunData:
        pose = _rows(self._pose, 7)
        twist = _rows(self._twist, 6)
        stamps = {name: np.array(values, dtype=np.int64) for name, values in self._stamps.items()}
        return RunData(
            pose_stamps=stamps["pose"], position=pose[:, :3], quaternion=pose[:, 3:],
            twist_stamps=stamps["twist"], velocity=twist[:, :3],
            angular_velocity=twist[:, 3:],
            error_stamps=stamps["error"], error=_rows(self._error, 3),
            force_stamps=stamps["force"], force=_rows(self._force, 3),
            torque_stamps=stamps["torque"], torque=_rows(self._torque, 3),
            segments=list(self.segments))
