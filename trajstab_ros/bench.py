"""``trajstab bench``: how fast the ROS graph runs, against the middleware floor and the
monolithic loop, and what recording costs (issue 7). Q2 preset, 1 kHz, unless stated.

Cases (JSON field names):
- ``monolithic_steps_per_s``: ``core.reference.run_discrete``, no ROS.
- ``floor_steps_per_s``: the same topic graph (same message types, QoS, fan-out, lockstep
  pairing by stamp) with bare nodes that compute nothing: the cost of the middleware alone.
- ``lockstep_inprocess_steps_per_s``: the four real nodes in one process, one executor.
- ``lockstep_multiprocess_steps_per_s``: the four console scripts as four processes
  (``--params-file config/q2.yaml`` plus ``-p`` overrides); timed from the plant/pose
  stamps received here (the plant waits for this listener too, so none is missed).
- ``recording_overhead``: wall time of the in-process run with a Recorder on every
  contract topic divided by the same run without (same round, same steps).
- ``realtime_latency_p99_ms``, ``realtime_missed_deadline_ratio``: the plant in realtime
  mode at 500 Hz (dt = 2 ms, so simulated time = wall time), the three controllers as
  processes; the plant runs in this process so the measurement window excludes start-up.
  Latency: from publishing the state t_k to the arrival at the plant of the force for t_k;
  missed: share of ticks stepped with a force not computed for the previous state.
- ``bag_write_msgs_per_s``: ``BagWriter.write`` of the chain's serialized messages.
- ``floor_over_inprocess``, ``monolithic_over_inprocess``: ratios, taken per round (both
  runs close in time on a shared machine) and reported as the median over rounds.
The in-process cases run under each executor tried (EventsExecutor, which the node
executables use and which the top-level fields report, and SingleThreadedExecutor);
results are under ``executors``.

Each case runs ``--repeats`` times, round-robin (round r runs every case once), so slow
phases of a shared machine hit all cases alike. Printed: a table of medians; written: JSON
(``--out``, default ``runs/bench.json``). ``--quick``: every case briefly (smoke test).

DDS hygiene: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST is set before rclpy initialises;
the domain is ``--domain-id``, else $ROS_DOMAIN_ID, else a random one in 201..230; the
multi-process cases use the next two domains (one each).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

# Before anything imports rclpy (and Fast DDS reads it): discovery stays on this host.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

SCENARIO = "q2"
REALTIME_RATE = 500.0  # Hz
EVENTS = "EventsExecutor"
SINGLE_THREADED = "SingleThreadedExecutor"
EXECUTORS = (EVENTS, SINGLE_THREADED)
CASES = ("monolithic", "floor", "inprocess", "recording", "multiprocess", "realtime", "bag")
# Valid DDS domain ids are 0..232; 0 (everyone's default) is never picked.
_MAX_DOMAIN_ID = 232


class BenchError(RuntimeError):
    """A benchmark case could not run (the message says which and why)."""


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Metric:
    """One reported figure: JSON field name, unit, and the issue's goal (None: none)."""

    name: str
    unit: str
    goal: float | None = None
    higher_is_better: bool = True

    def meets(self, value: float) -> bool | None:
        if self.goal is None or not math.isfinite(value):
            return None
        return value >= self.goal if self.higher_is_better else value <= self.goal


METRICS: tuple[Metric, ...] = (
    Metric("monolithic_steps_per_s", "steps/s"),
    Metric("floor_steps_per_s", "steps/s"),
    Metric("lockstep_inprocess_steps_per_s", "steps/s", 3000.0),
    Metric("lockstep_multiprocess_steps_per_s", "steps/s", 1500.0),
    Metric("recording_overhead", "x", 1.15, higher_is_better=False),
    Metric("realtime_latency_p99_ms", "ms", 2.0, higher_is_better=False),
    Metric("realtime_missed_deadline_ratio", "", 0.001, higher_is_better=False),
    Metric("bag_write_msgs_per_s", "msgs/s", 100_000.0),
    Metric("floor_over_inprocess", "x", 1.25, higher_is_better=False),
    Metric("monolithic_over_inprocess", "x"),
)
METRIC_NAMES = tuple(metric.name for metric in METRICS)
#: Informational figures (EventsExecutor): the floor with serialized messages only (no
#: Python message objects: what a raw-CDR node design could approach), and the in-process
#: run with the recorder.
INFO_METRICS: tuple[Metric, ...] = (
    Metric("floor_raw_steps_per_s", "steps/s"),
    Metric("recording_steps_per_s", "steps/s"),
    Metric("realtime_latency_median_ms", "ms"),
)
#: Figures measured per executor (in-process cases).
PER_EXECUTOR = ("floor_steps_per_s", "lockstep_inprocess_steps_per_s", "floor_over_inprocess")


@dataclass(frozen=True)
class Sizes:
    """How long each case runs. Step counts are lockstep steps (1 ms simulated each)."""

    monolithic_duration: float  # s simulated
    floor_steps: Mapping[str, int]  # per executor
    inprocess_steps: Mapping[str, int]  # per executor; recording uses the EventsExecutor's
    multiprocess_steps: int
    realtime_warmup: float  # s wall, before the measurement window
    realtime_window: float  # s wall
    bag_messages: int


