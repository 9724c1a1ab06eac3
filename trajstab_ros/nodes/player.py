"""Player node: republishes a rosbag2 MCAP bag with its original timing, like ros2 bag play.

``ros2 run trajstab_ros player BAG [--rate F] [--loop] [--topics T ...]
[--remap OLD:=NEW ...] [--start-offset S] [--clock [HZ]] [--wait-for-subscribers N]
[--wait-for TOPIC:=N ...] [--wait-for-all-acked MS]`` or ``Player(bag, ...)`` in-process.

- Any rosbag2 MCAP bag whose types are installed plays (the Python class is imported from
  the type string ``pkg/msg/Type``); a topic of an unknown type is skipped with a warning.
- Messages go out as the recorded CDR bytes, in log-time order, each at the wall offset the
  pure ``PlaybackSchedule`` gives it (relative log time / rate, after the start offset).
- Before the first message it waits until every topic's publisher has matched
  ``--wait-for-subscribers`` subscriptions (``--wait-for``: per topic), and until the graph
  has held still ``--discovery-settle`` s (default 1) with every subscription it shows on a
  played topic matched: a subscriber started before the player is matched some time after
  the player's start (discovery), and a volatile topic keeps nothing for a late match
  (ros2 bag play starts at once: 60 to all 5,001 messages of a 5 s bag lost, measured).
  After 2 s it logs which topics lack how many, every 5 s.
- Publishers offer the QoS the bag recorded for the topic (reliability and durability, as
  ros2 bag play adapts them). Reliable topics are played keep_all: a message stays in the
  writer until every reliable subscriber has it, so one that is briefly slower than the
  bag's rate (another process on a busy machine) still receives every message (with
  keep_last 10 a listener got 3,676 of 5,001 poses at rate 1). A subscriber 5000 messages
  behind holds playback back: publish blocks up to 100 ms, fails, and the player sends
  the same message again until it goes out (``blocked`` counts the refusals). Best-effort
  topics: keep_last 10 unless the recording says deeper. The subscriber's own history is
  its own: a reader acknowledges a message when it enters that history, not when the
  callback takes it, so a keep_last 10 subscriber (ROS's default) whose callback falls 10
  messages behind loses the oldest, and no acknowledgement tells the player.
- ``--clock HZ`` publishes ``/clock`` with bag time at HZ wall ticks.
- At the end of playback (not on a signal) the executable waits up to
  ``--wait-for-all-acked`` ms (default 5000; 0: no bound) until every reliable subscriber
  has acknowledged every message of each bag topic: a writer's unacknowledged samples die
  with the process. If one has not, one error line names the topics and the exit code is
  ``EXIT_NOT_ACKNOWLEDGED`` (3).
- Ends with a per-topic summary of the messages it published. A missing, truncated, empty
  or non-bag file gives one error line on stderr and exit code 1, before any ROS
  communication starts.
"""
from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from rclpy._rclpy_pybind11 import RCLError
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from trajstab_ros.bag import BagEmptyError, BagError, BagReader, OfferedQos, TopicSummary
from trajstab_ros.bag.playback import PlaybackSchedule
from trajstab_ros.contract import codec, ports
from trajstab_ros.contract.topics import CLOCK_TOPIC
from trajstab_ros.nodes.runner import STOP, run_node

#: rosbag2's default --clock rate (Hz) and publisher depth.
DEFAULT_CLOCK_HZ = 40.0
DEFAULT_DEPTH = 10
#: Longest wait (wall s) at the end for the subscribers to acknowledge the last messages
#: (``--wait-for-all-acked``'s default, there in ms); a lagging subscriber's reader history
#: holds at most 5000 of them.
FLUSH_TIMEOUT = 5.0
#: Exit code of the executable when a reliable subscriber had not acknowledged every message
#: within the timeout (1: the bag could not be played; 2: bad ROS arguments).
EXIT_NOT_ACKNOWLEDGED = 3
#: While it waits for subscriptions, the player says what it waits for after this many wall s,
#: and again every WAIT_REPORT_PERIOD s.
WAIT_REPORT_AFTER = 2.0
#: Before the first message (wall s): the graph must have held still this long, every
#: subscription it shows on a played topic matched by the player's publisher (a subscriber
#: started before the player is matched some time after the player's start: discovery), ...
DISCOVERY_SETTLE = 1.0
#: ... but no longer than this: a subscription that can never match (an incompatible QoS)
#: gets one warning and playback starts.
DISCOVERY_MAX_WAIT = 10.0
WAIT_REPORT_PERIOD = 5.0
#: Wall s of one wait for acknowledgements (a stop request is looked at in between).
ACK_SLICE = 0.1


