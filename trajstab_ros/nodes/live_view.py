"""Live view node: every contract topic over the Foxglove WebSocket protocol (foxglove-sdk).

``ros2 run trajstab_ros live_view --ros-args -p port:=8765`` (or ``trajstab run ... --live
[PORT]``, which adds the node to the in-process graph); the Foxglove app connects to
``ws://localhost:PORT`` and shows the run with ``foxglove/trajstab.json``.

- Each contract topic is one channel, named by its absolute ROS name, with message encoding
  ``cdr`` and the ``ros2msg`` schema rosbag2 stores (``bag.msgdef``, the bag writer's
  definitions); the CDR bytes go out exactly as received (raw subscriptions, no decoding or
  re-encoding). Log times are simulated time: a chain message's header stamp, /clock's own
  time, and for the rare topics the latest simulated time seen, as in a ``trajstab run``
  bag (recorded with use_sim_time).
- Never blocks the graph, never slows it when nobody watches:
  - the per-step topics (the chain and /clock, 1 kHz each) are subscribed only while a
    viewer subscribes to their channel (the graph pays nothing more while nobody watches
    them); the subscriptions are best effort, keep_last 1 (a best-effort reader never holds
    a reliable writer back), and each topic's latest message is sent at most ``rate``
    times per second (default 10 Hz: each round wakes the server's threads, and at 50 Hz
    that cost the in-process graph 24 % of its CPU per step, at 10 Hz 2 %; the bag has every
    step);
  - next to an in-process graph (``trajstab run --live``) the node runs on a thread of its
    own (``spin_in_background``), with no executor: ``rate`` times a second it takes what
    its readers hold, so between two rounds they keep only the latest message per topic,
    and the lockstep thread runs none of this node's callbacks;
  - the latched topics (segment, markers, path), the attitude setpoint and /diagnostics are
    always subscribed (reliable, transient-local where the publisher latches): they are
    rare, and their latest message is sent again to a viewer that subscribes later (the
    WebSocket protocol has no latching);
  - towards a slow viewer the SDK keeps a bounded queue per client (``backlog`` messages,
    the SDK's ``message_backlog_size``, default 1024): when it is full the oldest message is
    dropped, whatever its channel, and ``Channel.log`` returns at once (the server's own
    thread writes to the socket).
- Listens on 127.0.0.1 unless ``host`` says otherwise (the protocol has no
  authentication); ``port`` 0 takes a free port (``port`` of the node after start).

Subscription changes requested by the server's thread are applied by the node's ``rate``
timer (steady clock) on the node's executor: rclpy entities are created and destroyed only
there.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from functools import partial
from typing import Any

import foxglove
from foxglove.websocket import Capability, ChannelView, Client
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from trajstab_ros.bag.msgdef import message_definition
from trajstab_ros.contract import codec, ports, topics
from trajstab_ros.contract.topics import CHAIN, CLOCK, LATCHED, SETPOINT, TOPICS, Topic
from trajstab_ros.nodes.runner import run_node

DEFAULT_PORT = 8765  # Foxglove's default WebSocket port
DEFAULT_HOST = "127.0.0.1"
DEFAULT_BACKLOG = 1024  # the SDK's default message_backlog_size
DEFAULT_RATE = 10.0  # Hz: per-step topics sent at most this often (and the node's timer)
TIME_BROADCAST_PERIOD = 0.1  # s wall: how often the server time (simulated) is announced

#: Per-step topics: subscribed on demand, best effort, the latest only.
ON_DEMAND = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
#: Latched topics and the attitude target: the latest, also when it was sent before.
LATEST = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /diagnostics: as published (reliable, volatile, keep_last 10: never holds a writer back).
REPORTS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)


class LiveViewError(RuntimeError):
    """The server could not start (the text says why: typically the port is taken)."""


def per_step(topic: Topic) -> bool:
    """A topic that carries a message per lockstep step (subscribed on demand)."""
    return topic.role in (CHAIN, CLOCK)


class _Listener:
    """The server's callbacks (on its own thread): note what viewers want, nothing else."""

    def __init__(self, node: LiveViewNode) -> None:
        self._node = node

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self._node._viewer_changed(channel.id, +1)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self._node._viewer_changed(channel.id, -1)


class _Forward:
    """One contract topic: its channel, its ROS subscription (None while unwatched), the
    latest bytes of a rare topic (sent again to a late viewer)."""

    def __init__(self, topic: Topic, name: str, channel: foxglove.Channel) -> None:
        self.topic = topic
        self.name = name
        self.channel = channel
        self.subscription: Any = None
        self.latest: bytes | None = None  # rare topics: sent again to a late viewer
        self.latest_log_time = 0
        self.pending: bytes | None = None  # per-step topics: the latest, not yet sent
        fields = ports.message_class(topic.type).get_fields_and_field_types()
        self.stamped = next(iter(fields), None) == "header"  # header stamp = log time