FULL = Sizes(monolithic_duration=5.0,
             floor_steps={EVENTS: 6000, SINGLE_THREADED: 1500},
             inprocess_steps={EVENTS: 4000, SINGLE_THREADED: 1000},
             multiprocess_steps=4000, realtime_warmup=1.0, realtime_window=8.0,
             bag_messages=200_000)
QUICK = Sizes(monolithic_duration=0.2,
              floor_steps={EVENTS: 200, SINGLE_THREADED: 100},
              inprocess_steps={EVENTS: 200, SINGLE_THREADED: 100},
              multiprocess_steps=200, realtime_warmup=0.3, realtime_window=1.0,
              bag_messages=5_000)


@dataclass
class Samples:
    """Per-round values of every figure (key: metric name, or ``<executor>/<metric>``)."""

    values: dict[str, list[float]] = field(default_factory=dict)

    def add(self, key: str, value: float) -> None:
        self.values.setdefault(key, []).append(float(value))

    def last(self, key: str) -> float | None:
        series = self.values.get(key)
        return series[-1] if series else None

    def median(self, key: str) -> float:
        series = self.values.get(key)
        return statistics.median(series) if series else math.nan


# --------------------------------------------------------------------------- environment


def _context(domain_id: int):
    """A fresh rclpy Context initialised on ``domain_id`` (shut down by the caller)."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    return context


def _executor(name: str, context):
    if name == EVENTS:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def default_domain_id() -> int:
    """$ROS_DOMAIN_ID if set, else a random domain in 201..230."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if text:
        try:
            return int(text)
        except ValueError:
            raise BenchError(f"ROS_DOMAIN_ID must be an integer, got '{text}'") from None
    return random.randint(201, 230)


def domain_after(domain_id: int, offset: int) -> int:
    """The ``offset``-th domain after ``domain_id`` (wrapping within 1..232)."""
    return (domain_id - 1 + offset) % _MAX_DOMAIN_ID + 1


def node_command(executable: str) -> list[str]:
    """How to start a node executable: the console script beside this interpreter (the
    venv's bin dir), else on PATH, else ``python -m trajstab_ros.nodes.<name>``."""
    beside = Path(sys.executable).parent / executable
    if beside.exists():
        return [str(beside)]
    found = shutil.which(executable)
    if found:
        return [found]
    return [sys.executable, "-m", f"trajstab_ros.nodes.{executable}"]


def params_file(directory: Path) -> Path:
    """config/q2.yaml of this checkout (or of an installed share dir); else the preset
    written to ``directory`` (the committed file is generated from the same preset)."""
    from trajstab_ros.core import scenarios

    package = Path(__file__).resolve().parent
    for candidate in (package.parent / "config" / f"{SCENARIO}.yaml",
                      Path(sys.prefix) / "share" / "trajstab_ros" / "config"
                      / f"{SCENARIO}.yaml"):
        if candidate.is_file():
            return candidate
    return scenarios.write_params_file(scenarios.get_scenario(SCENARIO), directory)


def _scenario_parameters(steps: int, **plant_overrides: Any) -> dict[str, dict[str, Any]]:
    """The Q2 preset's parameters with the plant running ``steps`` steps."""
    from trajstab_ros.core import scenarios
    from trajstab_ros.core.schema import PLANT

    scenario = scenarios.get_scenario(SCENARIO)
    dt = scenario.parameters[PLANT]["dt"]
    overrides = {"duration": steps * dt, **plant_overrides}
    return {node: dict(values) for node, values in
            scenario.with_parameters({PLANT: overrides}).parameters.items()}


# --------------------------------------------------------------------------- floor graph
# The lockstep graph with nothing computed: prebuilt messages, stamps copied through, inputs
# joined by stamp. Same topics, types, QoS and fan-out as the real nodes (see nodes/).
# Typed: rclpy builds a Python message per delivery and converts each published one, as
# for the real nodes. Raw (informational): serialized CDR in and out, no Python messages.

_CDR_STAMP = slice(4, 12)  # after the 4-byte encapsulation header: int32 sec, uint32 nanosec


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
    """One prebuilt message of a floor node, sent with a given stamp.

    Typed: the stamp (builtin_interfaces/Time) goes in ``header.stamp`` and the message
    object is published. Raw: the stamp (its 8 CDR bytes) is spliced into the serialized
    message and the bytes are published."""

    def __init__(self, node, msg_type, topic: str, qos_profile, raw: bool) -> None:
        from rclpy.serialization import serialize_message

        self._publisher = node.create_publisher(msg_type, topic, qos_profile)
        self._msg = msg_type()
        # The stamp is the first field: header.stamp, or rosgraph_msgs/Clock's clock.
        self._holder, self._field = ((self._msg.header, "stamp") if hasattr(self._msg, "header")
                                     else (self._msg, "clock"))
        if hasattr(self._msg, "header"):
            self._msg.header.frame_id = "world"
        self._raw = raw
        data = serialize_message(self._msg)
        self._prefix, self._suffix = data[:_CDR_STAMP.start], data[_CDR_STAMP.stop:]

    @property
    def subscriptions(self) -> int:
        return self._publisher.get_subscription_count()

    def send(self, stamp) -> None:
        if self._raw:
            self._publisher.publish(self._prefix + stamp + self._suffix)
        else:
            setattr(self._holder, self._field, stamp)
            self._publisher.publish(self._msg)


