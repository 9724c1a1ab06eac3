"""QoS profiles of the topic contract (ARCHITECTURE.md, lockstep protocol).

Lockstep chain publishers keep only the latest sample but make it durable, so a late-joining
or restarted node receives the latest state/command exactly once; subscriptions keep all
samples, so nothing is dropped while a callback runs, even when a fast replay (a player at
a high rate, nothing pacing it) piles up hundreds of states at a busy subscriber (a depth
of 100 lost all but the last 100).
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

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
