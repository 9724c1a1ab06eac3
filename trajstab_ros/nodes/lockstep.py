"""Lockstep pairing: join messages from several topics that answer the same state stamp.

Every controller answers each plant stamp t_k exactly once. Its inputs arrive on separate
topics in any order; ``StampPairer`` completes a set when every input slot holds a message
with the identical stamp (integer nanoseconds), and never completes the same or an older
stamp again (a state the plant re-sent is a duplicate, not a new step). When every input of
the stamp it completed last arrives again (the plant re-sends the state it waits on), the
node sends its answer to that stamp again, the same bytes (``Outbox.answer``): a re-send
thus travels down the chain and reaches the one reader that missed a message (a
subscription matched after the answer went out), while every reader that has it drops it.
``OutputGate`` holds a (re)started node's first answer until its outputs are matched.
``Outbox`` sends on keep-all publishers and keeps what a lagging reader holds back.
``WaitNotice`` says what a node waits for once it has waited ``WAIT_NOTICE_AFTER`` s.
"""
from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

from rclpy._rclpy_pybind11 import RCLError

from trajstab_ros.contract import codec, ports
from trajstab_ros.contract.codec import InvalidMessage, Stamped
from trajstab_ros.contract.topics import Topic
from trajstab_ros.nodes.diagnostics import ERROR, WARN

#: A node that has waited this long (wall s) for what it needs to go on says what, in one
#: log line and a WARN ``waiting`` on /diagnostics: longer than any wait of a healthy start
#: (discovery on one host: tens of ms) or step, short enough that a stalled graph is named
#: before a user wonders.
WAIT_NOTICE_AFTER = 2.0
#: ... and says it again this often (wall s) while the wait lasts: a log read later, or
#: joined late, still shows it, without a line per step.
WAIT_NOTICE_EVERY = 5.0
#: The node name the graph gives an endpoint whose node is not yet discovered (rmw_dds_common).
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
#: Wall period (s) of a chain node's wait check (a timer that only looks at the pairer and
#: the gate: no work in the per-message path).
WAIT_CHECK_PERIOD = 0.25


@dataclass
class PairingStats:
    """Counters for diagnostics: completed sets, ignored stale/duplicate inputs,
    incomplete sets given up because a newer stamp completed first or the buffer was full,
    and ``repeated``: complete sets of the last completed stamp received again."""

    completed: int = 0
    stale: int = 0
    duplicate: int = 0
    abandoned: int = 0
    repeated: int = 0