def _floor_nodes(context, steps: int, dt_ns: int, raw: bool = False) -> tuple[Any, list[Any]]:
    """(floor plant, all floor nodes) on ``context``; the plant runs ``steps`` steps."""
    import struct

    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import (
        AccelStamped,
        PoseStamped,
        QuaternionStamped,
        TwistStamped,
        Vector3Stamped,
        WrenchStamped,
    )
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node
    from rclpy.task import Future
    from rosgraph_msgs.msg import Clock as ClockMsg
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray

    from trajstab_ros.contract import qos

    if raw:
        def stamp_of(data: bytes) -> bytes:
            return data[_CDR_STAMP]

        def make_stamp(t_ns: int) -> bytes:
            return struct.pack("<iI", *divmod(t_ns, 10**9))
    else:
        def stamp_of(msg) -> Any:
            return msg.header.stamp

        def make_stamp(t_ns: int) -> Time:
            sec, nanosec = divmod(t_ns, 10**9)
            return Time(sec=sec, nanosec=nanosec)

    def key_of(stamp) -> Any:
        return stamp if raw else (stamp.sec, stamp.nanosec)

    def subscribe(node, msg_type, topic: str, callback) -> None:
        node.create_subscription(msg_type, topic, callback, qos.CHAIN_SUBSCRIPTION, raw=raw)

    class FloorPlant(Node):
        """Publishes pose, twist, /clock for t_k; steps when force and torque for t_k are in."""

        def __init__(self) -> None:
            super().__init__("plant", context=context)
            self.steps = 0
            self.started = False
            self.failure = None
            self.finished = False
            self.done = Future()
            self._join = _StampJoin(2)
            self._pose = _Outgoing(self, PoseStamped, "plant/pose", qos.CHAIN_PUBLISHER, raw)
            self._twist = _Outgoing(self, TwistStamped, "plant/twist", qos.CHAIN_PUBLISHER,
                                    raw)
            self._clock = _Outgoing(self, ClockMsg, "/clock", qos.CLOCK, raw)
            subscribe(self, WrenchStamped, "control/force", self._on_command)
            subscribe(self, WrenchStamped, "control/torque", self._on_command)
            # The real plant's start gate and watchdog period.
            self._timer = self.create_timer(0.01, self._on_watchdog,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))

        @property
        def step_count(self) -> int:
            return self.steps

        def _on_watchdog(self) -> None:
            if self.started:
                return
            if (self.count_publishers("control/force") >= 1
                    and self.count_publishers("control/torque") >= 1
                    and self._pose.subscriptions >= 2 and self._twist.subscriptions >= 2):
                self.started = True
                self._publish()

        def _on_command(self, msg) -> None:
            if not self._join.arrived(key_of(stamp_of(msg))):
                return
            if self.steps >= steps:
                self.finished = True
                self._timer.cancel()
                self.done.set_result(0)
                return
            self.steps += 1
            self._publish()

        def _publish(self) -> None:
            stamp = make_stamp(self.steps * dt_ns)
            self._pose.send(stamp)
            self._twist.send(stamp)
            self._clock.send(stamp)

    class FloorTrajectoryManager(Node):
        """(pose, twist) for a stamp -> velocity, accel setpoints and error, same stamp."""

        def __init__(self) -> None:
            super().__init__("trajectory_manager", context=context)
            self._join = _StampJoin(2)
            self._outputs = [
                _Outgoing(self, TwistStamped, "trajectory/velocity_setpoint",
                          qos.CHAIN_PUBLISHER, raw),
                _Outgoing(self, AccelStamped, "trajectory/accel_setpoint", qos.CHAIN_PUBLISHER,
                          raw),
                _Outgoing(self, Vector3Stamped, "trajectory/error", qos.CHAIN_PUBLISHER, raw)]
            self.create_publisher(String, "trajectory/segment", qos.LATCHED).publish(
                String(data="curve"))
            self.create_publisher(MarkerArray, "trajectory/markers", qos.LATCHED).publish(
                MarkerArray())
            subscribe(self, PoseStamped, "plant/pose", self._on_state)
            subscribe(self, TwistStamped, "plant/twist", self._on_state)

        def _on_state(self, msg) -> None:
            stamp = stamp_of(msg)
            if self._join.arrived(key_of(stamp)):
                for output in self._outputs:
                    output.send(stamp)

    class FloorTranslationalController(Node):
        """(twist, velocity setpoint, accel setpoint) for a stamp -> force, same stamp."""

        def __init__(self) -> None:
            super().__init__("translational_controller", context=context)
            self._join = _StampJoin(3)
            self._force = _Outgoing(self, WrenchStamped, "control/force", qos.CHAIN_PUBLISHER,
                                    raw)
            subscribe(self, TwistStamped, "plant/twist", self._on_input)
            subscribe(self, TwistStamped, "trajectory/velocity_setpoint", self._on_input)
            subscribe(self, AccelStamped, "trajectory/accel_setpoint", self._on_input)

        def _on_input(self, msg) -> None:
            stamp = stamp_of(msg)
            if self._join.arrived(key_of(stamp)):
                self._force.send(stamp)

    class FloorAttitudeController(Node):
        """(pose, twist) for a stamp -> torque, same stamp."""

        def __init__(self) -> None:
            super().__init__("attitude_controller", context=context)
            self._join = _StampJoin(2)
            self._torque = _Outgoing(self, WrenchStamped, "control/torque",
                                     qos.CHAIN_PUBLISHER, raw)
            subscribe(self, PoseStamped, "plant/pose", self._on_state)
            subscribe(self, TwistStamped, "plant/twist", self._on_state)
            subscribe(self, QuaternionStamped, "attitude/setpoint", lambda _msg: None)

        def _on_state(self, msg) -> None:
            stamp = stamp_of(msg)
            if self._join.arrived(key_of(stamp)):
                self._torque.send(stamp)

    nodes = [FloorAttitudeController(), FloorTranslationalController(),
             FloorTrajectoryManager()]
    plant = FloorPlant()
    return plant, [*nodes, plant]


