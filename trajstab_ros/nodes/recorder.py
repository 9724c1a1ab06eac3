"""Recorder node: records topics as raw CDR into a rosbag2 MCAP bag, losing nothing.

``ros2 run trajstab_ros recorder [-o DIR] [--topics T ...]`` or ``Recorder(...)`` in-process
(e.g. next to the lockstep graph in one executor). Default topics: the whole topic contract
(``contract.topics``; relative names resolve in the node's namespace) plus ``/clock`` and
``/diagnostics``. A topic outside the contract is recorded once its type is discovered on
the graph.

- Subscriptions are raw (serialized), reliable, keep_all (the reader never drops a sample
  it has not handed over), and transient_local where the contract's publisher offers it
  (trajectory/segment, trajectory/markers, attitude/setpoint), so the latest latched sample
  of a late start is recorded too. If a publisher offers less (volatile, best effort), the
  subscription is recreated to match it (with a warning), as ``ros2 bag record`` adapts to
  offers. The lockstep chain publishers are keep_all too, so a recorder in another process
  that falls behind holds the run back rather than losing samples (``contract.qos``).
- On the lockstep chain topics (plant/pose ... control/torque) a message with the same
  header stamp as the previous one on its topic is a re-send (the plant sends the state it
  waits on again when a subscription joins) and is not written: the bag has each stamp
  once. ``duplicates`` counts them per topic. (The comparison is on the raw CDR encapsulation
  and stamp, ``codec.STAMP_END`` bytes, not decoded: a re-send is the same bytes.)
- Log time is the node clock's time when the message is written: with ``use_sim_time`` the
  latest simulated time received on ``/clock`` (lockstep time; 0 before the first one), else
  the system time. It is read from a cache, not from ``Clock.now()`` per message (that call
  costs more than writing the message): the recording's own ``/clock`` subscription updates
  the cached simulated time before ``/clock`` itself is written, and ``time.time_ns()`` is the
  system clock rclpy's ROS time reads. Without ``/clock`` among the recorded topics,
  simulated log times come from ``Clock.now()``.
- ``tap(nodes)`` (``trajstab run``'s in-process graph): the chain topics and /clock are taken
  from those nodes' publishers (each published message's CDR bytes, through the same path
  as a received one) instead of a second DDS reader per topic; the other topics stay
  subscribed. The bag is the same (tested against a DDS-recorded run); a publisher of a
  tapped topic outside ``nodes`` is not recorded (warned once).
- A topic enters the bag with its first message (a tapped one when it is tapped: its
  publishers are known then, and the run's first step does not pay for it), with the QoS its
  publishers offer (from the graph; the contract's profile if the graph has not shown them
  yet) and its type hash.
- The run record (``contract.run_record``: every node's resolved parameters, dt, engine,
  package version, source revision) goes into the bag's ``custom_data`` and an MCAP
  Metadata record. ``trajstab run`` sets it (``set_run_record``); a recorder with
  ``run_record=True`` (the ``recorder`` executable, unless ``--no-run-record``) makes it
  itself from the parameters it fetches from the loop's nodes in its namespace
  (``nodes.run_info.ParameterCollector``: their parameter services, asked as each node
  appears and again if a response is lost, never waited on) and writes it when it
  finalises (no record when it saw none of them: a recording of something else).
- On SIGINT/SIGTERM/``close()``/``destroy_node()`` the bag is finalised (summary, metadata).
  A write error (disk full, unwritable directory) ends the recording with one error line;
  the bag stays readable up to the last flushed chunk.
"""
from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from trajstab_ros.bag import (
    DEFAULT_CHUNK_SIZE,
    BagError,
    BagWriteError,
    BagWriter,
    MessageDefinitionError,
)
from trajstab_ros.bag.msgdef import (
    MessageDefinition,
    normalize_type_name,
    type_description_hash,
)
from trajstab_ros.bag.recording import LogClock, PublisherTap, TopicPath
from trajstab_ros.contract import codec, ports, qos, run_record, topics
from trajstab_ros.contract.topics import CHAIN, PLANT_POSE, PLANT_TWIST, TOPICS, Topic
from trajstab_ros.core import schema
from trajstab_ros.nodes.run_info import ParameterCollector
from trajstab_ros.nodes.runner import run_node