class StampPairer:
    """Pairs inputs by identical stamp.

    ``slots`` name the inputs (e.g. ``("pose", "twist")``). ``add(slot, stamp_ns, msg)``
    returns ``{slot: msg}`` when that call completes the set for ``stamp_ns``, else None.
    At most ``max_pending`` incomplete stamps are buffered (oldest given up first): a memory
    guard, not a flow limit. It must exceed any burst a subscriber can see: an executor
    drains one subscription's queue before the next, so a fast replay (a player at rate 20)
    delivers hundreds of poses before the first twist (a bound of 100 lost all but the
    last 100 states).

    ``on_repeat(stamp_ns)`` is called each time every slot has received ``last_completed``
    again (a re-sent state, or a re-sent answer to it): the node re-sends its answer. The
    check runs only for a stamp already completed, never in the path of a new one.
    """

    def __init__(self, slots: Sequence[str], max_pending: int = 100_000,
                 on_repeat: Callable[[int], None] | None = None) -> None:
        if not slots:
            raise ValueError("StampPairer needs at least one slot")
        self.slots: tuple[str, ...] = tuple(slots)
        self._slot_count = len(self.slots)
        self.max_pending = max_pending
        self.last_completed: int | None = None
        self.stats = PairingStats()
        self._pending: dict[int, dict[str, Any]] = {}
        self._on_repeat = on_repeat
        self._again_stamp: int | None = None  # the stamp ``_again`` collects slots of
        self._again: set[str] = set()  # slots that received it again since its last repeat

    def add(self, slot: str, stamp_ns: int, msg: Any) -> dict[str, Any] | None:
        """Store ``msg`` for ``slot`` at ``stamp_ns``; the complete set if this finishes it."""
        if slot not in self.slots:
            raise KeyError(f"unknown slot {slot!r}; expected one of {self.slots}")
        if self.last_completed is not None and stamp_ns <= self.last_completed:
            self.stats.stale += 1
            if stamp_ns == self.last_completed and self._on_repeat is not None:
                self._repeat(slot, stamp_ns)
            return None
        entry = self._pending.get(stamp_ns)
        if entry is None:
            if len(self._pending) >= self.max_pending:
                del self._pending[min(self._pending)]
                self.stats.abandoned += 1
            entry = self._pending[stamp_ns] = {}
        elif slot in entry:
            self.stats.duplicate += 1
            return None
        entry[slot] = msg
        if len(entry) < self._slot_count:
            return None
        # Complete: this stamp is answered; anything older can no longer be.
        del self._pending[stamp_ns]
        if self._pending:  # (usually empty in lockstep: nothing to look through)
            older = [stamp for stamp in self._pending if stamp < stamp_ns]
            for stamp in older:
                del self._pending[stamp]
            self.stats.abandoned += len(older)
        self.stats.completed += 1
        self.last_completed = stamp_ns
        return entry

    def _repeat(self, slot: str, stamp_ns: int) -> None:
        """``slot`` received the last completed stamp again; on_repeat once all slots did."""
        if self._again_stamp != stamp_ns:  # (reset here, not at every completion)
            self._again_stamp = stamp_ns
            self._again = set()
        self._again.add(slot)
        if len(self._again) == self._slot_count:
            self._again = set()
            self.stats.repeated += 1
            self._on_repeat(stamp_ns)

    @property
    def pending(self) -> int:
        """Number of stamps with some but not all inputs."""
        return len(self._pending)

    def oldest_incomplete(self) -> tuple[int, list[str]] | None:
        """The oldest stamp with some but not all inputs and the slots it lacks, or None."""
        if not self._pending:
            return None
        stamp = min(self._pending)
        entry = self._pending[stamp]
        return stamp, [slot for slot in self.slots if slot not in entry]

    def reset(self) -> None:
        """Forget all history (e.g. after the plant restarted at t = 0)."""
        self._pending.clear()
        self.last_completed = None
        self._again_stamp = None


