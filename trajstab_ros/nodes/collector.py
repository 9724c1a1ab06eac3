"""A listener node that records the lockstep chain of one run, for the tests.

Subscribes plant/pose, plant/twist, trajectory/error, control/force, control/torque and
trajectory/segment (relative names: put it in the graph's namespace) and keeps every
message's stamp and values in arrival order, each stamp once: a state the plant sent again
for a late joiner is counted in ``duplicates``, not kept. ``data()`` returns numpy arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np
from rclpy.node import Node
from std_msgs.msg import String

from trajstab_ros.contract import codec, ports, topics
from trajstab_ros.contract.topics import Topic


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


#: What the collector keeps of each chain topic: RunData's field prefix and the values.
_KEPT: dict[Topic, tuple[str, slice]] = {
    topics.PLANT_POSE: ("pose", slice(0, 7)),  # position, quaternion
    topics.PLANT_TWIST: ("twist", slice(0, 6)),  # linear, angular
    topics.PATH_ERROR: ("error", slice(0, 3)),
    topics.FORCE: ("force", slice(0, 3)),
    topics.TORQUE: ("torque", slice(3, 6)),
}


class CollectorNode(Node):
    """Records the chain topics (see module docstring)."""

    def __init__(self, node_name: str = "collector", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._rows: dict[Topic, list[tuple[float, ...]]] = {topic: [] for topic in _KEPT}
        self._stamps: dict[Topic, list[int]] = {topic: [] for topic in _KEPT}
        self.segments: list[str] = []
        self.duplicates = 0  # re-sent states (the plant's late-joiner re-send), dropped
        # Raw CDR bytes, as the nodes themselves (contract.codec decodes the values).
        self.subscriptions_by_topic = {
            topic: ports.subscription(self, topic, partial(self._keep, topic))
            for topic in _KEPT}
        ports.subscription(self, topics.SEGMENT, self._on_segment)

    def count(self, topic: Topic) -> int:
        """Messages received on a chain ``topic``."""
        return len(self._stamps[topic])

    def _keep(self, topic: Topic, data: bytes) -> None:
        msg = codec.decode(topic, data)
        stamps = self._stamps[topic]
        if stamps and stamps[-1] == msg.stamp_ns:
            self.duplicates += 1
            return
        stamps.append(msg.stamp_ns)
        self._rows[topic].append(msg.values[_KEPT[topic][1]])

    def _on_segment(self, msg: String) -> None:
        self.segments.append(msg.data)

    def data(self) -> RunData:
        rows = {name: _rows(self._rows[topic], kept.stop - kept.start)
                for topic, (name, kept) in _KEPT.items()}
        stamps = {name: np.array(self._stamps[topic], dtype=np.int64)
                  for topic, (name, _) in _KEPT.items()}
        pose, twist = rows["pose"], rows["twist"]
        return RunData(
            pose_stamps=stamps["pose"], position=pose[:, :3], quaternion=pose[:, 3:],
            twist_stamps=stamps["twist"], velocity=twist[:, :3],
            angular_velocity=twist[:, 3:],
            error_stamps=stamps["error"], error=rows["error"],
            force_stamps=stamps["force"], force=rows["force"],
            torque_stamps=stamps["torque"], torque=rows["torque"],
            segments=list(self.segments))