class LiveViewNode(Node):
    """Serves the contract topics over the Foxglove WebSocket protocol (module docstring).

    ``port`` / ``host`` / ``backlog`` / ``rate`` given here are the defaults of the ROS
    parameters of the same name (``trajstab run --live PORT``)."""

    def __init__(self, node_name: str = "live_view", *, port: int | None = None,
                 host: str | None = None, backlog: int | None = None,
                 rate: float | None = None, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        port = self._declare("port", DEFAULT_PORT if port is None else port,
                             "TCP port of the Foxglove WebSocket server; 0 = any free port",
                             IntegerRange(from_value=0, to_value=65535, step=1))
        host = self._declare("host", DEFAULT_HOST if host is None else host,
                             "address to listen on (default localhost only: the protocol "
                             "has no authentication)")
        backlog = self._declare("backlog", DEFAULT_BACKLOG if backlog is None else backlog,
                                "messages queued per viewer; when full the oldest is dropped",
                                IntegerRange(from_value=1, to_value=1_000_000, step=1))
        rate = float(self._declare(
            "rate", float(DEFAULT_RATE if rate is None else rate),
            "per-step topics (chain, /clock) are sent at most this many times per second "
            "(Hz), each time their latest message", float_range=FloatingPointRange(
                from_value=1.0, to_value=1000.0, step=0.0)))
        self._period = 1.0 / rate
        self._background: threading.Thread | None = None
        self._stop_background = threading.Event()
        self._lock = threading.Lock()
        self._viewers: dict[int, int] = {}  # channel id -> subscribed viewers
        self._resend: set[int] = set()  # channel ids whose latest message a viewer awaits
        self._dirty = False
        self._sim_time_ns = 0
        self._last_time_broadcast = 0.0
        self._foxglove = foxglove.Context()  # channels and server of this node only
        self._forwards: dict[int, _Forward] = {}
        for topic in TOPICS:
            name = self.resolve_topic_name(topic.name)
            definition = message_definition(topic.type)
            channel = foxglove.Channel(
                name, message_encoding="cdr", context=self._foxglove,
                schema=foxglove.Schema(name=topic.type, encoding=definition.encoding,
                                       data=definition.text.encode("utf-8")))
            forward = _Forward(topic, name, channel)
            self._forwards[channel.id()] = forward
            if not per_step(topic):
                self._subscribe(forward)
        try:
            self.server = foxglove.start_server(
                name=f"trajstab_ros {self.get_fully_qualified_name()}", host=host,
                port=port, capabilities=[Capability.Time], server_listener=_Listener(self),
                message_backlog_size=backlog, context=self._foxglove)
        except RuntimeError as error:  # FoxgloveError: e.g. the port is taken
            self.destroy_node()
            raise LiveViewError(f"cannot serve on {host}:{port}: {error}") from None
        self._timer = self.create_timer(self._period, self._on_timer,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"Foxglove WebSocket server on ws://{host}:{self.port}")

    # ------------------------------------------------------------------ state

    @property
    def port(self) -> int:
        """The port the server listens on (the one taken when ``port`` was 0)."""
        return self.server.port

    @property
    def watched(self) -> list[str]:
        """Names of the per-step topics subscribed now (a viewer watches them)."""
        return [f.name for f in self._forwards.values()
                if per_step(f.topic) and f.subscription is not None]

    # ------------------------------------------------------------------ set-up

    def _declare(self, name: str, default: Any, description: str,
                 integer_range: IntegerRange | None = None,
                 float_range: FloatingPointRange | None = None) -> Any:
        descriptor = ParameterDescriptor(description=description, read_only=True)
        if integer_range is not None:
            descriptor.integer_range = [integer_range]
        if float_range is not None:
            descriptor.floating_point_range = [float_range]
        return self.declare_parameter(name, default, descriptor).value

    def _subscribe(self, forward: _Forward) -> None:
        topic = forward.topic
        if per_step(topic):
            profile = ON_DEMAND
        elif topic.role in (LATCHED, SETPOINT):
            profile = LATEST
        else:
            profile = REPORTS
        callback = (partial(self._on_step, forward) if per_step(topic)
                    else partial(self._on_rare, forward))
        forward.subscription = self.create_subscription(
            ports.message_class(topic.type), forward.name, callback, profile, raw=True)

    # ------------------------------------------------------------------ viewers

    def _viewer_changed(self, channel_id: int, change: int) -> None:
        """From the server's thread: a viewer (un)subscribed a channel."""
        with self._lock:
            count = max(0, self._viewers.get(channel_id, 0) + change)
            self._viewers[channel_id] = count
            if change > 0:
                self._resend.add(channel_id)
            self._dirty = True

    def _on_timer(self) -> None:
        """Every 1/rate s: the latest message of each per-step topic goes out; per-step
        subscriptions follow the viewers; late viewers get the latest rare messages; the
        server announces the simulated time."""
        for forward in self._forwards.values():
            data = forward.pending
            if data is not None:
                forward.pending = None
                forward.channel.log(data, log_time=self._log_time(forward, data))
        if self._dirty:
            with self._lock:
                viewers, resend = dict(self._viewers), self._resend
                self._resend, self._dirty = set(), False
            for channel_id, forward in self._forwards.items():
                if not per_step(forward.topic):
                    continue
                wanted = viewers.get(channel_id, 0) > 0
                if wanted and forward.subscription is None:
                    self._subscribe(forward)
                elif not wanted and forward.subscription is not None:
                    self.destroy_subscription(forward.subscription)
                    forward.subscription = None
            for channel_id in resend:
                forward = self._forwards.get(channel_id)
                if forward is not None and forward.latest is not None:
                    forward.channel.log(forward.latest, log_time=forward.latest_log_time)
        now = time.monotonic()
        if now - self._last_time_broadcast >= TIME_BROADCAST_PERIOD:
            self._last_time_broadcast = now
            self.server.broadcast_time(self._sim_time_ns)

    # ------------------------------------------------------------------ messages

    def _on_step(self, forward: _Forward, data: bytes) -> None:
        forward.pending = data  # sent by the next timer tick, unless a newer one comes

    def _log_time(self, forward: _Forward, data: bytes) -> int:
        """Simulated time (ns) of a message: /clock's time, the header stamp of a type that
        starts with a std_msgs/Header, else the latest simulated time seen."""
        try:
            if forward.topic is topics.CLOCK_TOPIC:
                stamp = codec.decode_clock(data)
            elif forward.stamped:
                stamp = codec.decode_stamp(data)
            else:
                stamp = None
        except codec.CdrError:
            stamp = None
        if stamp is None:
            return self._sim_time_ns
        self._sim_time_ns = max(self._sim_time_ns, stamp)
        return stamp

    def _on_rare(self, forward: _Forward, data: bytes) -> None:
        forward.latest = bytes(data)
        forward.latest_log_time = self._log_time(forward, forward.latest)
        forward.channel.log(forward.latest, log_time=forward.latest_log_time)

    # ------------------------------------------------------------------ spinning

    def spin_in_background(self) -> None:
        """Serve from a thread of its own, ``rate`` times a second, without an executor
        (next to an in-process graph whose executor must not run this node's callbacks):
        each time it takes what its readers hold (the latest message of a per-step topic,
        every message of a rare one) and does the timer's work. ``destroy_node`` stops it.

        Taking directly costs a few µs per reader and round; an rclpy executor's spin_once
        rebuilds its wait set on every call (≈ 100 µs here), 50 times a second per entity."""

        def run() -> None:
            while not self._stop_background.is_set() and self.context.ok():
                begin = time.monotonic()
                for forward in list(self._forwards.values()):
                    if forward.subscription is None:
                        continue
                    if per_step(forward.topic):
                        latest = None
                        for data in self._take(forward.subscription):
                            latest = data
                        if latest is not None:
                            forward.pending = latest
                    else:
                        for data in self._take(forward.subscription):
                            self._on_rare(forward, data)
                self._on_timer()
                self._stop_background.wait(
                    max(0.0, self._period - (time.monotonic() - begin)))

        self._background = threading.Thread(target=run, name="live_view", daemon=True)
        self._background.start()

    @staticmethod
    def _take(subscription: Any) -> Iterator[bytes]:
        """The serialized messages a reader holds, oldest first (rclpy's own take, as its
        executors call it)."""
        with subscription.handle:
            while True:
                taken = subscription.handle.take_message(subscription.msg_type, True)
                if taken is None:
                    return
                yield taken[0]

    # ------------------------------------------------------------------ ending

    def destroy_node(self) -> None:
        background = getattr(self, "_background", None)
        if background is not None:
            self._stop_background.set()
            background.join(timeout=10.0)
            self._background = None
        server = getattr(self, "server", None)
        if server is not None:
            server.stop()
            self.server = None
        for forward in getattr(self, "_forwards", {}).values():
            forward.channel.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """``live_view`` executable."""
    return run_node(
        "live_view", "Serve the trajstab_ros topics over the Foxglove WebSocket protocol "
        "(foxglove-sdk): connect the Foxglove app to ws://localhost:PORT.", LiveViewNode, args,
        parameters_help=(f"  port (integer, default {DEFAULT_PORT}): TCP port; 0 = any free\n"
                         f"  rate (double, default {DEFAULT_RATE:g}): per-step topics sent at "
                         "most this often (Hz)\n"
                         f"  host (string, default {DEFAULT_HOST}): address to listen on\n"
                         f"  backlog (integer, default {DEFAULT_BACKLOG}): messages queued "
                         "per viewer; when full the oldest is dropped"),
        runtime_errors=(LiveViewError,))


if __name__ == "__main__":
    from trajstab_ros.nodes.teardown import exit_now

    exit_now(main())