# --------------------------------------------------------------------------- in-process


def _lockstep_rate(executor, plant, steps: int, on_start: Callable[[], None] | None = None
                   ) -> float:
    """Steps/s of a lockstep run from t_0 out to the plant's end (start-up excluded), with
    the package's one lockstep loop. A real plant that steps on a command timeout makes no
    lockstep measurement: BenchError."""
    from trajstab_ros.nodes.graph import LockstepStalled, spin_lockstep

    try:
        run = spin_lockstep(plant, executor, stall_timeout=_timeout(steps), on_start=on_start)
    except LockstepStalled as error:
        raise BenchError(f"{error}{_CROSS_TALK_HINT}") from None
    stats = getattr(plant, "stats", None)  # the floor plant has no timeouts
    if stats is not None and stats.timeouts:
        raise BenchError(f"{stats.timeouts} command timeouts in the in-process lockstep "
                         f"run{_CROSS_TALK_HINT}")
    return run.steps_per_second


_CROSS_TALK_HINT = ("; is another ROS graph on this domain? (set ROS_DOMAIN_ID or "
                    "--domain-id to a free one)")


def check_domain_free(domain_id: int, settle: float = 1.0) -> None:
    """BenchError if nodes other than ours are on ``domain_id`` (their topics would mix
    with the benchmark's), after ``settle`` s of discovery."""
    from rclpy.node import Node
    from rclpy.task import Future

    context = _context(domain_id)
    probe = None
    executor = None
    try:
        probe = Node("trajstab_bench_probe", context=context)
        executor = _executor(EVENTS, context)
        executor.add_node(probe)
        executor.spin_until_future_complete(Future(), timeout_sec=settle)
        others = sorted(f"{namespace.rstrip('/')}/{name}" for name, namespace in
                        probe.get_node_names_and_namespaces()
                        if name != "trajstab_bench_probe")
    finally:
        _teardown(executor, [probe] if probe is not None else [], context)
    if others:
        raise BenchError(f"ROS domain {domain_id} is in use by {', '.join(others[:5])}"
                         f"{' ...' if len(others) > 5 else ''}: set ROS_DOMAIN_ID or "
                         f"--domain-id to a free domain (the benchmark uses it and the "
                         f"next two)")


def _timeout(steps: int) -> float:
    """Safety net (wall s) for a lockstep run: generous, never a measurement."""
    return 60.0 + steps / 20.0


def bench_monolithic(duration: float) -> float:
    """Steps/s of core.reference.run_discrete on the Q2 preset."""
    from trajstab_ros.core.config import loop_config_from_parameters
    from trajstab_ros.core.reference import run_discrete

    steps = int(round(duration / 0.001))
    loop = loop_config_from_parameters(_scenario_parameters(steps))
    start = time.perf_counter()
    run = run_discrete(loop, duration)
    wall = time.perf_counter() - start
    return (len(run) - 1) / wall


def bench_floor(executor_name: str, steps: int, domain_id: int, raw: bool = False) -> float:
    """Steps/s of the floor graph in one process (``raw``: serialized messages only)."""
    from trajstab_ros.core.plant import dt_ns

    context = _context(domain_id)
    nodes: list[Any] = []
    executor = None
    try:
        plant, nodes = _floor_nodes(context, steps, dt_ns(0.001), raw)
        executor = _executor(executor_name, context)
        for node in nodes:
            executor.add_node(node)
        return _lockstep_rate(executor, plant, steps)
    finally:
        _teardown(executor, nodes, context)


def bench_inprocess(executor_name: str, steps: int, domain_id: int,
                    bag_directory: Path | None = None,
                    on_start: Callable[[], None] | None = None) -> float:
    """Steps/s of the four real nodes in one process; with ``bag_directory`` a Recorder on
    every contract topic records into it (and is matched before t_0 goes out)."""
    from trajstab_ros.nodes.graph import build_graph

    context = _context(domain_id)
    nodes: list[Any] = []
    executor = None
    try:
        # pose listeners: trajectory manager, attitude controller (+ the recorder)
        listeners = 2 if bag_directory is None else 3
        parameters = _scenario_parameters(steps, wait_for_subscribers=listeners)
        if bag_directory is not None:
            from trajstab_ros.nodes.recorder import Recorder

            nodes.append(Recorder(bag_directory, context=context))
        graph = build_graph(context, parameters, collect=False)
        nodes.extend(graph.nodes)
        executor = _executor(executor_name, context)
        for node in nodes:
            executor.add_node(node)
        return _lockstep_rate(executor, graph.plant, steps, on_start)
    finally:
        _teardown(executor, nodes, context)


