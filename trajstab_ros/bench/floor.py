"""The middleware floor: the lockstep graph with nothing computed.

Bare nodes with the real nodes' topics, types, QoS and fan-out (all from the contract:
``contract.topics`` and ``contract.ports``) answer every state stamp with prebuilt messages,
inputs joined by stamp as the real nodes pair them. What they cost is the middleware alone.

Two wires: typed (``raw=False``, informational: rclpy builds a Python message per delivery
and converts each published one, the cost of a typed node design) and raw (the denominator
of ``inprocess_over_raw_floor``: CDR bytes in and out, as the real nodes exchange them, with
none of the package's codec in the per-message path: each topic's bytes are serialized once
by rclpy, only their 8 stamp bytes are written per message, and only the stamp bytes of
what arrives are read).
"""
from __future__ import annotations

import struct
import time
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rclpy.task import Future

from trajstab_ros.contract import codec, ports, topics
from trajstab_ros.contract.topics import Topic
from trajstab_ros.nodes.lockstep import OutputGate

FRAME = "world"
START_SETTLE = 0.05  # s wall, as nodes.lockstep.OutputGate's settle
NS_PER_S = 1_000_000_000
#: The header stamp (int32 sec, uint32 nanosec) of a little-endian CDR message: right after
#: its 4-byte encapsulation (rosgraph_msgs/Clock's ``clock`` sits there too).
_STAMP = struct.Struct("<iI")
_STAMP_AT = 4


class _Wire:
    """How the floor's messages travel. A stamp is a builtin_interfaces/Time (typed) or the
    stamp in integer ns (raw); ``key`` makes either a dict key."""

    def __init__(self, raw: bool) -> None:
        self.raw = raw

    def stamp_of(self, message: Any) -> Any:
        if self.raw:
            sec, nanosec = _STAMP.unpack_from(message, _STAMP_AT)
            return sec * NS_PER_S + nanosec
        return message.header.stamp

    def stamp(self, t_ns: int) -> Any:
        if self.raw:
            return t_ns
        sec, nanosec = divmod(t_ns, NS_PER_S)
        return Time(sec=sec, nanosec=nanosec)

    def key(self, stamp: Any) -> Any:
        return stamp if self.raw else (stamp.sec, stamp.nanosec)


class _StampJoin:
    """Counts arrivals per stamp key; ``arrived`` is true once all ``inputs`` are in."""

    def __init__(self, inputs: int) -> None:
        self._inputs = inputs
        self._counts: dict[Any, int] = {}

    def arrived(self, key: Any) -> bool:
        count = self._counts.get(key, 0) + 1
        if count == self._inputs:
            self._counts.pop(key, None)
            return True
        self._counts[key] = count
        return False


class _Outgoing:
    """One prebuilt message of ``topic`` (zero values), sent with a given stamp.

    Typed: the stamp goes into the message object (``header.stamp``, or rosgraph_msgs/Clock's
    ``clock``) and the object is published. Raw: the message is serialized once (rclpy);
    per message its stamp bytes are overwritten and the bytes are published."""

    def __init__(self, node: Node, topic: Topic, wire: _Wire) -> None:
        self._publisher = ports.publisher(node, topic)
        self.topic = topic
        self._raw = wire.raw
        self._msg = ports.message_class(topic.type)()
        self._clock = topic.type == codec.CLOCK_TYPE
        if not self._clock:
            self._msg.header.frame_id = FRAME
        self._bytes = bytearray(serialize_message(self._msg))

    @property
    def publisher(self):
        return self._publisher

    @property
    def subscriptions(self) -> int:
        return self._publisher.get_subscription_count()

    def send(self, stamp: Any) -> None:
        if self._raw:
            _STAMP.pack_into(self._bytes, _STAMP_AT, *divmod(stamp, NS_PER_S))
            self._publisher.publish(bytes(self._bytes))
        elif self._clock:
            self._msg.clock = stamp
            self._publisher.publish(self._msg)
        else:
            self._msg.header.stamp = stamp
            self._publisher.publish(self._msg)


class _FloorNode(Node):
    """Answers each stamp once all ``inputs`` arrived: ``outputs`` sent with that stamp. The
    first answer waits, as the real nodes' (``nodes.lockstep.OutputGate``), until the
    outputs' publishers are matched: in another process a volatile sample sent before the
    plant's subscription matched would be lost and the run would stall at t_0."""

    def __init__(self, name: str, context, wire: _Wire, inputs: tuple[Topic, ...],
                 outputs: tuple[Topic, ...]) -> None:
        super().__init__(name, context=context)
        self._wire = wire
        self._join = _StampJoin(len(inputs))
        self._outputs = [_Outgoing(self, topic, wire) for topic in outputs]
        # As a real node with wait_for_subscribers 1: each output read by its downstream
        # node (trajectory/error by none here), and the gate's settle time, for a reader
        # that matches the new publisher on its own side a moment later.
        read = [o.publisher for o in self._outputs if o.topic is not topics.PATH_ERROR]
        unread = [o.publisher for o in self._outputs if o.topic is topics.PATH_ERROR]
        self._gate = OutputGate(self, read, 1, self._answer, observed=unread)
        for topic in inputs:
            ports.subscription(self, topic, self._on_input, raw=wire.raw)

    def _on_input(self, message: Any) -> None:
        stamp = self._wire.stamp_of(message)
        if self._join.arrived(self._wire.key(stamp)):
            self._gate.submit(stamp)

    def _answer(self, stamp: Any) -> None:
        for output in self._outputs:
            output.send(stamp)