@dataclass(frozen=True)
class PlayedMessage:
    """One published message: bag topic, log time (ns), due and actual wall offsets (s)."""

    topic: str
    log_time: int
    due_offset: float
    sent_offset: float
    pass_index: int


def playback_qos(recorded: Sequence[OfferedQos]) -> QoSProfile:
    """The publisher QoS for a topic recorded with these offers (ros2 bag play's rule).

    If every recorded offer has the same compatibility-relevant policies, offer those;
    otherwise (or with none recorded) reliable, volatile. History: keep_all when reliable
    (every reliable subscriber gets every message, see the module docstring), else keep_last
    with the recorded depth if known and deeper than 10.
    """
    reliability, durability = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
    depth = DEFAULT_DEPTH
    if recorded and len({p.compatibility_key() for p in recorded}) == 1:
        reliability = {"best_effort": ReliabilityPolicy.BEST_EFFORT}.get(
            recorded[0].reliability, ReliabilityPolicy.RELIABLE)
        durability = {"transient_local": DurabilityPolicy.TRANSIENT_LOCAL}.get(
            recorded[0].durability, DurabilityPolicy.VOLATILE)
        depth = max(depth, max(p.depth for p in recorded))
    history = (HistoryPolicy.KEEP_ALL if reliability == ReliabilityPolicy.RELIABLE
               else HistoryPolicy.KEEP_LAST)
    return QoSProfile(history=history, depth=depth, reliability=reliability,
                      durability=durability)