def _teardown(executor, nodes: Sequence[Any], context) -> None:
    if executor is not None:
        for node in nodes:
            try:
                executor.remove_node(node)
            except Exception:  # noqa: BLE001 - teardown goes on
                pass
        executor.shutdown()
    for node in nodes:
        node.destroy_node()
    context.try_shutdown()


# --------------------------------------------------------------------------- processes


class NodeProcesses:
    """Node executables started as child processes (logs in ``log_dir``); ``stop()`` sends
    SIGINT to those still running, then SIGKILL after a grace period."""

    def __init__(self, log_dir: Path, domain_id: int) -> None:
        self._log_dir = log_dir
        self._env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                     "ROS_DOMAIN_ID": str(domain_id), "PYTHONUNBUFFERED": "1"}
        self.processes: dict[str, subprocess.Popen] = {}

    def start(self, executable: str, ros_args: Sequence[str]) -> subprocess.Popen:
        log = open(self._log_dir / f"{executable}.log", "wb")  # noqa: SIM115 - child owns it
        try:
            process = subprocess.Popen([*node_command(executable), "--ros-args", *ros_args],
                                       env=self._env, stdout=log, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL)
        finally:
            log.close()
        self.processes[executable] = process
        return process

    def check_running(self) -> None:
        """BenchError (with the log's tail) if a node exited early."""
        for name, process in self.processes.items():
            code = process.poll()
            if code is not None and (name != "plant" or code != 0):
                raise BenchError(f"{name} exited with code {code}:\n{self.log_tail(name)}")

    def log_tail(self, name: str, lines: int = 15) -> str:
        path = self._log_dir / f"{name}.log"
        text = path.read_text(errors="replace") if path.exists() else ""
        return "\n".join(text.splitlines()[-lines:])

    def stop(self, grace: float = 10.0) -> None:
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace
        for process in self.processes.values():
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def bench_multiprocess(steps: int, domain_id: int, work_dir: Path) -> float:
    """Steps/s of the four node processes in lockstep, from the plant/pose stamps received
    here: (k_last - k_first) / (wall time between their arrivals)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import PoseStamped
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message

    from trajstab_ros.contract import qos

    params = params_file(work_dir)
    arrivals: list[tuple[float, bytes]] = []  # [(first), (latest)]

    faults: list[str] = []  # non-OK diagnostics: a run with held commands is no lockstep run

    def on_pose(data: bytes) -> None:
        entry = (time.perf_counter(), data)
        if arrivals:
            arrivals[1:] = [entry]
        else:
            arrivals.append(entry)

    def on_diagnostics(msg: DiagnosticArray) -> None:
        faults.extend(f"{status.name}: {status.message}" for status in msg.status
                      if status.level not in (DiagnosticStatus.OK, DiagnosticStatus.WARN))

    context = _context(domain_id)
    processes = NodeProcesses(work_dir, domain_id)
    node = None
    executor = None
    try:
        node = Node("bench_listener", context=context)
        node.create_subscription(PoseStamped, "plant/pose", on_pose, qos.CHAIN_SUBSCRIPTION,
                                 raw=True)
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics,
                                 qos.DIAGNOSTICS)
        executor = _executor(EVENTS, context)
        executor.add_node(node)
        for executable in ("attitude_controller", "translational_controller",
                           "trajectory_manager"):
            processes.start(executable, ["--params-file", str(params)])
        deadline = time.monotonic() + _timeout(steps)
        while node.count_publishers("control/torque") < 1 or \
                node.count_publishers("control/force") < 1:
            processes.check_running()
            if time.monotonic() > deadline:
                raise BenchError("the controller processes did not come up")
            executor.spin_once(timeout_sec=0.05)
        plant = processes.start("plant", [
            "--params-file", str(params), "-p", f"duration:={steps * 0.001:.6f}",
            # pose listeners: trajectory manager, attitude controller and this one
            "-p", "wait_for_subscribers:=3"])
        while plant.poll() is None:
            processes.check_running()
            if time.monotonic() > deadline:
                raise BenchError(f"the multi-process run did not finish in time"
                                 f"{_CROSS_TALK_HINT}:\n{processes.log_tail('plant')}")
            executor.spin_once(timeout_sec=0.05)
        processes.check_running()
        if len(arrivals) < 2:
            raise BenchError("no plant/pose received from the plant process:\n"
                             + processes.log_tail("plant"))
        (t_first, first), (t_last, last) = arrivals[0], arrivals[-1]
        k_first = _step_of(deserialize_message(first, PoseStamped))
        k_last = _step_of(deserialize_message(last, PoseStamped))
        executor.spin_once(timeout_sec=0.05)  # the last diagnostics, if any
        if faults:
            raise BenchError("the multi-process run reported faults: " + "; ".join(faults[:3])
                             + _CROSS_TALK_HINT)
        return (k_last - k_first) / (t_last - t_first)
    finally:
        processes.stop()
        _teardown(executor, [node] if node is not None else [], context)


def _step_of(msg) -> int:
    """k of a state stamped t_k = k · 1 ms."""
    return round((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec) / 1e6)


@dataclass
class RealtimeResult:
    """Over the window: command latency (ms) median and 99th percentile, share of ticks
    stepped with a stale force, ticks."""

    latency_median_ms: float
    latency_p99_ms: float
    missed_ratio: float
    ticks: int


def bench_realtime(warmup: float, window: float, domain_id: int,
                   work_dir: Path) -> RealtimeResult:
    """The plant (here, EventsExecutor as its executable uses) in realtime mode at 500 Hz,
    dt = 2 ms, with the three controllers as processes. Measured over ``window`` wall s
    after ``warmup`` s of running with every controller matched."""
    import numpy as np
    from rclpy.task import Future

    from trajstab_ros.core.schema import PLANT
    from trajstab_ros.nodes.graph import to_ros_parameters
    from trajstab_ros.nodes.plant import PlantNode

    params = params_file(work_dir)
    context = _context(domain_id)
    processes = NodeProcesses(work_dir, domain_id)
    plant = None
    executor = None
    try:
        for executable in ("attitude_controller", "translational_controller",
                           "trajectory_manager"):
            processes.start(executable, ["--params-file", str(params)])
        plant_parameters = _scenario_parameters(0, mode="realtime", rate=REALTIME_RATE,
                                                dt=1.0 / REALTIME_RATE)[PLANT]
        plant_parameters["duration"] = 0.0  # until stopped
        # Wait with a probe node until every controller is on the graph, so the plant's
        # timer does not tick into a half-built graph.
        from rclpy.node import Node

        probe = Node("bench_probe", context=context)
        executor = _executor(EVENTS, context)
        executor.add_node(probe)
        deadline = time.monotonic() + 120.0
        while not _controllers_matched(probe):
            processes.check_running()
            if time.monotonic() > deadline:
                raise BenchError("the controller processes did not come up")
            executor.spin_once(timeout_sec=0.05)
        executor.remove_node(probe)
        probe.destroy_node()
        plant = PlantNode(context=context,
                          parameter_overrides=to_ros_parameters(plant_parameters))
        executor.add_node(plant)
        executor.spin_until_future_complete(Future(), timeout_sec=warmup)
        ticks0, missed0 = plant.stats.steps, plant.stats.missed
        count0 = plant.stats.latency_count
        executor.spin_until_future_complete(Future(), timeout_sec=window)
        processes.check_running()
        ticks = plant.stats.steps - ticks0
        missed = plant.stats.missed - missed0
        fresh = plant.stats.latency_count - count0
        latencies = list(plant.stats.latencies)[-fresh:] if fresh else []
        if ticks <= 0 or not latencies:
            raise BenchError(f"realtime run: {ticks} ticks, {len(latencies)} commands "
                             "received in the window")
        median, p99 = np.percentile(np.asarray(latencies), [50.0, 99.0]) * 1e3
        return RealtimeResult(float(median), float(p99), missed / ticks, ticks)
    finally:
        processes.stop()
        _teardown(executor, [plant] if plant is not None else [], context)


def _controllers_matched(probe) -> bool:
    """Every controller's endpoints are on the graph (as the plant would see them)."""
    return (probe.count_publishers("control/force") >= 1
            and probe.count_publishers("control/torque") >= 1
            and probe.count_subscribers("plant/pose") >= 2
            and probe.count_subscribers("plant/twist") >= 3
            and probe.count_publishers("trajectory/accel_setpoint") >= 1)


