"""trajectory/path (nav_msgs/Path of the active segment, latched) and the plant's optional
plant/odometry (nav_msgs/Odometry, twist in the body frame), in the graph and in the bags.

The paths are checked against the implicit functions (every pose on φ = 0 of its segment,
its x axis along the curve), the odometry against the state the plant publishes on
plant/pose and plant/twist, rotated into the body frame here with scipy (not the core).
"""
from __future__ import annotations

import os

import numpy as np
import pytest
from conftest import next_domain_id
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMessage
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from test_nodes_lockstep import scenario_parameters, start_graph

from trajstab_ros.contract import topics
from trajstab_ros.core.config import loop_config_from_parameters
from trajstab_ros.core.curves import sample_path, tangent_orientations
from trajstab_ros.core.paths import PlanarPath
from trajstab_ros.nodes.graph import run_lockstep
from trajstab_ros.nodes.markers import path_message

DT_NS = 1_000_000
LATCHED_READER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def residuals(path, points: np.ndarray) -> np.ndarray:
    """|φ| (planar) or |(φ1, φ2)| (space curve) at each point."""
    if isinstance(path, PlanarPath):
        return np.array([abs(path.phi.value(p[:2])) for p in points])
    return np.array([np.hypot(path.phi1.value(p), path.phi2.value(p)) for p in points])


def poses_of(message: PathMessage) -> tuple[np.ndarray, np.ndarray]:
    positions = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                          for p in message.poses])
    quaternions = np.array([[p.pose.orientation.x, p.pose.orientation.y,
                             p.pose.orientation.z, p.pose.orientation.w]
                            for p in message.poses])
    return positions, quaternions


# --------------------------------------------------------------------------- geometry

def test_tangent_orientations_turn_the_x_axis_onto_the_direction_of_travel() -> None:
    rng = np.random.default_rng(7)
    points = np.cumsum(rng.normal(size=(200, 3)), axis=0)
    points = np.vstack([points, points[-1] + [-1.0, 0.0, 0.0],  # exactly along −x
                        points[-1] + [-2.0, 0.0, 0.0]])
    quaternions = tangent_orientations(points)
    np.testing.assert_allclose(np.linalg.norm(quaternions, axis=1), 1.0, atol=1e-12)
    x_axes = Rotation.from_quat(quaternions).apply([1.0, 0.0, 0.0])
    steps = np.diff(points, axis=0)
    directions = steps / np.linalg.norm(steps, axis=1, keepdims=True)
    np.testing.assert_allclose(x_axes[:-1], directions, atol=1e-9)
    np.testing.assert_allclose(x_axes[-1], directions[-1], atol=1e-9)


@pytest.mark.parametrize("scenario", ["q1", "q2"])
def test_path_message_lies_on_each_segment_and_points_along_it(scenario: str) -> None:
    loop = loop_config_from_parameters(scenario_parameters(scenario, 0.01))
    for segment in loop.trajectory.segments:
        message = path_message(segment.path, "world", 1_500_000_000)
        assert message.header.frame_id == "world"
        assert (message.header.stamp.sec, message.header.stamp.nanosec) == (1, 500_000_000)
        positions, quaternions = poses_of(message)
        assert len(positions) > 20, segment.name
        assert all(p.header.frame_id == "world" for p in message.poses)
        assert residuals(segment.path, positions).max() < 1e-6, segment.name
        steps = np.diff(positions, axis=0)
        x_axes = Rotation.from_quat(quaternions[:-1]).apply([1.0, 0.0, 0.0])
        cosines = np.einsum("ij,ij->i", x_axes, steps) / np.linalg.norm(steps, axis=1)
        assert cosines.min() > 1 - 1e-9, segment.name
        np.testing.assert_array_equal(positions, sample_path(segment.path))


# --------------------------------------------------------------------------- in the graph

class Listener(Node):
    """Every trajectory/path and plant/odometry message, deserialized."""

    def __init__(self, context, paths_profile: QoSProfile = KEEP_ALL) -> None:
        super().__init__("path_odometry_listener", context=context)
        self.paths: list[PathMessage] = []
        self.odometry: list[Odometry] = []
        self.create_subscription(PathMessage, topics.PATH.name, self.paths.append,
                                 paths_profile)
        self.create_subscription(Odometry, topics.ODOMETRY.name, self.odometry.append,
                                 QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                                            reliability=ReliabilityPolicy.RELIABLE))


