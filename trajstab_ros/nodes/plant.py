"""The plant node: integrates the rigid body under the latest commands.

Subscribes ``control/force`` (WrenchStamped, world) and ``control/torque`` (WrenchStamped,
body); publishes ``plant/pose``, ``plant/twist`` (angular velocity in world), ``/clock`` and
``/diagnostics``. Stamps are t_k = k·dt_ns (integer ns), so the graph is deterministic.

Modes (parameter ``mode``, read-only):
- lockstep: publish the state at t_k, wait until every expected command carrying stamp t_k
  has arrived, then step [t_k, t_k+dt] under zero-order hold and publish t_{k+1}, directly
  from the callback that completed the set. If a command is missing after
  ``command_timeout`` wall seconds (steady clock, not ROS time), step with the last one
  held and report ERROR on /diagnostics. t_0 is published once control/force (and
  control/torque if ``expect_torque``) have a publisher and plant/pose and plant/twist have
  ``wait_for_subscribers`` subscriptions.
- realtime: publish t_0 at once, then step dt on a wall timer at ``rate`` Hz with the
  latest commands (zero-order hold; rate = 1/dt runs at wall-clock speed); command latency
  and ticks whose command was not yet answered (missed deadlines) are measured and
  reported every second.

With ``duration`` > 0 the run ends at t_N = duration: once the commands answering t_N have
arrived (or timed out) the plant stops, ``finished`` becomes true and ``done`` completes
(main() then exits 0).
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg

from trajstab_ros.core import parameters as schema
from trajstab_ros.core import plant as rigid_body
from trajstab_ros.core.config import PlantConfig
from trajstab_ros.nodes import qos
from trajstab_ros.nodes.conversions import (
    InvalidMessage,
    force_from_msg,
    measurement_to_msgs,
    ns_to_stamp,
    stamp_to_ns,
    torque_from_msg,
)
from trajstab_ros.nodes.diagnostics import ERROR, OK, WARN, DiagnosticsReporter
from trajstab_ros.nodes.params import NodeParameters, describe
from trajstab_ros.nodes.runner import run_node

FORCE = "force"
TORQUE = "torque"
# Wall period (s) of the lockstep watchdog: start-up gating and command timeouts.
WATCHDOG_PERIOD = 0.01
# Wall period (s) of the realtime timing report.
REALTIME_REPORT_PERIOD = 1.0
# Realtime: how many recent command latencies PlantStats keeps (for percentiles).
LATENCY_HISTORY = 100_000


@dataclass
class PlantStats:
    """Counters of one run. ``steps``: integration steps done; ``timeouts``: steps taken
    with a held command; ``stale``: commands for another stamp than the awaited one;
    ``invalid``: rejected commands (NaN/inf). Realtime: ``missed`` ticks where the answer
    to the previous state had not arrived; latency (wall s) from publishing a state to
    receiving a command for it; ``latencies`` keeps the most recent ones (for percentiles)."""

    steps: int = 0
    timeouts: int = 0
    stale: int = 0
    invalid: int = 0
    missed: int = 0
    latency_sum: float = 0.0
    latency_max: float = 0.0
    latency_count: int = 0
    latencies: deque[float] = field(default_factory=lambda: deque(maxlen=LATENCY_HISTORY))


class PlantNode(Node):
    """Rigid-body plant in lockstep or realtime mode (see module docstring)."""

    def __init__(self, node_name: str = "plant", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._node_parameters = NodeParameters(self, schema.PLANT, on_change=self._on_config)
        self._config: PlantConfig = self._node_parameters.config
        self._state = self._config.initial_state
        self._k = 0
        self._force = np.zeros(3)
        self._torque = np.zeros(3)
        self._received: set[str] = set()
        self._waiting = False  # lockstep: t_k published, commands outstanding
        self._published_at = 0.0  # wall (monotonic) time t_k was published
        self._publish_times: deque[tuple[int, float]] = deque(maxlen=256)  # realtime
        self._answered_stamp = -1  # realtime: newest stamp a force answered
        self.stats = PlantStats()
        self.finished = False
        self.exit_code = 0
        self.done = Future()

        self._pose_pub = self.create_publisher(PoseStamped, "plant/pose", qos.CHAIN_PUBLISHER)
        self._twist_pub = self.create_publisher(TwistStamped, "plant/twist",
                                                qos.CHAIN_PUBLISHER)
        self._clock_pub = self.create_publisher(ClockMsg, "/clock", qos.CLOCK)
        self.diagnostics = DiagnosticsReporter(self)
        self.create_subscription(WrenchStamped, "control/force", self._on_force,
                                 qos.CHAIN_SUBSCRIPTION)
        self.create_subscription(WrenchStamped, "control/torque", self._on_torque,
                                 qos.CHAIN_SUBSCRIPTION)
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
        return rigid_body.stamp_ns(self._k, self._config.dt_ns)

    @property
    def state(self) -> rigid_body.RigidBodyState:
        return self._state

    @property
    def started(self) -> bool:
        return self._k > 0 or self._waiting or self.finished

    # ------------------------------------------------------------------ parameters

    def _on_config(self, config: PlantConfig) -> None:
        """New mass/inertia/timeout/duration: used from the next step on."""
        self._config = config
        if self._config.steps and self._k >= self._config.steps and not self._waiting:
            self._finish()

    # ------------------------------------------------------------------ commands

    def _expected(self) -> tuple[str, ...]:
        return (FORCE, TORQUE) if self._config.expect_torque else (FORCE,)

    def _on_force(self, msg: WrenchStamped) -> None:
        self._on_command(FORCE, msg)

    def _on_torque(self, msg: WrenchStamped) -> None:
        self._on_command(TORQUE, msg)

    def _on_command(self, kind: str, msg: WrenchStamped) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        try:
            value = force_from_msg(msg) if kind == FORCE else torque_from_msg(msg)
        except InvalidMessage as error:
            # Never integrate it: hold the last valid command (the step still happens).
            self.stats.invalid += 1
            self.diagnostics.report(f"invalid_{kind}", ERROR,
                                    f"rejected control/{kind}: {error}; holding last command",
                                    {"stamp_ns": stamp}, stamp_ns=stamp)
            value = None
        if self._config.mode == "realtime":
            self._on_realtime_command(kind, stamp, value)
            return
        if not self._waiting or stamp != self.stamp_ns or kind in self._received:
            self.stats.stale += 1
            return
        if value is not None:
            if kind == FORCE:
                self._force = value
            else:
                self._torque = value
        self._received.add(kind)
        if all(name in self._received for name in self._expected()):
            self.diagnostics.clear("command_timeout", stamp_ns=stamp)
            self._advance()

    # ------------------------------------------------------------------ lockstep

    def _ready(self) -> bool:
        """Start-up gate of t_0 (see module docstring)."""
        if self.count_publishers(self.resolve_topic_name("control/force")) < 1:
            return False
        if self._config.expect_torque and \
                self.count_publishers(self.resolve_topic_name("control/torque")) < 1:
            return False
        wanted = self._config.wait_for_subscribers
        return (self._pose_pub.get_subscription_count() >= wanted
                and self._twist_pub.get_subscription_count() >= wanted)

    def _on_watchdog(self) -> None:
        if self.finished:
            return
        if not self.started:
            if self._ready():
                self._publish_state()
            return
        waited = time.monotonic() - self._published_at
        if self._waiting and waited > self._config.command_timeout:
            missing = [name for name in self._expected() if name not in self._received]
            self.stats.timeouts += 1
            self.diagnostics.report(
                "command_timeout", ERROR,
                f"no control/{' or control/'.join(missing)} for t = "
                f"{rigid_body.seconds(self.stamp_ns):.6f} s after {waited:.3f} s wall; "
                "stepping with the last command held",
                {"missing": ",".join(missing), "timeouts": self.stats.timeouts},
                stamp_ns=self.stamp_ns)
            self._advance()

    def _advance(self) -> None:
        """All commands for t_k are in (or timed out): step, then publish t_{k+1}."""
        self._waiting = False
        if self._config.steps and self._k >= self._config.steps:
            self._finish()
            return
        if not self._integrate():
            return
        self._publish_state()

    # ------------------------------------------------------------------ realtime

    def _on_realtime_command(self, kind: str, stamp: int, value: np.ndarray | None) -> None:
        if value is not None:
            if kind == FORCE:
                self._force = value
            else:
                self._torque = value
        if kind != FORCE or stamp <= self._answered_stamp:
            return
        self._answered_stamp = stamp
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
        if self._answered_stamp < self.stamp_ns:
            self.stats.missed += 1  # stepping with a command computed for an older state
        if self._config.steps and self._k >= self._config.steps:
            self._finish()
            return
        if self._integrate():
            self._publish_state()

    def _report_realtime(self) -> None:
        count = self.stats.latency_count
        mean = self.stats.latency_sum / count if count else math.nan
        values = {"steps": self.stats.steps, "missed": self.stats.missed,
                  "latency_mean_s": mean, "latency_max_s": self.stats.latency_max}
        if self.stats.missed:
            self.diagnostics.report("realtime", WARN, "commands missed their deadline",
                                    values, stamp_ns=self.stamp_ns)
        else:
            self.diagnostics.report("realtime", OK, "on time", values, stamp_ns=self.stamp_ns)

    # ------------------------------------------------------------------ both modes

    def _integrate(self) -> bool:
        """One zero-order-hold step; False (and the run ends) if the state is not finite."""
        config = self._config
        state = rigid_body.step(self._state, config.params, self._force, self._torque,
                                config.dt)
        if not all(np.all(np.isfinite(x)) for x in (state.position, state.velocity,
                                                     state.quaternion,
                                                     state.angular_velocity)):
            self.diagnostics.report("diverged", ERROR,
                                    f"state not finite after t = "
                                    f"{rigid_body.seconds(self.stamp_ns):.6f} s; stopped",
                                    stamp_ns=self.stamp_ns)
            self.exit_code = 1
            self._finish()
            return False
        self._state = state
        self._k += 1
        self.stats.steps += 1
        return True

    def _publish_state(self) -> None:
        t_ns = self.stamp_ns
        pose, twist = measurement_to_msgs(rigid_body.measure(self._state), t_ns,
                                          self._config.frame_id)
        self._received.clear()
        self._waiting = self._config.mode == "lockstep"
        self._published_at = time.monotonic()
        if not self._waiting:
            self._publish_times.append((t_ns, self._published_at))
        self._pose_pub.publish(pose)
        self._twist_pub.publish(twist)
        self._clock_pub.publish(ClockMsg(clock=ns_to_stamp(t_ns)))

    def _finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        self._waiting = False
        self._timer.cancel()
        self.get_logger().info(
            f"finished at t = {rigid_body.seconds(self.stamp_ns):g} s after "
            f"{self.stats.steps} steps ({self.stats.timeouts} with a held command)")
        if not self.done.done():
            self.done.set_result(self.exit_code)


def main(args: list[str] | None = None) -> int:
    """``plant`` executable."""
    return run_node("plant", "Rigid-body plant (lockstep or realtime) of trajstab_ros.",
                    PlantNode, args,
                    parameters_help=describe(schema.PLANT))


if __name__ == "__main__":
    raise SystemExit(main())