# --------------------------------------------------------------------------- bag


def bench_bag_write(messages: int, work_dir: Path) -> float:
    """Messages/s of BagWriter.write for the chain's serialized messages, round-robin over
    the topics a lockstep step produces (close() included: the bag is complete)."""
    from geometry_msgs.msg import (
        AccelStamped,
        PoseStamped,
        TwistStamped,
        Vector3Stamped,
        WrenchStamped,
    )
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock as ClockMsg

    from trajstab_ros.bag import BagWriter

    topics = [("/plant/pose", "geometry_msgs/msg/PoseStamped", PoseStamped()),
              ("/plant/twist", "geometry_msgs/msg/TwistStamped", TwistStamped()),
              ("/clock", "rosgraph_msgs/msg/Clock", ClockMsg()),
              ("/trajectory/velocity_setpoint", "geometry_msgs/msg/TwistStamped",
               TwistStamped()),
              ("/trajectory/accel_setpoint", "geometry_msgs/msg/AccelStamped", AccelStamped()),
              ("/trajectory/error", "geometry_msgs/msg/Vector3Stamped", Vector3Stamped()),
              ("/control/force", "geometry_msgs/msg/WrenchStamped", WrenchStamped()),
              ("/control/torque", "geometry_msgs/msg/WrenchStamped", WrenchStamped())]
    payloads = [(name, serialize_message(msg)) for name, _, msg in topics]
    path = Path(tempfile.mkdtemp(prefix="bag_", dir=work_dir)) / "bag"
    try:
        start = time.perf_counter()
        with BagWriter(path) as writer:
            for name, type_name, _ in topics:
                writer.add_topic(name, type_name)
            count = len(payloads)
            for i in range(messages):
                name, data = payloads[i % count]
                writer.write(name, data, i * 125_000)  # 8 messages per 1 ms step
        return messages / (time.perf_counter() - start)
    finally:
        shutil.rmtree(path.parent, ignore_errors=True)


# --------------------------------------------------------------------------- the run