def test_the_active_segment_path_is_published_at_each_switch_and_latched(spinner) -> None:
    parameters = scenario_parameters("q1_fast", 1.2, trajectory_manager={
        "phi1.duration": 0.5, "phi2.duration": 0.5})
    listener = spinner.add(Listener(spinner.context))
    graph = start_graph(spinner, parameters)
    assert spinner.spin_until(lambda: graph.trajectory_manager.count_subscribers(
        topics.PATH.name) >= 1 and listener.count_publishers(topics.PATH.name) >= 1)
    run_lockstep(graph, spinner.executor, timeout=120.0)
    assert spinner.spin_until(lambda: len(listener.paths) >= 3)
    segments = loop_config_from_parameters(parameters).trajectory.segments
    assert len(listener.paths) == 3
    for message, segment, switch_ns in zip(listener.paths, segments,
                                           (0, 500 * DT_NS, 1000 * DT_NS), strict=True):
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        assert stamp == switch_ns, segment.name
        assert message.header.frame_id == "world"
        positions, _ = poses_of(message)
        assert residuals(segment.path, positions).max() < 1e-6, segment.name
        # ... and it is not any other segment's path.
        for other in segments:
            if other is not segment:
                assert residuals(other.path, positions).max() > 1e-3, (segment.name, other)

    # Latched: a viewer that starts after the run gets the active (last) segment's path.
    late = spinner.add(Listener(spinner.context, LATCHED_READER))
    assert spinner.spin_until(lambda: len(late.paths) == 1)
    assert poses_of(late.paths[0])[0].tolist() == poses_of(listener.paths[-1])[0].tolist()
    # Off by default: the plant created no plant/odometry publisher.
    assert graph.plant.count_publishers(topics.ODOMETRY.name) == 0
    assert listener.odometry == []


def test_odometry_is_the_published_state_with_the_twist_in_the_body_frame(spinner) -> None:
    parameters = scenario_parameters("q2", 0.3, plant={"publish_odometry": True,
                                                       "initial_rotvec": [0.3, -0.5, 0.9],
                                                       "initial_velocity": [1.0, -2.0, 0.5]})
    listener = spinner.add(Listener(spinner.context))
    graph = start_graph(spinner, parameters)
    assert spinner.spin_until(lambda: listener.count_publishers(topics.ODOMETRY.name) == 1)
    run = run_lockstep(graph, spinner.executor, timeout=120.0)
    samples = run.steps + 1
    assert spinner.spin_until(lambda: len(listener.odometry) >= samples)
    data = run.data
    odometry = listener.odometry
    assert len(odometry) == samples
    stamps = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                       for m in odometry])
    np.testing.assert_array_equal(stamps, data.pose_stamps)
    assert {m.header.frame_id for m in odometry} == {"world"}
    assert {m.child_frame_id for m in odometry} == {"base_link"}
    position = np.array([[m.pose.pose.position.x, m.pose.pose.position.y,
                          m.pose.pose.position.z] for m in odometry])
    quaternion = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                            m.pose.pose.orientation.z, m.pose.pose.orientation.w]
                           for m in odometry])
    linear = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y,
                        m.twist.twist.linear.z] for m in odometry])
    angular = np.array([[m.twist.twist.angular.x, m.twist.twist.angular.y,
                         m.twist.twist.angular.z] for m in odometry])
    np.testing.assert_array_equal(position, data.position)
    np.testing.assert_array_equal(quaternion, data.quaternion)
    to_body = Rotation.from_quat(data.quaternion).inv()
    np.testing.assert_allclose(linear, to_body.apply(data.velocity), rtol=0, atol=1e-12)
    np.testing.assert_allclose(angular, to_body.apply(data.angular_velocity), rtol=0,
                               atol=1e-12)
    # The body turns and moves: a world-frame twist would not pass the checks above.
    assert np.abs(linear - data.velocity).max() > 0.1
    assert np.abs(angular - data.angular_velocity).max() > 1e-3


# --------------------------------------------------------------------------- in the bags

def test_the_recorder_records_the_path_latched_and_the_odometry_when_enabled(
        tmp_path) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from trajstab_ros.app import cli

    saved = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = str(next_domain_id())
    try:
        code = cli.main(["run", "q2", "--duration", "0.05", "--out", str(tmp_path / "run"),
                         "-p", "plant.publish_odometry:=true"])
    finally:
        if saved is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = saved
    assert code == 0
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(tmp_path / "run" / "bag") as reader:
        connections = {c.topic: c for c in reader.connections}
        path = connections[topics.PATH.resolved()]
        odometry = connections[topics.ODOMETRY.resolved()]
        assert path.msgtype == "nav_msgs/msg/Path" and path.msgcount == 1
        assert path.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        assert odometry.msgtype == "nav_msgs/msg/Odometry" and odometry.msgcount == 51
        poses = {}
        odometry_positions = {}
        for connection, _, raw in reader.messages():
            message = typestore.deserialize_cdr(raw, connection.msgtype)
            if connection.topic == topics.PLANT_POSE.resolved():
                poses[message.header.stamp.nanosec] = message.pose.position.x
            elif connection.topic == topics.ODOMETRY.resolved():
                odometry_positions[message.header.stamp.nanosec] = message.pose.pose.position.x
    assert odometry_positions == poses and len(poses) == 51
