"""The topic contract: every topic of the graph, declared once (ROS-free).

Nodes declare their publishers and subscriptions from these handles (``contract.ports``),
the recorder records ``TOPICS``, the codec decodes by ``Topic.type``; no other module spells
a topic name. Names are relative where a namespace should move them (``-r __ns:=/robot1``
moves the whole graph) and absolute for ROS's global topics.

Every chain message carries the header stamp of the state it answers (integer ns, t_k =
k·dt_ns); frames: ``world`` unless noted, quaternions body→world, angular velocity on
topics in ``world``.
"""
from __future__ import annotations

from dataclasses import dataclass

#: QoS roles (the profiles are in ``contract.qos``).
CHAIN = "chain"  # the lockstep chain: every sample matters
SETPOINT = "setpoint"  # a target announced now and then: live, and the latest to late joiners
LATCHED = "latched"  # the latest sample matters, also to late joiners
CLOCK = "clock"
DIAGNOSTICS = "diagnostics"


@dataclass(frozen=True, eq=False)  # each topic is one object: identity is equality (fast keys)
class Topic:
    """One topic: ``name`` (relative or absolute), ``type`` (``pkg/msg/Type``), the node
    that publishes it (``publisher``; "anyone" for an input of the user's), its QoS ``role``
    and what it carries."""

    name: str
    type: str
    publisher: str
    role: str
    meaning: str

    def resolved(self, namespace: str = "/") -> str:
        """The absolute name in ``namespace`` (an absolute name stays as it is)."""
        if self.name.startswith("/"):
            return self.name
        return f"{namespace.rstrip('/')}/{self.name}"


PLANT_POSE = Topic(
    "plant/pose", "geometry_msgs/msg/PoseStamped", "plant", CHAIN,
    "position (m) and orientation (body→world) in frame world")
PLANT_TWIST = Topic(
    "plant/twist", "geometry_msgs/msg/TwistStamped", "plant", CHAIN,
    "linear (m/s) and angular (rad/s) velocity, both expressed in world")
VELOCITY_SETPOINT = Topic(
    "trajectory/velocity_setpoint", "geometry_msgs/msg/TwistStamped", "trajectory_manager",
    CHAIN, "v_d (m/s, world) in twist.linear")
ACCEL_SETPOINT = Topic(
    "trajectory/accel_setpoint", "geometry_msgs/msg/AccelStamped", "trajectory_manager",
    CHAIN, "feed-forward acceleration (m/s², world) in accel.linear")
PATH_ERROR = Topic(
    "trajectory/error", "geometry_msgs/msg/Vector3Stamped", "trajectory_manager", CHAIN,
    "x = φ1 (φ on planar segments), y = φ2 (0 on planar), z = ṡ_des − ṡ (m/s)")
SEGMENT = Topic(
    "trajectory/segment", "std_msgs/msg/String", "trajectory_manager", LATCHED,
    "name of the active segment")
MARKERS = Topic(
    "trajectory/markers", "visualization_msgs/msg/MarkerArray", "trajectory_manager",
    LATCHED, "the reference paths, for RViz / Foxglove")
PATH = Topic(
    "trajectory/path", "nav_msgs/msg/Path", "trajectory_manager", LATCHED,
    "the active segment's reference path (poses along it, x axis on the tangent; frame "
    "world), re-published on each switch, for RViz's and Foxglove's path displays")
ATTITUDE_SETPOINT = Topic(
    "attitude/setpoint", "geometry_msgs/msg/QuaternionStamped", "anyone", SETPOINT,
    "desired attitude (body→world); the attitude controller's parameter is the default")
FORCE = Topic(
    "control/force", "geometry_msgs/msg/WrenchStamped", "translational_controller", CHAIN,
    "force (N, world) in wrench.force")
TORQUE = Topic(
    "control/torque", "geometry_msgs/msg/WrenchStamped", "attitude_controller", CHAIN,
    "torque (N·m, body) in wrench.torque")
ODOMETRY = Topic(
    "plant/odometry", "nav_msgs/msg/Odometry", "plant", CHAIN,
    "only with the plant's publish_odometry: pose in world, twist in the body frame "
    "(child_frame_id base_link, the ROS convention), stamped t_k")
CLOCK_TOPIC = Topic(
    "/clock", "rosgraph_msgs/msg/Clock", "plant", CLOCK, "simulated time")
DIAGNOSTICS_TOPIC = Topic(
    "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "every node", DIAGNOSTICS,
    "faults, timeouts, singular geometry, rejected input")

#: Every topic of the contract, in the order of the table above.
TOPICS: tuple[Topic, ...] = (
    PLANT_POSE, PLANT_TWIST, VELOCITY_SETPOINT, ACCEL_SETPOINT, PATH_ERROR, SEGMENT,
    MARKERS, PATH, ATTITUDE_SETPOINT, FORCE, TORQUE, ODOMETRY, CLOCK_TOPIC, DIAGNOSTICS_TOPIC)

#: The topics that carry one message per lockstep step (and answer its stamp).
STEP_TOPICS: tuple[Topic, ...] = (
    PLANT_POSE, PLANT_TWIST, VELOCITY_SETPOINT, ACCEL_SETPOINT, PATH_ERROR, FORCE, TORQUE)

BY_NAME: dict[str, Topic] = {topic.name: topic for topic in TOPICS}