@dataclass
class BenchOptions:
    repeats: int = 5
    quick: bool = False
    cases: tuple[str, ...] = CASES
    executors: tuple[str, ...] = EXECUTORS
    domain_id: int = 0
    out: Path = Path("runs/bench.json")
    work_dir: Path | None = None


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_benchmark(options: BenchOptions) -> dict[str, Any]:
    """Run every selected case ``options.repeats`` times, round-robin; the JSON document."""
    sizes = QUICK if options.quick else FULL
    samples = Samples()
    multiprocess_domain = domain_after(options.domain_id, 1)
    realtime_domain = domain_after(options.domain_id, 2)
    started = time.monotonic()
    load_before = os.getloadavg()
    in_process = {"floor", "inprocess", "recording"} & set(options.cases)
    used = [domain for domain, needed in ((options.domain_id, in_process),
                                          (multiprocess_domain, "multiprocess" in options.cases),
                                          (realtime_domain, "realtime" in options.cases))
            if needed]
    for domain in dict.fromkeys(used):
        check_domain_free(domain)
    work_root = Path(tempfile.mkdtemp(prefix="trajstab_bench_", dir=options.work_dir))
    try:
        for round_index in range(options.repeats):
            work = work_root / f"round_{round_index}"
            work.mkdir()
            _run_round(options, sizes, samples, work, multiprocess_domain, realtime_domain,
                       round_index)
    finally:
        shutil.rmtree(work_root, ignore_errors=True)
    document = _document(options, sizes, samples, time.monotonic() - started)
    # Other work on the machine shifts every figure: say how busy it was.
    document["settings"]["load_average_1min_before_after"] = [load_before[0],
                                                             os.getloadavg()[0]]
    return document


def _run_round(options: BenchOptions, sizes: Sizes, samples: Samples, work: Path,
               multiprocess_domain: int, realtime_domain: int, round_index: int) -> None:
    cases = options.cases
    label = f"[round {round_index + 1}/{options.repeats}]"

    def measure(key: str, what: Callable[[], float], unit: str) -> float:
        value = what()
        samples.add(key, value)
        _progress(f"{label} {key}: {value:,.4g} {unit}")
        return value

    if "monolithic" in cases:
        measure("monolithic_steps_per_s", lambda: bench_monolithic(sizes.monolithic_duration),
                "steps/s")
    for executor in options.executors:
        prefix = f"{executor}/"
        if "floor" in cases:
            measure(prefix + "floor_steps_per_s", lambda e=executor: bench_floor(
                e, sizes.floor_steps[e], options.domain_id), "steps/s")
            if executor == EVENTS:
                measure("floor_raw_steps_per_s", lambda: bench_floor(
                    EVENTS, sizes.floor_steps[EVENTS], options.domain_id, raw=True),
                    "steps/s")
        if "inprocess" in cases or ("recording" in cases and executor == EVENTS):
            measure(prefix + "lockstep_inprocess_steps_per_s",
                    lambda e=executor: bench_inprocess(e, sizes.inprocess_steps[e],
                                                       options.domain_id), "steps/s")
        if "recording" in cases and executor == EVENTS:
            with_recorder = measure(
                "recording_steps_per_s", lambda: bench_inprocess(
                    EVENTS, sizes.inprocess_steps[EVENTS], options.domain_id,
                    bag_directory=work / "recording"), "steps/s")
            without = samples.last(prefix + "lockstep_inprocess_steps_per_s")
            samples.add("recording_overhead", without / with_recorder)
        floor = samples.last(prefix + "floor_steps_per_s")
        inprocess = samples.last(prefix + "lockstep_inprocess_steps_per_s")
        if "floor" in cases and "inprocess" in cases:
            samples.add(prefix + "floor_over_inprocess", floor / inprocess)
    monolithic = samples.last("monolithic_steps_per_s")
    events_inprocess = samples.last(f"{EVENTS}/lockstep_inprocess_steps_per_s")
    if "monolithic" in cases and "inprocess" in cases and EVENTS in options.executors:
        samples.add("monolithic_over_inprocess", monolithic / events_inprocess)
    if "multiprocess" in cases:
        measure("lockstep_multiprocess_steps_per_s", lambda: bench_multiprocess(
            sizes.multiprocess_steps, multiprocess_domain, work), "steps/s")
    if "realtime" in cases:
        result = bench_realtime(sizes.realtime_warmup, sizes.realtime_window,
                                realtime_domain, work)
        samples.add("realtime_latency_p99_ms", result.latency_p99_ms)
        samples.add("realtime_latency_median_ms", result.latency_median_ms)
        samples.add("realtime_missed_deadline_ratio", result.missed_ratio)
        _progress(f"{label} realtime: latency median {result.latency_median_ms:.3f} ms, "
                  f"p99 {result.latency_p99_ms:.3f} ms, missed "
                  f"{result.missed_ratio:.4%} of {result.ticks} ticks")
    if "bag" in cases:
        measure("bag_write_msgs_per_s", lambda: bench_bag_write(sizes.bag_messages, work),
                "msgs/s")


