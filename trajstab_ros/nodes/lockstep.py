"""Lockstep pairing: join messages from several topics that answer the same state stamp.

Every controller answers each plant stamp t_k exactly once. Its inputs arrive on separate
topics in any order; ``StampPairer`` completes a set when every input slot holds a message
with the identical stamp (integer nanoseconds), and never completes the same or an older
stamp again (a state the plant re-sent for a late joiner is a duplicate, not a new step).
``OutputGate`` holds a (re)started node's first answer until its outputs are matched.
``Outbox`` sends on keep-all publishers and keeps what a lagging reader holds back.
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


@dataclass
class PairingStats:
    """Counters for diagnostics: completed sets, ignored stale/duplicate inputs, and
    incomplete sets given up because a newer stamp completed first or the buffer was full."""

    completed: int = 0
    stale: int = 0
    duplicate: int = 0
    abandoned: int = 0


class StampPairer:
    """Pairs inputs by identical stamp.

    ``slots`` name the inputs (e.g. ``("pose", "twist")``). ``add(slot, stamp_ns, msg)``
    returns ``{slot: msg}`` when that call completes the set for ``stamp_ns``, else None.
    At most ``max_pending`` incomplete stamps are buffered (oldest given up first): a memory
    guard, not a flow limit. It must exceed any burst a subscriber can see: an executor
    drains one subscription's queue before the next, so a fast replay (a player at rate 20)
    delivers hundreds of poses before the first twist (a bound of 100 lost all but the
    last 100 states).
    """

    def __init__(self, slots: Sequence[str], max_pending: int = 100_000) -> None:
        if not slots:
            raise ValueError("StampPairer needs at least one slot")
        self.slots: tuple[str, ...] = tuple(slots)
        self._slot_count = len(self.slots)
        self.max_pending = max_pending
        self.last_completed: int | None = None
        self.stats = PairingStats()
        self._pending: dict[int, dict[str, Any]] = {}

    def add(self, slot: str, stamp_ns: int, msg: Any) -> dict[str, Any] | None:
        """Store ``msg`` for ``slot`` at ``stamp_ns``; the complete set if this finishes it."""
        if slot not in self.slots:
            raise KeyError(f"unknown slot {slot!r}; expected one of {self.slots}")
        if self.last_completed is not None and stamp_ns <= self.last_completed:
            self.stats.stale += 1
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

    @property
    def pending(self) -> int:
        """Number of stamps with some but not all inputs."""
        return len(self._pending)

    def reset(self) -> None:
        """Forget all history (e.g. after the plant restarted at t = 0)."""
        self._pending.clear()
        self.last_completed = None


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

    @property
    def empty(self) -> bool:
        return not self._queue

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
                 problem_key: str) -> None:
        self.pairer = StampPairer(inputs)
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
