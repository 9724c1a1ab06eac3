"""A listener node that records the lockstep chain of one run, for tests, CLI and bench.

Subscribes plant/pose, plant/twist, trajectory/error, control/force, control/torque and
trajectory/segment (relative names: put it in the graph's namespace) and keeps every
message's stamp and values in arrival order, each stamp once: a state the plant sent again
for a late joiner is counted in ``duplicates``, not kept. ``data()`` returns numpy arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
from rclpy.node import Node
from std_msgs.msg import String

from trajstab_ros import cdr
from trajstab_ros.nodes import qos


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
        self.duplicates = 0
        sub = qos.CHAIN_SUBSCRIPTION
        # Raw CDR bytes, as the nodes themselves (trajstab_ros.cdr decodes the values).
        self.create_subscription(PoseStamped, "plant/pose", self._on_pose, sub, raw=True)
        self.create_subscription(TwistStamped, "plant/twist", self._on_twist, sub, raw=True)
        self.create_subscription(Vector3Stamped, "trajectory/error", self._on_error, sub,
                                 raw=True)
        self.create_subscription(WrenchStamped, "control/force", self._on_force, sub,
                                 raw=True)
        self.create_subscription(WrenchStamped, "control/torque", self._on_torque, sub,
                                 raw=True)
        self.create_subscription(String, "trajectory/segment", self._on_segment, qos.LATCHED)

    def count(self, topic: str) -> int:
        """Messages received on 'pose', 'twist', 'error', 'force' or 'torque'."""
        return len(self._stamps[topic])

    def _keep(self, topic: str, rows: list, data: bytes, doubles: int,
              wanted: slice = slice(None)) -> None:
        msg = cdr.decode_stamped(data, doubles)
        stamps = self._stamps[topic]
        if stamps and stamps[-1] == msg.stamp_ns:
            self.duplicates += 1
            return
        stamps.append(msg.stamp_ns)
        rows.append(msg.values[wanted])

    def _on_pose(self, data: bytes) -> None:
        self._keep("pose", self._pose, data, cdr.POSE_STAMPED)  # position, quaternion

    def _on_twist(self, data: bytes) -> None:
        self._keep("twist", self._twist, data, cdr.TWIST_STAMPED)  # linear, angular

    def _on_error(self, data: bytes) -> None:
        self._keep("error", self._error, data, cdr.VECTOR3_STAMPED)

    def _on_force(self, data: bytes) -> None:
        self._keep("force", self._force, data, cdr.WRENCH_STAMPED, slice(0, 3))

    def _on_torque(self, data: bytes) -> None:
        self._keep("torque", self._torque, data, cdr.WRENCH_STAMPED, slice(3, 6))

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
