"""QoS profiles of the topic contract, by role (``contract.topics``): what each topic's
publisher offers and what its subscriptions request.

Lockstep chain publishers keep only the latest sample but make it durable, so a late-joining
or restarted node receives the latest state/command exactly once; subscriptions keep all
samples, so nothing is dropped while a callback runs, even when a fast replay (a player at
a high rate, nothing pacing it) piles up hundreds of states at a busy subscriber (a depth
of 100 lost all but the last 100).
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from trajstab_ros.bag import OfferedQos
from trajstab_ros.contract.topics import Topic

#: Publishers of plant/pose, plant/twist, trajectory/*_setpoint, trajectory/error,
#: control/force, control/torque, attitude/setpoint.
CHAIN_PUBLISHER = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Subscriptions to the lockstep chain topics: never drop a sample (keep all; the depth is
#: ignored with KEEP_ALL).
CHAIN_SUBSCRIPTION = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: trajectory/segment and trajectory/markers ("latched").
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: /clock.
CLOCK = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: /diagnostics (the ROS convention: volatile, a short queue).
DIAGNOSTICS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


#: What a topic's publisher offers, by role.
PUBLISHER: dict[str, QoSProfile] = {
    "chain": CHAIN_PUBLISHER, "latched": LATCHED, "clock": CLOCK, "diagnostics": DIAGNOSTICS}

#: What a subscription to a topic requests, by role.
SUBSCRIPTION: dict[str, QoSProfile] = {
    "chain": CHAIN_SUBSCRIPTION, "latched": LATCHED, "clock": CLOCK,
    "diagnostics": DIAGNOSTICS}


def from_endpoint(profile: QoSProfile) -> OfferedQos:
    """An rclpy QoSProfile (as offered by a publisher) in the bag's representation."""
    return OfferedQos(
        history=profile.history.name.lower(),
        depth=int(profile.depth),
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        deadline_ns=int(profile.deadline.nanoseconds),
        lifespan_ns=int(profile.lifespan.nanoseconds),
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration_ns=int(profile.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def offered(topic: Topic) -> OfferedQos:
    """What ``topic``'s publisher offers, as a bag stores it (metadata.yaml, MCAP)."""
    return from_endpoint(PUBLISHER[topic.role])
