"""QoS profiles of the topic contract, by role (``contract.topics``): what each topic's
publisher offers and what its subscriptions request.

Two promises decide them:

- Interoperable inputs: every topic a node subscribes accepts a publisher with ROS's default
  QoS (reliable, volatile, keep_last 10: ``ros2 topic pub``, a user's rclpy/rclcpp node, a
  bag player), so no subscription asks for transient-local durability.
- Nothing lost across processes: the lockstep chain writers keep every sample until each
  matched reliable reader has acknowledged it (keep_all). A reader that falls 5000 samples
  behind (Fast DDS's default ``max_samples``) makes ``publish`` block for up to
  ``max_blocking_time`` (100 ms) and then fail; the nodes keep such a sample and send it
  again (``nodes.lockstep.Outbox``), so a lagging reader slows the run down instead of
  losing samples.

What a late joiner needs: the plant re-sends the state it waits on when a new subscription
matches plant/pose or plant/twist and every 0.5 s, a node that answered that state re-sends
its answer (readers drop a stamp they already have), trajectory/segment,
trajectory/markers and trajectory/path are latched, and attitude/setpoint is read both volatile and
transient-local, so a latched target reaches an attitude controller started after it.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from trajstab_ros.bag import OfferedQos
from trajstab_ros.contract.topics import Topic

#: Publishers of plant/pose, plant/twist, trajectory/velocity_setpoint,
#: trajectory/accel_setpoint, trajectory/error, control/force, control/torque.
#: keep_all: a sample stays in the writer until every reliable reader has it, so a reader in
#: another process that lags (a recorder on a busy machine) loses nothing (a depth-1 writer
#: replaced t_k with t_{k+1} before such a reader had it). Volatile: matches every
#: subscription, and a late joiner is not handed thousands of old samples; it gets the
#: current state from the plant's re-send instead. (The depth is ignored with keep_all.)
CHAIN_PUBLISHER = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: Subscriptions to the chain topics (every lockstep input of every node, the collector).
#: Volatile: a default-QoS publisher matches. Reliable: lockstep needs every sample (a lost
#: command costs a held step after command_timeout), so a best-effort publisher is refused
#: with an incompatible-QoS event rather than silently stalling the loop. keep_all: nothing
#: is dropped while a callback runs, even when a fast replay piles up hundreds of states at a
#: busy subscriber (a depth of 100 lost all but the last 100).
CHAIN_SUBSCRIPTION = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: attitude/setpoint, the live half: any reliable publisher (default QoS included). keep_all
#: so a burst of targets is not cut short; the newest stamp wins.
SETPOINT_SUBSCRIPTION = CHAIN_SUBSCRIPTION

#: attitude/setpoint, the latched half: matches only transient-local publishers and hands a
#: (re)started attitude controller their latest target. A sample that arrives on both halves
#: is applied twice, which is idempotent.
SETPOINT_LATCHED_SUBSCRIPTION = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: trajectory/segment, trajectory/markers, trajectory/path and an announced attitude target
#: ("latched"): rare
#: messages a late subscriber (RViz, a recorder, a restarted attitude controller) needs the
#: latest of; transient-local publishers match volatile subscriptions too.
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: /clock, published with every state: keep_all like the chain, so a recorder logging in
#: simulated time has every tick. rclpy's own /clock subscription (use_sim_time) is best
#: effort keep_last 1 and never holds the writer back.
CLOCK = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: /diagnostics (the ROS convention: volatile, a short queue). Reports are throttled, so ten
#: never overflow, and a diagnostics reader must never slow the control loop down.
DIAGNOSTICS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


#: What a topic's publisher offers, by role.
PUBLISHER: dict[str, QoSProfile] = {
    "chain": CHAIN_PUBLISHER, "setpoint": LATCHED, "latched": LATCHED, "clock": CLOCK,
    "diagnostics": DIAGNOSTICS}

#: What a subscription to a topic requests, by role (a setpoint reader also subscribes
#: ``SETPOINT_LATCHED_SUBSCRIPTION``).
SUBSCRIPTION: dict[str, QoSProfile] = {
    "chain": CHAIN_SUBSCRIPTION, "setpoint": SETPOINT_SUBSCRIPTION, "latched": LATCHED,
    "clock": CLOCK, "diagnostics": DIAGNOSTICS}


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