#: Depth hint of the recording subscriptions (their history is keep_all).
RECORD_DEPTH = 1000
#: The roles of the topics ``Recorder.tap`` takes from in-process publishers: one message
#: per lockstep step each.
TAPPED_ROLES = (CHAIN, topics.CLOCK)
CLOCK = topics.CLOCK_TOPIC.name


def default_bag_name(now: datetime | None = None) -> str:
    """rosbag2's default output name, ``rosbag2_YYYY_MM_DD-HH_MM_SS``."""
    return (now or datetime.now()).strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


def _recording_qos(reliable: bool, transient_local: bool) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL,
        depth=RECORD_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient_local
                    else DurabilityPolicy.VOLATILE),
    )


@dataclass
class _Recording:
    """One recorded topic: its type, subscription and the QoS it was requested with;
    ``dedupe`` (chain topics): skip a message with the header stamp of the last one written
    (the plant's re-send of a state); ``path``: what each message goes through (its state
    is shared by a resubscription and every tapped publisher of the topic)."""

    topic: str
    type_name: str
    reliable: bool
    transient_local: bool
    contract: Topic | None
    subscription: object = None
    in_bag: bool = False
    dedupe: bool = False
    path: TopicPath | None = None  # what each message goes through (``Recorder._path``)
    record: Callable[[bytes], None] | None = None  # the subscription's callback
    tapped: int = 0  # publishers handing their messages over directly (``Recorder.tap``)
    offers: list | None = None  # the publishers' endpoint infos, when known before the first