class OutputGate:
    """Holds a node's first answer until its lockstep outputs are matched.

    A (re)started node must not publish before the subscribers of its outputs (the plant,
    a recorder in another process) have matched its new publishers: the chain publishers
    are volatile, so a subscription matched after a sample was sent never gets it (the
    plant would wait for the command, a bag would miss it). ``ready()`` is true once every
    publisher has as many matched subscriptions as the graph shows for its topic, and each
    of ``publishers`` at least ``minimum`` (``observed`` publishers, topics only recorders
    read, at least ``minimum`` - 1: the readers of every output but the downstream node);
    it then stays open (one check per answer until then, none
    after). With ``minimum`` > 0 (a restart that must lose nothing) the gate opens only
    ``settle`` wall s after the publishers first saw enough subscriptions: each subscriber
    matches the new publisher on its own side independently, a moment later or earlier.

    ``submit(*inputs)`` calls ``answer(*inputs)`` at once when ready, else keeps the latest
    inputs (in lockstep only the newest stamp is awaited; an answer to a state the plant
    stepped past would be recorded but never applied) or, with ``answer_every_held``, every
    one in order (a player feeding recorded states may deliver many before the outputs are
    matched, and each needs its answer); they are answered from a ``poll_period`` (wall s)
    timer as soon as the gate opens, or after ``max_wait`` wall s with a warning (a
    subscription that can never match must not stop the loop).
    """

    def __init__(self, node: Any, publishers: Sequence[Any], minimum: int,
                 answer: Callable[..., None], observed: Sequence[Any] = (),
                 poll_period: float = 0.01, max_wait: float = 10.0,
                 settle: float = 0.05, answer_every_held: bool = False) -> None:
        self._node = node
        self._answer_every_held = answer_every_held
        self._required = {publisher: minimum for publisher in publishers}
        self._required.update({publisher: max(0, minimum - 1) for publisher in observed})
        self.minimum = minimum
        self._answer = answer
        self._poll_period = poll_period
        self._max_wait = max_wait
        self._settle = settle if minimum > 0 else 0.0
        self._matched_at: float | None = None  # wall time enough subscriptions were seen
        self._open = False
        self._since: float | None = None  # wall (monotonic) time of the first held answer
        self._held: deque[tuple[Any, ...]] = deque()  # inputs awaiting the gate, in order
        self._timer = None

    def ready(self) -> bool:
        if self._open:
            return True
        now = time.monotonic()
        unmatched = [publisher.topic_name for publisher, minimum in self._required.items()
                     if publisher.get_subscription_count()
                     < max(minimum, self._node.count_subscribers(publisher.topic_name))]
        if unmatched:
            self._matched_at = None
        elif self._settle > 0.0:
            if self._matched_at is None:
                self._matched_at = now
            if now - self._matched_at < self._settle:
                return False
        if unmatched and self._since is not None and now - self._since > self._max_wait:
            self._node.get_logger().warning(
                f"publishing although {', '.join(unmatched)} lack matched subscriptions "
                f"after {self._max_wait:g} s (wait_for_subscribers = {self.minimum})")
            unmatched = []
        self._open = not unmatched
        return self._open

    def submit(self, *inputs: Any) -> None:
        if self._open and not self._held:  # the usual case once running: answer at once
            self._answer(*inputs)
            return
        if self.ready():
            self._answer_held()  # (the poll timer may not have run since the gate opened)
            self._answer(*inputs)
            return
        if self._since is None:
            self._since = time.monotonic()
        if not self._answer_every_held:
            self._held.clear()  # superseded: only the newest state is awaited
        self._held.append(inputs)
        if self._timer is None:
            from rclpy.clock import Clock, ClockType

            self._timer = self._node.create_timer(
                self._poll_period, self._on_poll, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_poll(self) -> None:
        if not self.ready():
            return
        self._timer.cancel()
        self._node.destroy_timer(self._timer)
        self._answer_held()

    def holding_since(self) -> float | None:
        """Wall (monotonic) time since which an answer is held, None when none is."""
        return self._since if self._held else None

    def unmatched(self) -> str:
        """Which outputs lack matched subscriptions (for a WaitNotice; queries the graph)."""
        parts = []
        for publisher, minimum in self._required.items():
            matched = publisher.get_subscription_count()
            needed = max(minimum, self._node.count_subscribers(publisher.topic_name))
            if matched < needed:
                parts.append(f"{publisher.topic_name} has {matched} of {needed} subscriptions "
                             "matched")
        if not parts:
            return "the outputs settle"
        return ", ".join(parts) + f" (wait_for_subscribers = {self.minimum}; it publishes " \
            f"anyway after {self._max_wait:g} s)"

    def _answer_held(self) -> None:
        while self._held:
            self._answer(*self._held.popleft())


class Outbox:
    """Publishes serialized samples in order on keep-all publishers, keeping what they
    cannot take yet.

    A keep-all reliable writer holds each sample until every matched reliable reader has
    acknowledged it. Once one reader lags 5000 samples (Fast DDS's default ``max_samples``;
    a stopped process, or a killed one until its lease of 20 s expires), rmw_fastrtps's
    publish blocks for the writer's ``max_blocking_time`` (100 ms) and then fails: rclpy
    raises RCLError ("cannot publish data") and nothing was sent. The outbox keeps that
    sample and those queued after it, retries every ``retry_period`` wall s (steady clock)
    until they go out, and reports the stall as WARN ``backpressure`` on /diagnostics (OK
    when it is over). A lagging reader thus slows the lockstep down and loses nothing.

    ``send`` returns True when everything is out; ``on_drained`` is called when held
    samples went out later.
    """

    def __init__(self, node: Any, diagnostics: Any, retry_period: float = 0.01,
                 on_drained: Callable[[], None] | None = None) -> None:
        self._node = node
        self._diagnostics = diagnostics
        self._retry_period = retry_period
        self._on_drained = on_drained
        self._queue: deque[tuple[Any, bytes]] = deque()
        self._timer = None
        self.stalls = 0  # publish calls refused because a reader lagged
        self._answered: tuple[int, tuple[tuple[Any, bytes], ...]] | None = None
        self.resent = 0  # answers sent again (their state was re-sent)

    @property
    def empty(self) -> bool:
        return not self._queue

    def answer(self, stamp_ns: int, *samples: tuple[Any, bytes]) -> bool:
        """``send`` a node's answer to the state ``stamp_ns``, kept for ``resend_answer``."""
        self._answered = (stamp_ns, samples)
        return self.send(*samples)

    def resend_answer(self, stamp_ns: int) -> None:
        """Send the answer to ``stamp_ns`` again, the same bytes, if it is the last one
        sent (an answer still held by an OutputGate, or never sent because the input was
        rejected, has none: nothing goes out)."""
        if self._answered is not None and self._answered[0] == stamp_ns:
            self.resent += 1
            self.send(*self._answered[1])

    def send(self, *samples: tuple[Any, bytes]) -> bool:
        """Publish ``(publisher, data)`` pairs after anything still held; True if all out."""
        if self._queue:
            self._queue.extend(samples)
            return self._drain()
        for index, (publisher, data) in enumerate(samples):
            try:
                publisher.publish(data)
            except RCLError:
                self._queue.extend(samples[index:])
                self._hold(publisher)
                return False
        return True

    def _drain(self) -> bool:
        while self._queue:
            publisher, data = self._queue[0]
            try:
                publisher.publish(data)
            except RCLError:
                self._hold(publisher)
                return False
            self._queue.popleft()
        return True

    def _hold(self, publisher: Any) -> None:
        self.stalls += 1
        self._diagnostics.report(
            "backpressure", WARN,
            f"{publisher.topic_name}: a reliable subscriber has not acknowledged the last "
            "5000 samples; holding the output until it does (nothing is dropped)",
            {"held": len(self._queue), "stalls": self.stalls})
        if self._timer is None:
            from rclpy.clock import Clock, ClockType

            self._timer = self._node.create_timer(
                self._retry_period, self._on_retry,
                clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_retry(self) -> None:
        if not self._drain():
            return
        self._timer.cancel()
        self._node.destroy_timer(self._timer)
        self._timer = None
        self._diagnostics.clear("backpressure", "every subscriber acknowledges again",
                                {"stalls": self.stalls})
        if self._on_drained is not None:
            self._on_drained()


class ChainInputs:
    """A node's lockstep inputs: one raw subscription per topic (the contract's QoS), each
    sample decoded by the codec and paired by stamp; ``on_complete({topic: Stamped})`` runs
    once per complete stamp. A sample that is not its topic's layout cannot even give its
    stamp: it is reported as a ``problem_key`` ERROR on ``diagnostics`` and dropped."""

    def __init__(self, node: Any, inputs: Sequence[Topic],
                 on_complete: Callable[[dict[Topic, Stamped]], None], diagnostics: Any,
                 problem_key: str, on_repeat: Callable[[int], None] | None = None) -> None:
        self.pairer = StampPairer(inputs, on_repeat=on_repeat)
        self._on_complete = on_complete
        self._diagnostics = diagnostics
        self._problem_key = problem_key
        for topic in inputs:
            ports.subscription(node, topic, partial(self._add, topic))

    def _add(self, topic: Topic, data: bytes) -> None:
        try:
            msg = codec.decode(topic, data)
        except InvalidMessage as problem:
            self._diagnostics.report(self._problem_key, ERROR, f"ignored: {problem}")
            return
        inputs = self.pairer.add(topic, msg.stamp_ns, msg)
        if inputs is not None:
            self._on_complete(inputs)


class WaitNotice:
    """Says what a node waits for: once a wait has lasted ``WAIT_NOTICE_AFTER`` wall s, one
    log line (WARN) and a WARN ``key`` on /diagnostics, both again every
    ``WAIT_NOTICE_EVERY`` s while it lasts, and one OK when it is over.

    ``update(since, describe, now)`` is called from a timer: ``since`` is the wall
    (monotonic) time the current wait began, None when the node waits for nothing; a new
    ``since`` ends the previous wait. ``describe(waited)`` builds the message ("waiting for
    ...", logged as it is) only when one is due (it may query the graph)."""

    def __init__(self, node: Any, diagnostics: Any, key: str = "waiting") -> None:
        self._node = node
        self._diagnostics = diagnostics
        self.key = key
        self.active = False  # a WARN is out and not yet cleared
        self.notices = 0  # WARN reports made
        self._since: float | None = None
        self._next = 0.0

    def update(self, since: float | None, describe: Callable[[float], str],
               now: float) -> None:
        if since != self._since:
            self._since = since
            if self.active:
                self.clear()
        if since is None:
            return
        waited = now - since
        if waited < WAIT_NOTICE_AFTER or (self.active and now < self._next):
            return
        self.notices += 1
        message = describe(waited)
        self._node.get_logger().warning(message)  # (its own words: "waiting for ...")
        self._diagnostics.report(self.key, WARN, message, {"waited_s": waited}, log=False)
        self.active = True
        self._next = now + WAIT_NOTICE_EVERY

    def clear(self, message: str = "no longer waiting") -> None:
        """The wait is over: one OK report (and log line) if a WARN was out."""
        self._since = None
        if self.active:
            self.active = False
            self._diagnostics.clear(self.key, message, {"notices": self.notices})


def publishers_of(node: Any, topic: Topic) -> list[str]:
    """The fully qualified names of the nodes that publish ``topic`` (from the graph)."""
    infos = node.get_publishers_info_by_topic(node.resolve_topic_name(topic.name))
    # (an endpoint whose node is not yet discovered has no name: rmw's placeholder)
    return sorted({"a node not yet discovered" if info.node_name == UNKNOWN_NODE else
                   f"{info.node_namespace.rstrip('/')}/{info.node_name}" for info in infos})


def no_answer(node: Any, missing: Sequence[Topic], waited: float) -> str:
    """'no answer from /a for 2.0 s' (or 'no publisher of x (expected: b)' for a topic
    without one) for the topics ``missing``: who the node waits for (queries the graph)."""
    reasons: list[str] = []
    for topic in missing:
        names = publishers_of(node, topic)
        reason = (f"no answer from {', '.join(names)}" if names else
                  f"no publisher of {topic.name} (expected: {topic.publisher})")
        if reason not in reasons:
            reasons.append(reason)
    return f"{'; '.join(reasons)} for {waited:.1f} s"


class ChainWatch:
    """A chain node's wait check, every ``WAIT_CHECK_PERIOD`` wall s on a steady timer: it
    only looks at the ``gate`` and the ``inputs``' pairer (nothing in the message path) and
    tells its ``WaitNotice`` (``notice``) what the node waits for: the outputs an
    OutputGate holds the answer for, the inputs missing from an incomplete stamp, or, before
    anything arrived, every input."""

    def __init__(self, node: Any, inputs: ChainInputs, gate: OutputGate,
                 diagnostics: Any) -> None:
        from rclpy.clock import Clock, ClockType

        self._node = node
        self._pairer = inputs.pairer
        self._gate = gate
        self.notice = WaitNotice(node, diagnostics)
        self._started = time.monotonic()
        self._incomplete: tuple[int, float] | None = None  # (stamp, first seen incomplete)
        self._timer = node.create_timer(WAIT_CHECK_PERIOD, self._on_check,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_check(self) -> None:
        now = time.monotonic()
        held = self._gate.holding_since()
        if held is not None:
            self.notice.update(held, lambda waited: (
                f"waiting to publish its answer for {waited:.1f} s: "
                f"{self._gate.unmatched()}"), now)
            return
        oldest = self._pairer.oldest_incomplete()
        if oldest is not None:
            stamp, missing = oldest
            if self._incomplete is None or self._incomplete[0] != stamp:
                self._incomplete = (stamp, now)
            self.notice.update(self._incomplete[1], lambda waited: (
                f"waiting for {', '.join(topic.name for topic in missing)} at "
                f"t = {stamp / 1e9:g} s: {no_answer(self._node, missing, waited)}"), now)
            return
        self._incomplete = None
        if self._pairer.last_completed is None:  # nothing received yet
            slots = self._pairer.slots
            self.notice.update(self._started, lambda waited: (
                f"waiting for the first {', '.join(topic.name for topic in slots)}: "
                f"{no_answer(self._node, slots, waited)}"), now)
            return
        self.notice.update(None, str, now)