def _document(options: BenchOptions, sizes: Sizes, samples: Samples,
              wall: float) -> dict[str, Any]:
    """Medians at the top level (EventsExecutor for the in-process figures), per-executor
    medians, every sample, and the settings."""
    document: dict[str, Any] = {}
    for name in METRIC_NAMES:
        key = f"{EVENTS}/{name}" if name in PER_EXECUTOR else name
        value = samples.median(key)
        if math.isfinite(value):
            document[name] = value
    for metric in INFO_METRICS:
        value = samples.median(metric.name)
        if math.isfinite(value):
            document[metric.name] = value
    document["executor"] = EVENTS
    per_executor = {
        executor: {name: samples.median(f"{executor}/{name}") for name in PER_EXECUTOR
                   if math.isfinite(samples.median(f"{executor}/{name}"))}
        for executor in options.executors}
    document["executors"] = {executor: figures for executor, figures in per_executor.items()
                             if figures}
    document["samples"] = samples.values
    document["settings"] = {
        "scenario": SCENARIO, "dt_s": 0.001, "realtime_rate_hz": REALTIME_RATE,
        "repeats": options.repeats, "quick": options.quick, "cases": list(options.cases),
        "sizes": asdict(sizes), "domain_id": options.domain_id,
        "cpu_count": os.cpu_count(), "python": sys.version.split()[0],
        "rmw_implementation": os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp"),
        "wall_s": wall,
    }
    return document


def format_table(document: Mapping[str, Any]) -> str:
    """Medians, min..max over the rounds, and the issue's goals."""
    samples = document.get("samples", {})
    rows = [("figure", "median", "min .. max", "n", "goal", "met")]

    def row(label: str, metric: Metric, key: str) -> None:
        series = samples.get(key, [])
        if not series:
            return
        median = statistics.median(series)
        met = metric.meets(median)
        goal = "" if metric.goal is None else \
            f"{'>=' if metric.higher_is_better else '<='} {_fmt(metric.goal)}"
        rows.append((label, f"{_fmt(median)} {metric.unit}".strip(),
                     f"{_fmt(min(series))} .. {_fmt(max(series))}", str(len(series)), goal,
                     "" if met is None else ("yes" if met else "NO")))

    for metric in METRICS:
        key = f"{EVENTS}/{metric.name}" if metric.name in PER_EXECUTOR else metric.name
        row(metric.name, metric, key)
    for metric in INFO_METRICS:
        row(f"({metric.name})", metric, metric.name)
    for executor in document.get("executors", {}):
        for metric in METRICS:
            if metric.name in PER_EXECUTOR:
                row(f"  {executor}: {metric.name}", metric, f"{executor}/{metric.name}")
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(r, widths, strict=True))
             .rstrip() for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def _fmt(value: float) -> str:
    if abs(value) >= 1000:
        return f"{value:,.0f}"
    if value == 0 or abs(value) >= 1e-3:
        return f"{value:.4g}"
    return f"{value:.3g}"


# --------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="trajstab bench",
        description="Benchmarks of the trajstab_ros graph (issue 7): monolithic loop, "
                    "middleware floor, in-process and multi-process lockstep, recording, "
                    "realtime latency, bag writing. Prints a table of medians, writes JSON.",
        epilog=f"cases: {', '.join(CASES)}; executors: {', '.join(EXECUTORS)}")
    parser.add_argument("--repeats", type=_positive_int, default=None,
                        help="rounds; every case runs once per round (default 5, --quick 1)")
    parser.add_argument("--quick", action="store_true",
                        help="every case briefly, one round unless --repeats is given "
                             "(a smoke test, not a measurement)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench.json"),
                        help="JSON output file (default runs/bench.json)")
    parser.add_argument("--cases", type=_choices(CASES), default=CASES,
                        help="comma-separated subset of the cases (default: all)")
    parser.add_argument("--executors", type=_choices(EXECUTORS), default=EXECUTORS,
                        help="comma-separated executors for the in-process cases")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS domain of the in-process cases (default $ROS_DOMAIN_ID or "
                             "random in 201..230); multi-process cases use the next two")
    return parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _choices(known: Sequence[str]) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        chosen = tuple(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
        unknown = [name for name in chosen if name not in known]
        if unknown or not chosen:
            raise argparse.ArgumentTypeError(
                f"unknown {', '.join(unknown) or '(empty)'}; choose from {', '.join(known)}")
        return chosen
    return parse


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``trajstab bench`` and ``python -m trajstab_ros.bench``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 5)
    try:
        domain_id = default_domain_id() if args.domain_id is None else args.domain_id
        if not 0 <= domain_id <= _MAX_DOMAIN_ID:
            raise BenchError(f"the ROS domain id must be in 0..{_MAX_DOMAIN_ID}, "
                             f"got {domain_id}")
        options = BenchOptions(repeats=repeats, quick=args.quick, cases=args.cases,
                               executors=args.executors, domain_id=domain_id, out=args.out)
        _check_writable(options.out)
        document = run_benchmark(options)
        options.out.write_text(json.dumps(document, indent=2) + "\n")
    except BenchError as error:
        print(f"trajstab bench: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("trajstab bench: interrupted", file=sys.stderr)
        return 130
    print(format_table(document))
    settings = document["settings"]
    before, after = settings["load_average_1min_before_after"]
    print(f"\n{settings['repeats']} round(s) in {settings['wall_s']:.0f} s on "
          f"{settings['cpu_count']} CPUs (load average {before:.1f} before, {after:.1f} "
          f"after); JSON: {options.out}")
    return 0


def _check_writable(path: Path) -> None:
    """Before the (minutes long) run: the JSON file can be written."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise BenchError(f"cannot write {path}: {error.strerror}") from None
    if path.is_dir() or not os.access(path.parent, os.W_OK) or \
            (path.exists() and not os.access(path, os.W_OK)):
        raise BenchError(f"cannot write {path}: not a writable file")


if __name__ == "__main__":
    raise SystemExit(main())