class Recorder(Node):
    """Records ``topics`` (default: the contract) into the bag directory ``output``.

    ``output`` must not exist (default ``rosbag2_<date>-<time>`` in the working directory).
    ``use_sim_time`` (None = leave the parameter as given) makes log times follow /clock.
    ``on_failure`` is called once with the BagWriteError that ended the recording.
    ``run_record``: fetch the loop nodes' parameters and write the run record at the end
    (unless ``set_run_record`` gave one). Raises BagWriteError if the bag cannot be created.
    """

    def __init__(
        self,
        output: str | Path | None = None,
        topics: Sequence[str] | None = None,
        *,
        node_name: str = "recorder",
        use_sim_time: bool | None = None,
        compression: str = "none",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_period: float = 1.0,
        discovery_period: float = 0.2,
        on_failure: Callable[[BagWriteError], None] | None = None,
        run_record: bool = False,
        **node_kwargs,
    ) -> None:
        if use_sim_time is not None:
            overrides = list(node_kwargs.pop("parameter_overrides", []))
            overrides.append(Parameter("use_sim_time", Parameter.Type.BOOL, use_sim_time))
            node_kwargs["parameter_overrides"] = overrides
        super().__init__(node_name, **node_kwargs)
        self._on_failure = on_failure
        self.error: BagWriteError | None = None
        self._closed = False
        self._warned: set[str] = set()
        self._recordings: dict[str, _Recording] = {}
        self._pending: list[str] = []
        # Log time source (see the module docstring): refreshed on use_sim_time changes.
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        # The log time and "still recording" (the bag is open and no write failed), read
        # by every message's path.
        self._log_clock = LogClock(time.time_ns)
        self._log_clock.live = False
        self._update_log_time_source()
        self.add_post_set_parameters_callback(self._on_parameters_set)
        try:
            self.writer = BagWriter(Path(output) if output else Path(default_bag_name()),
                                    chunk_size=chunk_size, compression=compression,
                                    flush_period=flush_period)
        except BaseException:
            self.destroy_node()
            raise
        self.bag_path = self.writer.path
        self._log_clock.live = True
        self._run_record_given = False
        self.parameter_collector = (ParameterCollector(self, schema.NODE_NAMES)
                                    if run_record else None)

        contract = {self.resolve_topic_name(topic.name, only_expand=True): topic
                    for topic in TOPICS}
        requested = list(topics) if topics else [topic.name for topic in TOPICS]
        names = list(dict.fromkeys(self.resolve_topic_name(t, only_expand=True)
                                   for t in requested))
        # plant/pose and plant/twist last: a plant whose wait_for_subscribers counts this
        # recorder then sends t_0 only after every other subscription was announced (the
        # chain is volatile: a subscription the controllers match late misses their
        # first answers).
        states = {self.resolve_topic_name(t.name, only_expand=True)
                  for t in (PLANT_POSE, PLANT_TWIST)}
        for name in sorted(names, key=lambda topic: topic in states):
            spec = contract.get(name)
            if spec is None:
                self._pending.append(name)  # type comes from the graph
                continue
            latched = qos.PUBLISHER[spec.role].durability == DurabilityPolicy.TRANSIENT_LOCAL
            self._subscribe(_Recording(name, spec.type, True, latched, spec,
                                       dedupe=spec.role == CHAIN))

        # Graph polling and idle flushing run on wall time even with use_sim_time.
        self._graph_timer = self.create_timer(
            discovery_period, self._on_graph_poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"recording {len(self._recordings) + len(self._pending)} topics to {self.bag_path}")

    # ------------------------------------------------------------------ state
    @property
    def subscribed_topics(self) -> list[str]:
        """Absolute names of the topics with a subscription."""
        return [name for name, rec in self._recordings.items() if rec.subscription is not None]

    @property
    def pending_topics(self) -> list[str]:
        """Requested topics whose type has not been discovered yet."""
        return list(self._pending)

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written per topic (absolute name)."""
        return self.writer.message_counts

    def count(self, topic: Topic) -> int:
        """Messages written of a contract ``topic`` (resolved in this node's namespace)."""
        return self.writer.message_counts.get(
            self.resolve_topic_name(topic.name, only_expand=True), 0)

    @property
    def message_count(self) -> int:
        return self.writer.message_count

    @property
    def duplicates(self) -> dict[str, int]:
        """Re-sent chain messages not written (same stamp as the previous), per topic."""
        return {name: rec.path.duplicates for name, rec in self._recordings.items()
                if rec.path is not None and rec.path.duplicates}

    def set_custom_data(self, custom_data: Mapping[str, str]) -> None:
        """Strings to store in the bag metadata's ``custom_data`` (at the next flush/close)."""
        self.writer.set_custom_data(custom_data)

    def set_run_record(self, record: Mapping[str, object]) -> None:
        """Store ``record`` (``contract.run_record``) in ``custom_data`` (from the next
        flush on) and as the MCAP Metadata record (when the bag is closed); it replaces
        the one this recorder would make itself."""
        self._run_record_given = True
        self.writer.set_custom_data(run_record.to_custom_data(record))
        self.writer.set_metadata_record(run_record.RUN_INFO_KEY,
                                        run_record.to_mcap_metadata(record))

    def collected_run_record(self) -> dict[str, object] | None:
        """The record of the parameters fetched so far (None without ``run_record``)."""
        collector = self.parameter_collector
        if collector is None:
            return None
        parameters = collector.parameters
        expected = [schema.PLANT, schema.TRAJECTORY_MANAGER, schema.TRANSLATIONAL_CONTROLLER]
        if parameters.get(schema.PLANT, {}).get("expect_torque", True):
            expected.append(schema.ATTITUDE_CONTROLLER)
        record = run_record.new_record(
            scenario=self.bag_path.name, engine="ros", graph="processes",
            parameters=parameters, missing=collector.missing(expected))
        record["parameter_changes"] = [
            {"node": c.node, "name": c.name, "value": c.value, "time_ns": c.time_ns}
            for c in collector.changes]
        return record

    @property
    def tapped_topics(self) -> list[str]:
        """Absolute names of the topics recorded from their publishers (``tap``)."""
        return [name for name, rec in self._recordings.items() if rec.tapped]

    def tap(self, nodes: Iterable[Node]) -> list[str]:
        """Record the per-step topics (chain and /clock) of ``nodes``, which run in this
        process and executor thread, from their publishers instead of a subscription.

        Each publisher of a recorded chain or /clock topic hands the CDR bytes of every
        message it has published (``publish`` returned) straight to the bag, through the
        same path as a received message (re-sent stamps skipped, log time from the cached
        /clock), and this recorder's subscription to the topic is dropped: a step then
        costs no second DDS reader per topic. Call it before the nodes publish. A publisher
        of a tapped topic outside ``nodes`` is not recorded (a warning says so); latched
        and rare topics stay subscribed. Returns the tapped topics.
        """
        tapped: dict[str, int] = {}
        for node in nodes:
            for publisher in list(node.publishers):
                recording = self._recordings.get(publisher.topic_name)
                if (recording is None or recording.contract is None
                        or recording.contract.role not in TAPPED_ROLES):
                    continue
                # (publish: the bound method of the class, called first by the path)
                publisher.publish = PublisherTap(publisher.publish, self._path(recording),
                                                 serialize_message)
                tapped[recording.topic] = tapped.get(recording.topic, 0) + 1
        for name, publishers in tapped.items():
            recording = self._recordings[name]
            recording.tapped += publishers
            # Into the bag now, with the offers of this process's publishers: the first
            # message is then a step's work like any other.
            recording.offers = self.get_publishers_info_by_topic(name)
            if not recording.in_bag:
                self._add_to_bag(recording)
            if recording.subscription is not None:
                self.destroy_subscription(recording.subscription)
                recording.subscription = None
        return sorted(tapped)

    # ------------------------------------------------------------------ callbacks
    def _path(self, recording: _Recording) -> TopicPath:
        """The path of ``recording``'s messages (made once per topic): the /clock topic sets
        the simulated time; a chain topic drops a re-send; the topic enters the bag with
        its first message; log time from ``_log_clock``."""
        if recording.path is None:
            recording.path = TopicPath(
                self._log_clock, self.writer.pending_chunk,
                enter=lambda: self._enter(recording), chunk_due=self._chunk_due,
                is_clock=recording.topic == CLOCK, clock_time=codec.decode_clock,
                dedupe_prefix=codec.STAMP_END if recording.dedupe else 0,
                has_stamp=codec.has_stamp)
        return recording.path

    def _message_path(self, recording: _Recording) -> Callable[[bytes], None]:
        """A subscription's callback: ``record(data)`` of ``_path(recording)``."""
        return self._path(recording).record

    def _enter(self, recording: _Recording) -> int:
        """Put ``recording``'s topic into the bag (at its first message): its channel id, or
        0 if the bag failed (the recording then stops)."""
        try:
            if not recording.in_bag:
                self._add_to_bag(recording)
            return self.writer.channel_id(recording.topic)
        except BagWriteError as error:
            self._fail(error)
            return 0

    def _chunk_due(self) -> None:
        """The pending chunk is full or due: write it (a failure stops the recording)."""
        try:
            self.writer.flush()
        except BagWriteError as error:
            self._fail(error)

    def _update_log_time_source(self) -> None:
        """The log time's source: the cached /clock (sim time with /clock recorded), the
        system clock rclpy's ROS time reads (no sim time), or the node clock."""
        self._log_clock.cached = self._use_sim_time and CLOCK in self._recordings
        self._log_clock.now = (time.time_ns if not self._use_sim_time
                               else lambda: self.get_clock().now().nanoseconds)

    def _on_parameters_set(self, parameters: list[Parameter]) -> None:
        for parameter in parameters:
            if parameter.name == "use_sim_time":
                self._use_sim_time = bool(parameter.value)
        self._update_log_time_source()

    def _on_graph_poll(self) -> None:
        """Discover pending topics' types, adapt to publishers' offers, flush when idle."""
        if self.error is not None or self._closed:
            return
        if self.parameter_collector is not None:
            self.parameter_collector.poll()
        if self._pending:
            types = dict(self.get_topic_names_and_types())
            for name in list(self._pending):
                if name in types and types[name]:
                    self._pending.remove(name)
                    self._subscribe_discovered(name, types[name])
        for recording in list(self._recordings.values()):
            self._adapt_to_offers(recording)
            if recording.tapped and self.count_publishers(recording.topic) > recording.tapped:
                # Which nodes publish it says whose graph shares this domain.
                publishers = sorted(
                    f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                    for info in self.get_publishers_info_by_topic(recording.topic))
                self._warn_once(recording.topic + " tap", (
                    f"{recording.topic} has a publisher outside the tapped in-process graph "
                    f"(publishers: {', '.join(publishers)}): its messages are not recorded"))
        try:
            self.writer.flush_if_due()
        except BagWriteError as error:
            self._fail(error)

    # ------------------------------------------------------------------ subscriptions
    def _subscribe(self, recording: _Recording) -> None:
        try:
            message_class = ports.message_class(recording.type_name)
        except ImportError:
            self._warn_once(recording.topic, f"not recording {recording.topic}: type "
                            f"{recording.type_name} is not installed")
            return
        if recording.record is None:
            recording.record = self._message_path(recording)
        recording.subscription = self.create_subscription(
            message_class, recording.topic, recording.record,
            _recording_qos(recording.reliable, recording.transient_local), raw=True)
        self._recordings[recording.topic] = recording
        self._update_log_time_source()

    def _subscribe_discovered(self, name: str, type_names: list[str]) -> None:
        if len(type_names) > 1:
            self._warn_once(name, f"{name} has several types {type_names}; recording "
                            f"{type_names[0]}")
        offers = self.get_publishers_info_by_topic(name)
        reliable = all(o.qos_profile.reliability == ReliabilityPolicy.RELIABLE for o in offers)
        latched = bool(offers) and all(
            o.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
        self._subscribe(_Recording(name, normalize_type_name(type_names[0]), reliable, latched,
                                   None))

    def _adapt_to_offers(self, recording: _Recording) -> None:
        """Recreate a subscription that requests more than some publisher offers."""
        if recording.subscription is None:
            return
        # A publisher that offers less is not matched: look at the (costly) offers only then.
        if (recording.subscription.get_publisher_count()
                >= self.count_publishers(recording.topic)):
            return
        offers = [o.qos_profile for o in self.get_publishers_info_by_topic(recording.topic)]
        weaker_reliability = recording.reliable and any(
            o.reliability == ReliabilityPolicy.BEST_EFFORT for o in offers)
        weaker_durability = recording.transient_local and any(
            o.durability == DurabilityPolicy.VOLATILE for o in offers)
        if not (weaker_reliability or weaker_durability):
            return
        recording.reliable = recording.reliable and not weaker_reliability
        recording.transient_local = recording.transient_local and not weaker_durability
        self.get_logger().warning(
            f"a publisher of {recording.topic} offers "
            f"{'best effort' if weaker_reliability else 'volatile'} QoS: recording it with "
            f"{'reliable' if recording.reliable else 'best effort'}, "
            f"{'transient local' if recording.transient_local else 'volatile'}")
        old = recording.subscription
        self._subscribe(recording)  # the new subscription first, so no gap
        self.destroy_subscription(old)

    def _add_to_bag(self, recording: _Recording) -> None:
        """Declare the topic in the bag, with the QoS and type hash its publishers offer."""
        offers = (recording.offers if recording.offers is not None
                  else self.get_publishers_info_by_topic(recording.topic))
        profiles = [qos.from_endpoint(o.qos_profile) for o in offers]
        if not profiles and recording.contract is not None:
            profiles = [qos.offered(recording.contract)]
        # The installed type's hash, else the one its publishers announce.
        announced = [str(o.topic_type_hash) for o in offers
                     if str(o.topic_type_hash) != "INVALID"]
        type_hash = type_description_hash(recording.type_name) or (
            announced[0] if announced else "")
        try:
            self.writer.add_topic(recording.topic, recording.type_name, profiles, type_hash)
        except MessageDefinitionError as error:
            # As rosbag2: the messages are still recorded, with an empty ("unknown") schema.
            self._warn_once(recording.topic, f"{recording.topic}: {error}; recording it with "
                            "an empty schema")
            self.writer.add_topic(recording.topic, recording.type_name, profiles, type_hash,
                                  definition=MessageDefinition(recording.type_name, "unknown", ""))
        recording.in_bag = True

    # ------------------------------------------------------------------ ending
    def _fail(self, error: BagWriteError) -> None:
        """End the recording after a write error: one error line, subscriptions dropped."""
        if self.error is not None:
            return
        self.error = error
        self._log_clock.live = False
        self.get_logger().error(f"recording stopped: {error}")
        try:
            self.writer.close()
        except BagError:
            pass
        if self._on_failure is not None:
            self._on_failure(error)

    def close(self) -> None:
        """Finalise the bag (idempotent): topics without messages are listed with count 0."""
        if self._closed:
            return
        self._closed = True
        self._log_clock.live = False
        if self.error is None:
            try:
                if (self.parameter_collector is not None and not self._run_record_given
                        and self.parameter_collector.parameters):  # (none: not a loop run)
                    record = self.collected_run_record()
                    if record["missing"]:
                        self.get_logger().warning(
                            "run record: no parameters of " + ", ".join(record["missing"])
                            + " (gone before their parameter services answered)")
                    self.set_run_record(record)
                    self._run_record_given = False
                    self.parameter_collector.destroy()
                for recording in self._recordings.values():
                    if not recording.in_bag:
                        self._add_to_bag(recording)
                self.writer.close()
            except BagWriteError as error:
                self._closed = False
                self._fail(error)
                self._closed = True
        self.get_logger().info(f"bag {self.bag_path} closed: {self.message_count} messages")

    def destroy_node(self) -> None:
        if hasattr(self, "writer"):
            self.close()
        super().destroy_node()

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)


# ---------------------------------------------------------------------- executable
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="recorder",
        description="Record topics (default: the trajstab_ros topic contract) into a "
                    "rosbag2 MCAP bag directory, as raw CDR.",
        epilog="ROS arguments follow --ros-args, e.g. --ros-args -r __ns:=/robot1")
    parser.add_argument("-o", "--output", help="bag directory to create "
                        "(default: rosbag2_YYYY_MM_DD-HH_MM_SS)")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC",
                        help="topics to record (default: every contract topic)")
    parser.add_argument("--use-sim-time", action="store_true",
                        help="log times from /clock (the lockstep simulated time)")
    parser.add_argument("--compression", choices=("none", "zstd", "lz4"), default="none",
                        help="MCAP chunk compression (default: none, as rosbag2)")
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE,
                        help=f"bytes per chunk (default {DEFAULT_CHUNK_SIZE})")
    parser.add_argument("--flush-period", type=float, default=1.0,
                        help="flush at least every this many wall seconds (default 1)")
    parser.add_argument("--until-stamp", type=_stamp, default=None, metavar="NS",
                        help="finish (finalise the bag, exit 0) once every recorded lockstep "
                             "chain topic has a message stamped NS (header stamp, ns) or later")
    parser.add_argument("--no-run-record", dest="run_record", action="store_false",
                        help="do not fetch the loop nodes' parameters for the run record "
                             "(custom_data and MCAP metadata 'trajstab.run')")
    return parser