class FloorPlant(Node):
    """Publishes pose, twist, /clock for t_k; steps when force and torque for t_k are in,
    until ``steps`` steps. Starts, as the real plant, once the controllers' publishers and
    every listener of the state topics are matched (plant/pose: trajectory manager and
    attitude controller; plant/twist: those and the translational controller)."""

    def __init__(self, context, wire: _Wire, steps: int, dt_ns: int) -> None:
        super().__init__("plant", context=context)
        self.steps = 0
        self.started = False
        self.done = Future()
        self._wire, self._last, self._dt_ns = wire, steps, dt_ns
        self._join = _StampJoin(2)
        self._matched_at: float | None = None  # wall (monotonic) s the listeners matched
        self._pose, self._twist, self._clock = (
            _Outgoing(self, topic, wire)
            for topic in (topics.PLANT_POSE, topics.PLANT_TWIST, topics.CLOCK_TOPIC))
        for topic in (topics.FORCE, topics.TORQUE):
            ports.subscription(self, topic, self._on_command, raw=wire.raw)
        # The real plant's start gate and watchdog period.
        self._timer = self.create_timer(0.01, self._on_watchdog,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def step_count(self) -> int:
        return self.steps

    def _on_watchdog(self) -> None:
        if self.started:
            return
        if not (ports.count_publishers(self, topics.FORCE) >= 1
                and ports.count_publishers(self, topics.TORQUE) >= 1
                and self._pose.subscriptions >= 2 and self._twist.subscriptions >= 3):
            self._matched_at = None
            return
        # Matched on this side: give each reader START_SETTLE s to match on its own side,
        # or it may drop t_0, and this plant never sends a state twice (a stall at step 0).
        now = time.monotonic()
        if self._matched_at is None:
            self._matched_at = now
        if now - self._matched_at >= START_SETTLE:
            self.started = True
            self._publish()

    def _on_command(self, message: Any) -> None:
        if not self._join.arrived(self._wire.key(self._wire.stamp_of(message))):
            return
        if self.steps >= self._last:
            self._timer.cancel()
            self.done.set_result(0)
            return
        self.steps += 1
        self._publish()

    def _publish(self) -> None:
        stamp = self._wire.stamp(self.steps * self._dt_ns)
        self._pose.send(stamp)
        self._twist.send(stamp)
        self._clock.send(stamp)


#: The floor's controllers: name -> (inputs, outputs), the real nodes' topics.
_STATE = (topics.PLANT_POSE, topics.PLANT_TWIST)
CONTROLLERS: dict[str, tuple[tuple[Topic, ...], tuple[Topic, ...]]] = {
    "attitude_controller": (_STATE, (topics.TORQUE,)),
    "translational_controller": (
        (topics.PLANT_TWIST, topics.VELOCITY_SETPOINT, topics.ACCEL_SETPOINT), (topics.FORCE,)),
    "trajectory_manager": (
        _STATE, (topics.VELOCITY_SETPOINT, topics.ACCEL_SETPOINT, topics.PATH_ERROR)),
}


def floor_controller(name: str, context, raw: bool) -> Node:
    """One floor controller (``CONTROLLERS``) on ``context`` (None: rclpy's default)."""
    wire = _Wire(raw)
    inputs, outputs = CONTROLLERS[name]
    node = _FloorNode(name, context, wire, inputs, outputs)
    if name == "attitude_controller":  # it also listens to its setpoint (nobody sends it)
        ports.subscription(node, topics.ATTITUDE_SETPOINT, lambda _message: None,
                           raw=wire.raw)
    if name == "trajectory_manager":  # latched once, as the real trajectory manager does
        ports.publisher(node, topics.SEGMENT).publish(
            ports.message_class(topics.SEGMENT.type)(data="curve"))
        ports.publisher(node, topics.MARKERS).publish(
            ports.message_class(topics.MARKERS.type)())
    return node


def floor_nodes(context, steps: int, dt_ns: int, raw: bool = False
                ) -> tuple[FloorPlant, list[Node]]:
    """(floor plant, all floor nodes) on ``context``; the plant runs ``steps`` steps."""
    controllers = [floor_controller(name, context, raw) for name in CONTROLLERS]
    plant = FloorPlant(context, _Wire(raw), steps, dt_ns)
    return plant, [*controllers, plant]


def main(argv: list[str] | None = None) -> int:
    """``python -m trajstab_ros.bench.floor NAME [--raw]``: one floor controller in a process
    of its own (the multi-process floor), until SIGINT/SIGTERM."""
    import argparse

    from trajstab_ros.nodes.runner import run_node

    parser = argparse.ArgumentParser(prog="floor", description=main.__doc__)
    parser.add_argument("name", choices=list(CONTROLLERS))
    parser.add_argument("--raw", action="store_true", help="CDR bytes in and out")
    return run_node("floor", "", lambda args: floor_controller(args.name, None, args.raw),
                    argv, parser=parser)


if __name__ == "__main__":
    from trajstab_ros.nodes.teardown import exit_now

    exit_now(main())
