"""The plant node: integrates the rigid body under the latest commands.

Subscribes ``control/force`` (WrenchStamped, world) and ``control/torque`` (WrenchStamped,
body); publishes, for each state t_k, ``/clock`` then ``plant/pose`` and ``plant/twist``
(angular velocity in world), and ``/diagnostics``; with ``publish_odometry`` also
``plant/odometry`` (nav_msgs/Odometry: pose in ``frame_id``, twist in the body frame
``base_link``; without it no publisher exists, so the step costs nothing more). Stamps are
t_k = k·dt_ns (integer ns), so the graph is deterministic.

Modes (parameter ``mode``, read-only):
- lockstep: publish the state at t_k, wait until every expected command carrying stamp t_k
  has arrived, then step [t_k, t_k+dt] under zero-order hold and publish t_{k+1}, directly
  from the callback that completed the set. If a command is missing after
  ``command_timeout`` wall seconds (steady clock, not ROS time), step with the last one
  held and report ERROR on /diagnostics. t_0 is published once control/force (and
  control/torque if ``expect_torque``) have a publisher and plant/pose and plant/twist have
  ``wait_for_subscribers`` subscriptions. While it waits for the commands of t_k (t_0
  too), it sends t_k again, the same bytes, every ``RESEND_PERIOD`` and at once when a new
  subscription on plant/pose or plant/twist matches (a late or restarted node: the chain
  is volatile, so it missed t_k). A node that has answered t_k answers it again with the
  same bytes (``nodes.lockstep``), so the re-send travels down the chain to whichever
  reader missed a message; every reader drops a stamp it already has. Waiting longer than
  ``WAIT_NOTICE_AFTER`` for a start condition or a command is named in a log line and a
  WARN ``waiting`` on /diagnostics (``nodes.lockstep.WaitNotice``). A publisher that cannot
  take the state because a reader
  lags (``nodes.lockstep.Outbox``) holds the step until it can, and the command timeout
  counts from when the state went out.
- realtime: publish t_0 at once, then step dt on a wall timer at ``rate`` Hz with the
  latest commands (zero-order hold; rate = 1/dt runs at wall-clock speed); command latency
  and ticks whose command was not yet answered (missed deadlines) are measured and
  reported every second. Stale commands are detected by their stamps: a command whose
  stamp lags the current state by more than ``command_timeout`` (wall s at ``rate``) is
  reported ERROR (and held, there is nothing newer); one older than the newest already
  applied, or for a state not yet published, is ignored.

Faults (``core.validation``; each reported on /diagnostics and logged once per episode,
cleared with one OK report when it ends):
- a command that is not finite or beyond ``max_force`` / ``max_torque`` never reaches the
  integrator: the last valid one (``invalid_command`` = hold) or zero is integrated instead;
- a command missing after ``command_timeout`` (lockstep): the last one is held, the plant
  keeps stepping at that pace, and resumes at full speed when the controller answers again
  (a restarted controller gets the state the plant waits on by the re-send above, or the
  next one);
- the state leaving the envelope (``envelope_position``, ``envelope_speed``,
  ``envelope_angular_rate``): that state is not published, the plant stops, ``failure``
  says why and ``exit_code`` is 1 (main() exits 1). An initial state outside the envelope
  is a configuration error (exit 2), and so is, at run time, an envelope that excludes the
  current state (rejected with the reason).

With ``duration`` > 0 the run ends at t_N = duration: once the commands answering t_N have
arrived (or timed out) the plant stops, ``finished`` becomes true and ``done`` completes
(main() then exits 0).
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future

from trajstab_ros.contract import codec, ports, topics
from trajstab_ros.contract.codec import InvalidMessage
from trajstab_ros.core import plant as rigid_body
from trajstab_ros.core import schema
from trajstab_ros.core.config import ConfigError, PlantConfig
from trajstab_ros.core.validation import (
    FORCE,
    HOLD,
    TORQUE,
    CommandGate,
    Divergence,
    check_envelope,
    divergence_message,
)
from trajstab_ros.nodes.diagnostics import ERROR, OK, WARN, DiagnosticsReporter
from trajstab_ros.nodes.lockstep import Outbox, WaitNotice, no_answer
from trajstab_ros.nodes.parameters import NodeParameters, describe
from trajstab_ros.nodes.runner import run_node

COMMAND_TOPICS = {FORCE: topics.FORCE, TORQUE: topics.TORQUE}
_INVALID = {FORCE: f"invalid_{FORCE}", TORQUE: f"invalid_{TORQUE}"}  # diagnostics keys

# child_frame_id of plant/odometry: the body frame, by its ROS name (REP 105).
ODOMETRY_CHILD_FRAME = "base_link"
# Wall period (s) of the lockstep watchdog: start-up gating, re-sends, command timeouts.
WATCHDOG_PERIOD = 0.01
# Lockstep: wall s without every command of t_k after which the plant sends t_k again (and
# again each period). A chain message can be lost for good only at a start or restart: a
# node published it before the reader's subscription matched (volatile chain; discovery is
# per endpoint and per process, so no start-up gate can rule it out). The re-send, answered
# again down the chain, recovers it. A healthy step answers in µs to ms, so a run on a busy
# machine re-sends rarely (and a duplicate costs only a dropped message); a lost message
# costs at most this, well inside command_timeout's default (1 s).
RESEND_PERIOD = 0.5
# Wall period (s) of the realtime timing report.
REALTIME_REPORT_PERIOD = 1.0
# Realtime: how many recent command latencies PlantStats keeps (for percentiles).
LATENCY_HISTORY = 100_000


class _HotConfig(NamedTuple):
    """What every command and step reads of the config, derived once per config (the
    config's ``steps`` is a property that divides, ``mode`` a string compare)."""

    steps: int
    lockstep: bool
    expected: tuple[str, ...]  # the command kinds each step waits for

    @classmethod
    def of(cls, config: PlantConfig) -> _HotConfig:
        return cls(config.steps, config.mode == "lockstep",
                   (FORCE, TORQUE) if config.expect_torque else (FORCE,))


@dataclass
class PlantStats:
    """Counters of one run. ``steps``: integration steps done; ``timeouts``: steps taken
    with a held command; ``stale``: commands for another stamp than the awaited one
    (lockstep) or older than the newest applied (realtime); ``invalid``: rejected commands
    (not finite or beyond the limits); ``resent``: states sent again while the plant waited
    for their commands (a subscription matched, or RESEND_PERIOD passed). Realtime:
    ``missed`` ticks where
    the previous state was still held back by a lagging reader or the answer
    to the previous state had not arrived; latency (wall s) from publishing a state to
    receiving a command for it; ``latencies`` keeps the most recent ones (for percentiles)."""

    steps: int = 0
    ticks: int = 0  # realtime: timer ticks (a tick a lagging reader holds back steps not)
    timeouts: int = 0
    stale: int = 0
    invalid: int = 0
    resent: int = 0
    missed: int = 0
    latency_sum: float = 0.0
    latency_max: float = 0.0
    latency_count: int = 0
    latencies: deque[float] = field(default_factory=lambda: deque(maxlen=LATENCY_HISTORY))


class PlantNode(Node):
    """Rigid-body plant in lockstep or realtime mode (see module docstring)."""

    def __init__(self, node_name: str = "plant", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._state: rigid_body.RigidBodyState | None = None  # before the config is checked
        self._node_parameters = NodeParameters(self, schema.PLANT, on_change=self._on_config,
                                               check=self._check_config)
        self._config: PlantConfig = self._node_parameters.config
        self._state = self._config.initial_state
        self._k = 0
        self._t_ns = 0  # stamp of t_k (ns), kept with _k: read on every command
        self._hot = _HotConfig.of(self._config)
        self._gates = {FORCE: CommandGate(FORCE, self._config.max_force,
                                          self._config.invalid_command),
                       TORQUE: CommandGate(TORQUE, self._config.max_torque,
                                           self._config.invalid_command)}
        self._received: set[str] = set()
        self._waiting = False  # lockstep: t_k published, commands outstanding
        self._published_at = 0.0  # wall (monotonic) time t_k went out
        self._resent_at = 0.0  # wall (monotonic) time of the latest re-send
        self._created_at = time.monotonic()  # the start conditions are awaited since
        self._state_cdr: tuple[bytes, bytes] = (b"", b"")  # pose, twist of t_k as sent
        self._matched = (0, 0)  # plant/pose, plant/twist subscriptions at the last watchdog
        self._publish_times: deque[tuple[int, float]] = deque(maxlen=256)  # realtime
        self._newest_stamp = {FORCE: -1, TORQUE: -1}  # realtime: newest applied command
        self.stats = PlantStats()
        self.finished = False
        self.exit_code = 0
        self.failure: str | None = None  # why the run ended early (divergence)
        self.done = Future()

        self._pose_pub = ports.publisher(self, topics.PLANT_POSE)
        self._twist_pub = ports.publisher(self, topics.PLANT_TWIST)
        self._clock_pub = ports.publisher(self, topics.CLOCK_TOPIC)
        self._odometry_pub = (ports.publisher(self, topics.ODOMETRY)
                              if self._node_parameters.values["publish_odometry"] else None)
        self.diagnostics = DiagnosticsReporter(self, self._config.diagnostics_period)
        self.outbox = Outbox(self, self.diagnostics, on_drained=self._on_state_out)
        self.wait_notice = WaitNotice(self, self.diagnostics)
        # Raw (CDR bytes, decoded by contract.codec): no typed message objects on the
        # lockstep chain, the dominant cost of a step otherwise.
        ports.subscription(self, topics.FORCE, self._on_force)
        ports.subscription(self, topics.TORQUE, self._on_torque)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self._config.mode == "lockstep":
            self._timer = self.create_timer(WATCHDOG_PERIOD, self._on_watchdog, clock=steady)
        else:
            self._timer = self.create_timer(1.0 / self._config.rate, self._on_tick,
                                            clock=steady)
            self._report_timer = self.create_timer(REALTIME_REPORT_PERIOD,
                                                   self._report_realtime, clock=steady)
            self._publish_state()
        self.get_logger().info(
            f"{self._config.mode} plant, dt = {self._config.dt:g} s, duration = "
            f"{self._config.duration:g} s" + ("" if self._config.expect_torque else
                                              ", no torque expected"))

    # ------------------------------------------------------------------ public state

    @property
    def step_count(self) -> int:
        """k of the latest published state t_k."""
        return self._k

    @property
    def stamp_ns(self) -> int:
        """Stamp (ns) of the latest published state."""
        return self._t_ns

    @property
    def state(self) -> rigid_body.RigidBodyState:
        return self._state

    @property
    def started(self) -> bool:
        return self._k > 0 or self._waiting or self.finished

    @property
    def applied_force(self) -> tuple[float, float, float]:
        """The force (N, world) the next step integrates."""
        return self._gates[FORCE].applied

    @property
    def applied_torque(self) -> tuple[float, float, float]:
        """The torque (N·m, body) the next step integrates."""
        return self._gates[TORQUE].applied

    # ------------------------------------------------------------------ parameters

    def _check_config(self, config: PlantConfig) -> None:
        """The state (initial, or current once running) must be inside the envelope."""
        state = config.initial_state if self._state is None else self._state
        divergence = check_envelope(state, config.envelope)
        if divergence is not None:
            which = "initial" if self._state is None else "current"
            raise ConfigError(schema.PLANT, divergence.parameter or "initial_rotvec",
                              f"the {which} state is outside the envelope: {divergence}")

    def _on_config(self, config: PlantConfig) -> None:
        """New mass/inertia/limits/timeout/duration: used from the next step on."""
        self._config = config
        self._hot = _HotConfig.of(config)
        self._t_ns = rigid_body.stamp_ns(self._k, config.dt_ns)
        for gate, limit in ((self._gates[FORCE], config.max_force),
                            (self._gates[TORQUE], config.max_torque)):
            gate.reconfigure(limit, config.invalid_command)
        self.diagnostics.throttle = config.diagnostics_period
        if self._hot.steps and self._k >= self._hot.steps and not self._waiting:
            self._finish()

    # ------------------------------------------------------------------ commands

    def _expected(self) -> tuple[str, ...]:
        return self._hot.expected

    def _on_force(self, data: bytes) -> None:
        self._on_command(FORCE, data)

    def _on_torque(self, data: bytes) -> None:
        self._on_command(TORQUE, data)

    def _on_command(self, kind: str, data: bytes) -> None:
        """A control/force or control/torque sample (WrenchStamped CDR bytes)."""
        try:
            msg = codec.decode(COMMAND_TOPICS[kind], data)
        except InvalidMessage as problem:  # not our layout: cannot even read its stamp
            self.stats.invalid += 1
            self.diagnostics.report(f"invalid_{kind}", ERROR, f"ignored: {problem}",
                                    stamp_ns=self.stamp_ns)
            return
        stamp = msg.stamp_ns
        values = codec.force_values_of(msg) if kind == FORCE else codec.torque_values_of(msg)
        if not self._hot.lockstep:
            self._on_realtime_command(kind, stamp, values)
            return
        if not self._waiting or stamp != self._t_ns or kind in self._received:
            self.stats.stale += 1  # late (after a timeout), duplicate, or not ours
            return
        self._offer(kind, stamp, values)
        self._received.add(kind)
        if self._received.issuperset(self._hot.expected):
            if self.diagnostics.is_open("command_timeout"):  # (the message costs otherwise)
                self.diagnostics.clear(
                    "command_timeout", "every command answers in time again",
                    {"timeouts": self.stats.timeouts}, stamp_ns=stamp)
            self._advance()

    def _offer(self, kind: str, stamp: int, values: tuple[float, ...]) -> None:
        """Pass a command through its gate: a rejected one never reaches the integrator."""
        gate = self._gates[kind]
        decision = gate.offer(values)
        key = _INVALID[kind]
        if decision.accepted:
            if self.diagnostics.is_open(key):  # (the message costs otherwise)
                self.diagnostics.clear(key, f"{COMMAND_TOPICS[kind].name} valid again",
                                       {"rejected": gate.rejected}, stamp_ns=stamp)
            return
        self.stats.invalid += 1
        replacement = "the last valid one" if gate.policy == HOLD else "zero"
        self.diagnostics.report(
            key, ERROR, f"rejected {COMMAND_TOPICS[kind].name}: {decision.problem}; integrating "
            f"{replacement} instead",
            {"t": rigid_body.seconds(stamp), "rejected": gate.rejected,
             "invalid_command": gate.policy}, stamp_ns=stamp)

    # ------------------------------------------------------------------ lockstep

    def _ready(self, matched: tuple[int, int]) -> bool:
        """Start-up gate of t_0 (see module docstring); ``matched``: the subscription
        counts of plant/pose and plant/twist."""
        if ports.count_publishers(self, topics.FORCE) < 1:
            return False
        if self._config.expect_torque and ports.count_publishers(self, topics.TORQUE) < 1:
            return False
        return min(matched) >= self._config.wait_for_subscribers

    def _unmet(self, matched: tuple[int, int], waited: float) -> str:
        """What the start-up gate of t_0 still lacks (for the wait notice)."""
        unmet = [f"no publisher of {topic.name} (expected: {topic.publisher})"
                 for topic in (topics.FORCE, topics.TORQUE)
                 if (topic is topics.FORCE or self._config.expect_torque)
                 and ports.count_publishers(self, topic) < 1]
        needed = self._config.wait_for_subscribers
        unmet += [f"{topic.name} has {count} of {needed} subscriptions "
                  f"(wait_for_subscribers)"
                  for topic, count in zip((topics.PLANT_POSE, topics.PLANT_TWIST), matched,
                                          strict=True)
                  if count < needed]
        return (f"waiting to publish t = 0 s for {waited:.1f} s: "
                f"{'; '.join(unmet) or 'the start conditions were just met'}")

    def _missing(self, waited: float) -> str:
        """Which commands of t_k are missing and who should send them (the wait notice)."""
        missing = [COMMAND_TOPICS[kind] for kind in self._expected()
                   if kind not in self._received]
        return (f"waiting for {', '.join(topic.name for topic in missing)} at "
                f"t = {rigid_body.seconds(self.stamp_ns):g} s: "
                f"{no_answer(self, missing, waited)} (states re-sent so far: "
                f"{self.stats.resent})")

    def _on_watchdog(self) -> None:
        if self.finished:
            return
        matched = (self._pose_pub.get_subscription_count(),
                   self._twist_pub.get_subscription_count())
        joined = matched[0] > self._matched[0] or matched[1] > self._matched[1]
        self._matched = matched
        now = time.monotonic()
        if not self.started:
            if self._ready(matched):
                self.wait_notice.clear("the start conditions are met: publishing t = 0 s")
                self._publish_state()
            else:
                self.wait_notice.update(self._created_at,
                                        lambda waited: self._unmet(matched, waited), now)
            return
        if not self.outbox.empty:
            return  # t_k is not out yet (backpressure, reported): no command can be late
        if self._waiting:
            # Re-send t_k: at once to a new subscription, else every RESEND_PERIOD.
            if joined or now - max(self._published_at, self._resent_at) >= RESEND_PERIOD:
                self._resend_state()
            self.wait_notice.update(self._published_at, self._missing, now)
        elif self.wait_notice.active:
            self.wait_notice.clear()
        waited = now - self._published_at
        timeout = self._config.command_timeout
        # t_0 waits as long as it takes: its answers come once every node's outputs are
        # matched (their wait_for_subscribers), which on a loaded machine can take longer
        # than a command timeout; holding a command at t_0 would only step a run that is
        # still starting.
        if self._waiting and self._k > 0 and waited > timeout:
            missing = [name for name in self._expected() if name not in self._received]
            self.stats.timeouts += 1
            # One message per episode (the stamp and counts are in the values), so a dead
            # controller makes one log line, not one per held step.
            self.diagnostics.report(
                "command_timeout", ERROR,
                f"no {' or '.join(COMMAND_TOPICS[name].name for name in missing)} within "
                f"command_timeout = "
                f"{timeout:g} s; stepping with the last command held",
                {"missing": ",".join(missing), "t": rigid_body.seconds(self.stamp_ns),
                 "waited_s": waited, "timeouts": self.stats.timeouts},
                stamp_ns=self.stamp_ns)
            self._advance()

    def _advance(self) -> None:
        """All commands for t_k are in (or timed out): step, then publish t_{k+1}."""
        self._waiting = False
        if self._hot.steps and self._k >= self._hot.steps:
            self._finish()
            return
        if not self._integrate():
            return
        self._publish_state()

    # ------------------------------------------------------------------ realtime

    def _on_realtime_command(self, kind: str, stamp: int, values: tuple[float, ...]
                             ) -> None:
        # Out of order (older than the newest applied) or for a state not yet published:
        # applying it would step with a command computed for the wrong state.
        if stamp <= self._newest_stamp[kind] or stamp > self.stamp_ns:
            self.stats.stale += 1
            return
        self._newest_stamp[kind] = stamp
        self._offer(kind, stamp, values)
        if kind != FORCE:
            return
        for published_stamp, published_at in reversed(self._publish_times):
            if published_stamp == stamp:
                latency = time.monotonic() - published_at
                self.stats.latency_sum += latency
                self.stats.latency_count += 1
                self.stats.latencies.append(latency)
                self.stats.latency_max = max(self.stats.latency_max, latency)
                break

    def _on_tick(self) -> None:
        if self.finished:
            return
        self.stats.ticks += 1
        if not self.outbox.empty:
            self.stats.missed += 1  # a lagging reader still holds the last state back
            return
        if self._newest_stamp[FORCE] < self.stamp_ns:
            self.stats.missed += 1  # stepping with a command computed for an older state
        self._check_staleness()
        if self._hot.steps and self._k >= self._hot.steps:
            self._finish()
            return
        if self._integrate():
            self._publish_state()

    def _check_staleness(self) -> None:
        """Realtime: ERROR while the newest command of a kind answers a state older than
        command_timeout (its stamp lag in steps, at ``rate`` steps per wall second)."""
        config = self._config
        stale = []
        for kind in self._expected():
            newest = self._newest_stamp[kind]
            # States published since the one it answers (since t_0 if none arrived yet).
            lag_steps = self._k - newest // config.dt_ns if newest >= 0 else self._k
            age = lag_steps / config.rate
            if age > config.command_timeout:
                stale.append((kind, newest, age))
        if not stale:
            self.diagnostics.clear("stale_command", "commands are current again",
                                   stamp_ns=self.stamp_ns)
            return
        kinds = " and ".join(COMMAND_TOPICS[kind].name for kind, _, _ in stale)
        self.diagnostics.report(
            "stale_command", ERROR,
            f"{kinds} older than command_timeout = {config.command_timeout:g} s "
            "(by its stamp); holding the last command",
            {f"{kind}_age_s": age for kind, _, age in stale}
            | {f"{kind}_stamp_ns": newest for kind, newest, _ in stale},
            stamp_ns=self.stamp_ns)

    def _report_realtime(self) -> None:
        count = self.stats.latency_count
        values: dict[str, object] = {"steps": self.stats.steps, "missed": self.stats.missed}
        if count:  # no NaN on /diagnostics either: without latencies there is no mean
            values |= {"latency_mean_s": self.stats.latency_sum / count,
                       "latency_max_s": self.stats.latency_max}
        if self.stats.missed:
            self.diagnostics.report("realtime", WARN, "commands missed their deadline",
                                    values, stamp_ns=self.stamp_ns)
        else:
            self.diagnostics.report("realtime", OK, "on time", values, stamp_ns=self.stamp_ns)

    # ------------------------------------------------------------------ both modes

    def _integrate(self) -> bool:
        """One zero-order-hold step under the gated commands; False (and the run ends,
        exit code 1) if the new state is outside the envelope: it is never published."""
        config = self._config
        try:
            state = rigid_body.step(self._state, config.params, self._gates[FORCE].applied,
                                    self._gates[TORQUE].applied, config.dt)
        except ArithmeticError as error:  # overflow inside the integrator
            self._diverge(self._t_next(), f"the integrator failed ({error})")
            return False
        divergence = check_envelope(state, config.envelope)
        if divergence is not None:
            self._diverge(self._t_next(), str(divergence), divergence)
            return False
        self._state = state
        self._k += 1
        self._t_ns = rigid_body.stamp_ns(self._k, config.dt_ns)
        self.stats.steps += 1
        return True

    def _t_next(self) -> float:
        """t_{k+1} in s (what a failed step would have reached)."""
        return rigid_body.seconds(rigid_body.stamp_ns(self._k + 1, self._config.dt_ns))

    def _diverge(self, t: float, reason: str, divergence: Divergence | None = None) -> None:
        self.failure = (divergence_message(t, divergence) if divergence is not None else
                        f"closed loop diverged at t = {t:.6g} s: {reason}")
        values: dict[str, object] = {"t": t, "steps": self.stats.steps}
        if divergence is not None:
            values |= {"quantity": divergence.quantity, "value": divergence.value,
                       "limit": divergence.limit, "parameter": divergence.parameter}
        self.diagnostics.report("diverged", ERROR, self.failure, values,
                                stamp_ns=self.stamp_ns)
        self.exit_code = 1
        self._finish()

    def _publish_state(self) -> None:
        t_ns = self.stamp_ns
        pose, twist = codec.measurement_to_cdr(rigid_body.measure(self._state), t_ns,
                                               self._config.frame_id)
        self._state_cdr = (pose, twist)
        self._received.clear()
        self._waiting = self._hot.lockstep
        self._published_at = time.monotonic()
        if not self._waiting:
            self._publish_times.append((t_ns, self._published_at))
        # /clock first: a recorder logging in sim time then logs the pose and twist of t_k
        # at t_k (after them it would log them at t_{k-1}).
        samples = [(self._clock_pub, codec.encode_clock(t_ns)), (self._pose_pub, pose),
                   (self._twist_pub, twist)]
        if self._odometry_pub is not None:
            samples.append((self._odometry_pub, self._odometry(t_ns)))
        self.outbox.send(*samples)

    def _odometry(self, t_ns: int) -> bytes:
        """The state t_k as nav_msgs/Odometry CDR (typed message: an opt-in extra)."""
        from nav_msgs.msg import Odometry
        from rclpy.serialization import serialize_message

        state = self._state
        message = Odometry()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(t_ns, codec.NS_PER_S)
        message.header.frame_id = self._config.frame_id
        message.child_frame_id = ODOMETRY_CHILD_FRAME
        pose = message.pose.pose
        pose.position.x, pose.position.y, pose.position.z = state.position
        (pose.orientation.x, pose.orientation.y, pose.orientation.z,
         pose.orientation.w) = state.quaternion
        linear, angular = rigid_body.body_twist(state)
        twist = message.twist.twist
        twist.linear.x, twist.linear.y, twist.linear.z = linear
        twist.angular.x, twist.angular.y, twist.angular.z = angular
        return serialize_message(message)

    def _on_state_out(self) -> None:
        """A state held back by a lagging reader went out: its commands are due from now."""
        self._published_at = time.monotonic()

    def _resend_state(self) -> None:
        """The plant waits for the commands of t_k: send t_k again, the same bytes, so a
        node that (re)started after t_k went out, or missed an answer to it, can answer it
        (readers that have t_k drop it by its stamp; a node that answered it re-sends its
        answer, which the readers that have it drop too)."""
        self.stats.resent += 1
        self._resent_at = time.monotonic()
        pose, twist = self._state_cdr
        self.outbox.send((self._pose_pub, pose), (self._twist_pub, twist))

    def _finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        self._waiting = False
        self._timer.cancel()
        self.wait_notice.clear()
        summary = (f"at t = {rigid_body.seconds(self.stamp_ns):g} s after {self.stats.steps} "
                   f"steps ({self.stats.timeouts} with a held command, "
                   f"{self.stats.invalid} commands rejected)")
        if self.failure is None:
            self.get_logger().info(f"finished {summary}")
        else:
            self.get_logger().error(f"stopped {summary}")
        if not self.done.done():
            self.done.set_result(self.exit_code)

    def flush(self, timeout: float = 1.0) -> None:
        """Wait (at most ``timeout`` wall s per publisher) until the subscribers have
        acknowledged the last state and reports: called before the process exits, so a
        recorder in another process gets everything up to the end."""
        from rclpy.duration import Duration

        wait = Duration(nanoseconds=int(timeout * 1e9))
        for publisher in (self._pose_pub, self._twist_pub, self._clock_pub):
            publisher.wait_for_all_acked(wait)
        self.diagnostics.wait_for_delivery(timeout)


def main(args: list[str] | None = None) -> int:
    """``plant`` executable."""
    return run_node("plant", "Rigid-body plant (lockstep or realtime) of trajstab_ros.",
                    PlantNode, args,
                    parameters_help=describe(schema.PLANT))


if __name__ == "__main__":
    from trajstab_ros.nodes.teardown import exit_now

    exit_now(main())