def _stamp(text: str) -> int:
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"must be a stamp in ns (an integer >= 0), not {text!r}")
    return int(text)


class _RecorderTool(Recorder):
    """The ``recorder`` executable's node: done when a write fails; at the end it
    finalises the bag and prints one summary line (exit 1 if the recording failed)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.done = threading.Event()
        self._until_stamp: int | None = args.until_stamp
        self._last_stamps: dict[str, int] = {}  # chain topic -> the last stamp recorded
        super().__init__(args.output, args.topics,
                         use_sim_time=True if args.use_sim_time else None,
                         compression=args.compression, chunk_size=args.chunk_size,
                         flush_period=args.flush_period, on_failure=lambda _: self.done.set(),
                         run_record=args.run_record)

    def _message_path(self, recording: _Recording) -> Callable[[bytes], None]:
        record = super()._message_path(recording)
        until = self._until_stamp
        if until is None or not recording.dedupe:
            return record
        topic = recording.topic

        def record_until(data: object) -> None:
            record(data)
            if self.done.is_set() or not self._log_clock.live:
                return
            try:
                stamp = codec.decode_stamp(data)
            except codec.CdrError:
                return
            self._last_stamps[topic] = stamp
            # (a comparison per message; the whole check only once this topic got there)
            if stamp >= until and all(
                    self._last_stamps.get(r.topic, -1) >= until
                    for r in self._recordings.values() if r.dedupe):
                self.done.set()

        return record_until

    def finish(self) -> int:
        self.close()
        counts = ", ".join(f"{t} {n}" for t, n in sorted(self.message_counts.items()))
        print(f"recorder: {self.message_count} messages in {self.bag_path}"
              + (f" ({counts})" if counts else ""), flush=True)
        return 1 if self.error is not None else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run trajstab_ros recorder``; returns the exit code."""
    return run_node("recorder", "", _RecorderTool, argv, parser=_parser(),
                    runtime_errors=(BagError,))


if __name__ == "__main__":
    from trajstab_ros.nodes.teardown import exit_now

    exit_now(main())