def _absolute(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


class Player(Node):
    """Plays ``bag`` (a path or an open BagReader); call ``start()``, wait for ``done``.

    ``remap`` maps bag topic names to the names to publish on. ``record_log`` keeps a
    PlayedMessage per message in ``played`` (for tests and analysis). Raises BagError if the
    bag cannot be read or nothing in it can be played, ValueError for a bad rate/offset.
    """

    def __init__(
        self,
        bag: str | Path | BagReader,
        *,
        rate: float = 1.0,
        loop: bool = False,
        topics: Sequence[str] | None = None,
        remap: Mapping[str, str] | None = None,
        start_offset: float = 0.0,
        clock_hz: float | None = None,
        wait_for_subscribers: int = 0,
        wait_for: Mapping[str, int] | None = None,
        discovery_settle: float = DISCOVERY_SETTLE,
        recover: bool = False,
        record_log: bool = False,
        node_name: str = "player",
        **node_kwargs,
    ) -> None:
        reader = bag if isinstance(bag, BagReader) else BagReader(bag, recover=recover)
        if clock_hz is not None and not clock_hz > 0.0:
            raise ValueError(f"clock rate must be positive, not {clock_hz}")
        if reader.start_ns is None or reader.end_ns is None:
            raise BagEmptyError(f"{reader.path}: no message to play")
        self.schedule = PlaybackSchedule(reader.start_ns, reader.end_ns, rate, start_offset)
        if self.schedule.start_ns > reader.end_ns:
            raise ValueError(f"start offset {start_offset:g} s is beyond the end of the bag "
                             f"({reader.duration_ns / 1e9:g} s)")
        super().__init__(node_name, **node_kwargs)
        self.reader = reader
        self.loop = loop
        self.clock_hz = clock_hz
        self.wait_for_subscribers = wait_for_subscribers
        # per bag topic: how many subscriptions to wait for (else wait_for_subscribers)
        self.wait_for = {_absolute(topic): count for topic, count in (wait_for or {}).items()}
        self.discovery_settle = discovery_settle
        self.record_log = record_log
        self.played: list[PlayedMessage] = []
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, str] = {}
        self.passes = 0
        self.blocked = 0  # publish calls refused while a subscriber lagged (then retried)
        self.error: BaseException | None = None
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

        remap = {_absolute(k): v for k, v in (remap or {}).items()}
        wanted = None if topics is None else {_absolute(t) for t in topics}
        for name in sorted(wanted - set(reader.topics)) if wanted else ():
            self.get_logger().warning(f"topic {name} is not in the bag")
        self._bag_publishers: dict[str, object] = {}
        for name, topic in reader.topics.items():
            if (wanted is not None and name not in wanted) or topic.message_count == 0:
                continue
            reason = self._unplayable(topic)
            if name == CLOCK_TOPIC.name and clock_hz is not None:
                reason = f"{name} is generated from bag time (--clock)"
            if reason:
                self.skipped[name] = reason
                self.get_logger().warning(f"skipping {name}: {reason}")
                continue
            message_class = ports.message_class(topic.type)
            self._bag_publishers[name] = self.create_publisher(
                message_class, remap.get(name, name), playback_qos(topic.offered_qos_profiles))
            self.counts[name] = 0
        playable = sum(reader.topics[name].message_count for name in self._bag_publishers)
        if playable == 0:
            self.destroy_node()
            raise BagEmptyError(f"{reader.path}: no message to play"
                                + (f" (skipped: {', '.join(self.skipped)})" if self.skipped
                                   else ""))
        self._clock_publisher = None
        if clock_hz is not None:
            self._clock_publisher = ports.publisher(self, CLOCK_TOPIC)
        self.clock_stamps: list[int] = []

    def _unplayable(self, topic: TopicSummary) -> str:
        if topic.serialization_format != "cdr":
            return f"serialization format {topic.serialization_format!r} is not cdr"
        try:
            ports.message_class(topic.type)
        except ImportError as exc:
            return str(exc)
        return ""

    # ------------------------------------------------------------------ control
    def start(self) -> None:
        """Start playback on a thread of its own (publishing is thread-safe in rclpy)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="player", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop playback (at the next message) and wait for the thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def destroy_node(self) -> None:
        self.stop()
        super().destroy_node()

    def subscription_counts(self) -> dict[str, int]:
        """Per bag topic: the subscriptions its publisher has matched (its own side)."""
        return {topic: publisher.get_subscription_count()
                for topic, publisher in self._bag_publishers.items()}

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def flush(self, timeout: float | None = FLUSH_TIMEOUT) -> bool:
        """Wait until every subscriber has acknowledged what was played, at most ``timeout``
        wall s in all (None: no bound); False if some had not."""
        return not self.unacknowledged(timeout)

    def unacknowledged(self, timeout: float | None = FLUSH_TIMEOUT) -> list[str]:
        """The bag topics (as published) on which a reliable subscription had not
        acknowledged every message played after waiting at most ``timeout`` wall s in all
        (None: no bound; a stop request ends the wait). Best-effort ones acknowledge
        nothing and are never waited for."""
        deadline = None if timeout is None else time.monotonic() + timeout
        return [publisher.topic_name for publisher in self._bag_publishers.values()
                if not self._wait_acked(publisher, deadline)]

    def _wait_acked(self, publisher, deadline: float | None,
                    stop: threading.Event | None = None) -> bool:
        """``publisher.wait_for_all_acked`` until the monotonic ``deadline`` (None: none), in
        ACK_SLICE slices so that a signal (or ``stop``) is seen in between."""
        from rclpy.duration import Duration

        while True:
            left = ACK_SLICE if deadline is None else min(ACK_SLICE,
                                                          deadline - time.monotonic())
            if publisher.wait_for_all_acked(Duration(nanoseconds=int(max(0.0, left) * 1e9))):
                return True
            if (deadline is not None and time.monotonic() >= deadline) or STOP \
                    or not self.context.ok() or (stop is not None and stop.is_set()):
                return False

    def summary(self) -> str:
        """One line: messages played per topic, passes, rate; skipped topics; back-pressure."""
        per_topic = ", ".join(f"{t} {n}" for t, n in sorted(self.counts.items()))
        text = (f"played {self.message_count} messages from {self.reader.path} "
                f"({self.passes} pass{'es' if self.passes != 1 else ''}, rate "
                f"{self.schedule.rate:g}): {per_topic}")
        if self.skipped:
            text += f"; skipped {', '.join(sorted(self.skipped))}"
        if self.blocked:
            text += f"; held back {self.blocked} times by a lagging subscriber"
        return text

    # ------------------------------------------------------------------ playback thread
    def _run(self) -> None:
        try:
            if self._wait_until_subscribed():
                while not self._stop.is_set():
                    self._play_pass()
                    self.passes += 1
                    if not self.loop:
                        break
        except BagError as error:
            self.error = error
            self.get_logger().error(str(error))
        finally:
            self.done.set()

    def _wait_until_subscribed(self) -> bool:
        """Wait until each publisher (and /clock's) has ``wait_for_subscribers`` matched
        subscriptions (a bag topic in ``wait_for``: that many), and until the graph has held
        still for ``discovery_settle`` s with every subscription it shows on those topics
        matched (at most DISCOVERY_MAX_WAIT s); after WAIT_REPORT_AFTER s, say every
        WAIT_REPORT_PERIOD s which topics lack how many. False if stopped."""
        required = [(publisher, self.wait_for.get(topic, self.wait_for_subscribers))
                    for topic, publisher in self._bag_publishers.items()]
        if self._clock_publisher is not None:
            required.append((self._clock_publisher, self.wait_for_subscribers))
        started = time.monotonic()
        report_at = started + WAIT_REPORT_AFTER
        graph: list[tuple[int, int]] | None = None
        still_since = started
        while True:
            now = time.monotonic()
            counts = [(publisher.get_subscription_count(),
                       self.count_subscribers(publisher.topic_name))
                      for publisher, _ in required]
            if counts != graph:
                graph, still_since = counts, now
            entries = [(publisher.topic_name, matched, count, shown)
                       for (publisher, count), (matched, shown) in zip(required, counts,
                                                                       strict=True)]
            lacking = [(topic, matched, max(count, shown))
                       for topic, matched, count, shown in entries if matched < max(count, shown)]
            explicit = any(matched < count for _, matched, count, _ in entries)
            settled = now - still_since >= self.discovery_settle
            if not explicit and settled and (not lacking or now - started >= DISCOVERY_MAX_WAIT):
                if lacking:
                    self.get_logger().warning(
                        "playing although " + ", ".join(f"{topic} has {matched} of {shown}"
                                                        for topic, matched, shown in lacking)
                        + f" subscriptions matched after {DISCOVERY_MAX_WAIT:g} s (an "
                        "incompatible QoS?)")
                return True
            if lacking and time.monotonic() >= report_at:
                self.get_logger().info("waiting for subscriptions before playing: " + ", ".join(
                    f"{topic} {matched} of {count}" for topic, matched, count in lacking))
                report_at += WAIT_REPORT_PERIOD
            if self._stop.wait(0.02):
                return False

    def _play_pass(self) -> None:
        origin = time.monotonic()
        tick = 0
        for message in self.reader.messages(self._bag_publishers):
            if not self.schedule.includes(message.log_time):
                continue
            due = self.schedule.due_offset(message.log_time)
            tick = self._publish_clock_until(origin, due, tick)
            if not self._sleep_until(origin + due):
                return
            if not self._publish(self._bag_publishers[message.topic], message.data):
                return
            self.counts[message.topic] += 1
            if self.record_log:
                self.played.append(PlayedMessage(message.topic, message.log_time, due,
                                                 time.monotonic() - origin, self.passes))
        self._publish_clock_until(origin, self.schedule.pass_duration, tick)

    def _publish(self, publisher, data: bytes) -> bool:
        """Publish ``data``, again and again while a lagging subscriber fills the writer's
        keep-all history (each refusal has blocked 100 ms); False if playback was stopped."""
        while True:
            try:
                publisher.publish(data)
                return True
            except RCLError:
                if self._stop.is_set() or not self.context.ok():
                    return False
                if self.blocked == 0:
                    self.get_logger().warning(
                        f"{publisher.topic_name}: a subscriber has not acknowledged the last "
                        "5000 messages; playback waits for it (nothing is dropped)")
                self.blocked += 1

    def _publish_clock_until(self, origin: float, offset: float, tick: int) -> int:
        """Publish the /clock ticks due up to ``offset`` seconds into the pass."""
        if self._clock_publisher is None:
            return tick
        while True:
            due, bag_time = self.schedule.clock_tick(tick, self.clock_hz)
            if due > offset or not self._sleep_until(origin + due):
                return tick
            self._clock_publisher.publish(codec.encode_clock(bag_time))
            self.clock_stamps.append(bag_time)
            tick += 1

    def _sleep_until(self, deadline: float) -> bool:
        """Sleep until the monotonic ``deadline``; False if playback was stopped meanwhile."""
        remaining = deadline - time.monotonic()
        if remaining > 0:
            return not self._stop.wait(remaining)
        return not self._stop.is_set()


# ---------------------------------------------------------------------- executable
def _remap_pair(text: str) -> tuple[str, str]:
    old, sep, new = text.partition(":=")
    if not sep or not old or not new:
        raise argparse.ArgumentTypeError(f"remap must be OLD:=NEW, not {text!r}")
    return old, new


def _topic_count(text: str) -> tuple[str, int]:
    topic, sep, count = text.partition(":=")
    if not sep or not topic or not count.isdigit():
        raise argparse.ArgumentTypeError(f"must be TOPIC:=N (N >= 0), not {text!r}")
    return topic, int(count)


def _count(text: str) -> int:
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, not {text!r}")
    return int(text)


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, not {text!r}") \
            from None
    if not 0.0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, not {text}")
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text}")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be >= 0, not {text}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="player",
        description="Republish a rosbag2 MCAP bag with its original timing (like ros2 bag "
                    "play).",
        epilog="ROS arguments follow --ros-args, e.g. --ros-args -r __ns:=/replay")
    parser.add_argument("bag", help="bag directory (with metadata.yaml) or .mcap file")
    parser.add_argument("--rate", type=_positive, default=1.0,
                        help="playback speed factor (default 1)")
    parser.add_argument("--loop", action="store_true", help="play again and again")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC",
                        help="play only these topics (default: all)")
    parser.add_argument("--remap", nargs="+", type=_remap_pair, default=[], metavar="OLD:=NEW",
                        help="publish bag topic OLD on NEW")
    parser.add_argument("--start-offset", type=_non_negative, default=0.0, metavar="S",
                        help="skip the first S seconds of the bag")
    parser.add_argument("--clock", type=_positive, nargs="?", const=DEFAULT_CLOCK_HZ,
                        default=None, metavar="HZ",
                        help=f"publish /clock with bag time at HZ (default {DEFAULT_CLOCK_HZ:g})")
    parser.add_argument("--wait-for-subscribers", type=_count, default=0, metavar="N",
                        help="start once every topic's publisher has matched N subscriptions "
                             "(default 0)")
    parser.add_argument("--discovery-settle", type=_seconds, default=DISCOVERY_SETTLE,
                        metavar="S",
                        help="start once the graph has held still S s with every "
                             "subscription it shows on a played topic matched (at most "
                             f"{DISCOVERY_MAX_WAIT:g} s; default {DISCOVERY_SETTLE:g}; 0: "
                             "no settle time, and a subscriber not yet discovered misses the "
                             "start, as with ros2 bag play)")
    parser.add_argument("--wait-for", nargs="+", type=_topic_count, default=[],
                        metavar="TOPIC:=N",
                        help="start once bag topic TOPIC has N subscriptions (instead of "
                             "--wait-for-subscribers for that topic)")
    parser.add_argument("--wait-for-all-acked", type=_count, default=int(FLUSH_TIMEOUT * 1000),
                        metavar="MS",
                        help="at the end, wait at most MS ms for every reliable subscriber to "
                             "acknowledge every message (still unacknowledged: exit "
                             f"{EXIT_NOT_ACKNOWLEDGED}); 0: no bound (default "
                             f"{FLUSH_TIMEOUT * 1000:g})")
    parser.add_argument("--recover", action="store_true",
                        help="play what is readable of a truncated bag")
    return parser


class _PlayerTool(Player):
    """The ``player`` executable's node: plays from its creation; at the end it waits for
    the acknowledgements, stops and prints the per-topic summary. Exit code 1 if playback
    failed, EXIT_NOT_ACKNOWLEDGED if a reliable subscriber had not acknowledged every
    message within ``--wait-for-all-acked`` (``failure`` names the topics)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.ack_timeout = args.wait_for_all_acked / 1000.0 or None  # wall s; 0: no bound
        super().__init__(args.bag, rate=args.rate, loop=args.loop, topics=args.topics,
                         remap=dict(args.remap), start_offset=args.start_offset,
                         clock_hz=args.clock, wait_for_subscribers=args.wait_for_subscribers,
                         wait_for=dict(args.wait_for),
                         discovery_settle=args.discovery_settle, recover=args.recover)
        self.failure = ""
        self._unacknowledged: list[str] | None = None
        self.start()

    def flush(self, timeout: float | None = None) -> bool:
        """run_node's hook once playback is done: waits up to ``--wait-for-all-acked`` (the
        user's bound, not run_node's ``timeout``) and keeps the answer for ``finish``."""
        if self._unacknowledged is None:
            self._unacknowledged = self.unacknowledged(self.ack_timeout)
        return not self._unacknowledged

    def finish(self) -> int:
        if self.done.is_set() and not STOP:
            self.flush()
        self.stop()
        print(f"player: {self.summary()}", flush=True)
        if self.error is not None:
            return 1
        if self._unacknowledged and not STOP:  # (a signal ends the wait: exit 0, as ever)
            bound = "" if self.ack_timeout is None else f" within {self.ack_timeout:g} s"
            self.failure = (f"{', '.join(self._unacknowledged)}: a subscriber had not "
                            f"acknowledged every message{bound} after playback")
            return EXIT_NOT_ACKNOWLEDGED
        return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run trajstab_ros player``; returns the exit code."""
    return run_node("player", "", _PlayerTool, argv, parser=_parser(),
                    runtime_errors=(BagError, ValueError))


if __name__ == "__main__":
    from trajstab_ros.nodes.teardown import exit_now

    exit_now(main())
