"""Start in any order, never wait silently.

- A chain message that never reaches its reader (published before the reader's subscription
  matched: the chain is volatile) does not stall the graph: the plant re-sends the state it
  waits on, t_0 included, and every node that answered that state answers it again with the
  same bytes, so the reader that missed a message gets it; the others, the bag and the
  collector keep each stamp once and the run equals the core's discrete loop.
- The four nodes as processes, started in several orders with delays, step and finish.
- A node that waits says for what, in one log line, and on /diagnostics (WARN, then OK).
"""
from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import NodeProcess, header_stamps, next_domain_id, subprocess_environment
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import AccelStamped, TwistStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from test_nodes_lockstep import assert_exact_message_flow, assert_matches_reference
from test_restart import params_file

from trajstab_ros.contract import codec, ports, qos, topics
from trajstab_ros.core import scenarios
from trajstab_ros.core.config import loop_config_from_parameters
from trajstab_ros.core.reference import run_discrete
from trajstab_ros.nodes.attitude_controller import AttitudeControllerNode
from trajstab_ros.nodes.collector import CollectorNode
from trajstab_ros.nodes.graph import to_ros_parameters
from trajstab_ros.nodes.plant import PlantNode
from trajstab_ros.nodes.recorder import Recorder
from trajstab_ros.nodes.trajectory_manager import TrajectoryManagerNode
from trajstab_ros.nodes.translational_controller import TranslationalControllerNode

DT_NS = 1_000_000
WARN, OK = DiagnosticStatus.WARN, DiagnosticStatus.OK
STEPS = 50
CHAIN_NAMES = ("/plant/pose", "/plant/twist", "/trajectory/velocity_setpoint",
               "/trajectory/accel_setpoint", "/trajectory/error", "/control/force",
               "/control/torque")
# How long a graph that lost one message may take to step on: the plant's re-send period
# (0.5 s) twice over, plus a loaded 2-core machine's margin. Without the re-send it never does.
RECOVERY = 10.0


def q2_parameters(**plant) -> dict:
    """q2 with a STEPS-step run; the diagnostics throttle of an hour (one report each)."""
    overrides = {node: {"diagnostics_period": 3600.0} for node in scenarios.get_scenario(
        "q2").parameters}
    overrides["plant"].update({"duration": STEPS * DT_NS / 1e9, **plant})
    scenario = scenarios.get_scenario("q2").with_parameters(overrides)
    return {node: dict(values) for node, values in scenario.parameters.items()}


class DiagnosticsListener(Node):
    """Every /diagnostics status: (level, name, message)."""

    def __init__(self, context) -> None:
        super().__init__("diagnostics_listener", context=context)
        self.statuses: list[tuple[bytes, str, str]] = []
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_array,
                                 QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                                            reliability=ReliabilityPolicy.RELIABLE))

    def _on_array(self, msg: DiagnosticArray) -> None:
        self.statuses.extend((s.level, s.name, s.message) for s in msg.status)

    def of(self, name: str) -> list[tuple[bytes, str]]:
        """(level, message) of every status named ``name``, in arrival order."""
        return [(level, message) for level, status, message in self.statuses
                if status == name]


def node(spinner, kind, parameters: dict):
    return spinner.add(kind(context=spinner.context,
                            parameter_overrides=to_ros_parameters(parameters)))


def start_loop(spinner, tmp_path: Path, parameters: dict, late_translational: list | None = None
               ) -> tuple[PlantNode, TrajectoryManagerNode, TranslationalControllerNode,
                          CollectorNode, Recorder]:
    """The q2 loop in this process with a collector and a recorder, the plant waiting for
    all three plant/pose readers. With ``late_translational`` (a list), the translational
    controller's subscriptions are not made but kept there (args, kwargs) for the test to
    make later: its publisher is up (the plant's start condition), its inputs are not."""
    recorder = spinner.add(Recorder(tmp_path / "bag", context=spinner.context))
    collector = spinner.add(CollectorNode(context=spinner.context))
    attitude = node(spinner, AttitudeControllerNode, parameters["attitude_controller"])
    assert attitude is not None
    if late_translational is None:
        translational = node(spinner, TranslationalControllerNode,
                             parameters["translational_controller"])
    else:
        subscribe = ports.subscription
        ports.subscription = lambda *args, **kwargs: late_translational.append((args, kwargs))
        try:
            translational = node(spinner, TranslationalControllerNode,
                                 parameters["translational_controller"])
        finally:
            ports.subscription = subscribe
    trajectory = node(spinner, TrajectoryManagerNode, parameters["trajectory_manager"])
    plant = node(spinner, PlantNode, {**parameters["plant"], "wait_for_subscribers": 4})
    return plant, trajectory, translational, collector, recorder


def assert_run_complete(spinner, plant, collector, recorder, parameters) -> None:
    """The run equals the core's discrete loop, the collector and the bag hold every stamp
    of every chain topic exactly once, in order."""
    assert plant.exit_code == 0 and plant.stats.timeouts == 0, plant.failure
    samples = STEPS + 1
    collected = (topics.PLANT_POSE, topics.PLANT_TWIST, topics.PATH_ERROR, topics.FORCE,
                 topics.TORQUE)
    assert spinner.spin_until(lambda: all(collector.count(topic) >= samples
                                          for topic in collected), timeout=10.0)
    data = collector.data()
    assert_exact_message_flow(data, samples, torque=True)
    assert_matches_reference(data, run_discrete(loop_config_from_parameters(parameters)),
                             torque=True)
    assert spinner.spin_until(lambda: all(
        recorder.message_counts.get(name, 0) >= samples for name in CHAIN_NAMES), timeout=10.0)
    recorder.close()
    expected = list(np.arange(samples, dtype=np.int64) * DT_NS)
    for name, stamps in header_stamps(recorder.bag_path, CHAIN_NAMES).items():
        assert stamps == expected, name


def test_a_controller_whose_inputs_match_after_the_first_answer_still_steps(
        spinner, tmp_path) -> None:
    """The stall seen with four processes, reproduced: the translational controller's
    publisher is up (so the plant sends t_0) but its subscriptions match only after the
    trajectory manager answered t_0. Its twist subscription joining makes the plant re-send
    t_0, which the trajectory manager had answered: without its re-answer the controller
    never gets the setpoints of t_0 and nothing ever steps (no timeout at t_0)."""
    parameters = q2_parameters()
    late: list = []
    plant, trajectory, translational, collector, recorder = start_loop(
        spinner, tmp_path, parameters, late_translational=late)
    assert spinner.spin_until(lambda: trajectory.answered == 1, timeout=30.0)
    assert translational.answered == 0 and plant.step_count == 0
    for args, kwargs in late:  # the controller's subscriptions, now
        ports.subscription(*args, **kwargs)
    began = time.monotonic()
    assert spinner.spin_until(plant.done.done, timeout=RECOVERY), (
        f"stalled at step {plant.step_count}: trajectory manager answered "
        f"{trajectory.answered}, translational controller {translational.answered}")
    assert time.monotonic() - began < RECOVERY
    assert plant.stats.resent >= 1 and trajectory.outbox.resent >= 1
    assert_run_complete(spinner, plant, collector, recorder, parameters)
    # The re-sent messages reached the bag's topics and were dropped there as re-sends.
    assert recorder.duplicates.get("/trajectory/velocity_setpoint", 0) >= 1


class Swallow:
    """A publisher's ``publish`` that drops the message carrying ``stamp_ns`` the first
    time it is published (a message lost to its reader), and sends everything else."""

    def __init__(self, publisher, topic, stamp_ns: int) -> None:
        self.publish = publisher.publish
        self.topic = topic
        self.stamp_ns = stamp_ns
        self.swallowed = 0
        publisher.publish = self

    def __call__(self, data: bytes) -> None:
        if not self.swallowed and codec.decode(self.topic, data).stamp_ns == self.stamp_ns:
            self.swallowed += 1
            return
        self.publish(data)


@pytest.mark.parametrize("which, step", [("force", 0), ("velocity_setpoint", 20),
                                         ("torque", 35)])
def test_a_lost_chain_message_is_recovered_by_the_resend(spinner, tmp_path, which: str,
                                                         step: int) -> None:
    """One answer never reaches its reader (the first control/force, t_0's, where the plant
    never times out; or one later trajectory/velocity_setpoint or control/torque with a
    command_timeout far beyond the test): the plant's re-send is answered again down the
    chain and the graph steps on, the same numbers as the core's loop, no held step, every
    stamp once in the collector and the bag."""
    parameters = q2_parameters(command_timeout=600.0)
    plant, trajectory, translational, collector, recorder = start_loop(
        spinner, tmp_path, parameters)
    sources = {"force": (translational, "_force_pub", topics.FORCE),
               "velocity_setpoint": (trajectory, "_velocity_pub", topics.VELOCITY_SETPOINT)}
    if which == "torque":
        attitude = next(n for n in spinner.nodes if isinstance(n, AttitudeControllerNode))
        sources["torque"] = (attitude, "_torque_pub", topics.TORQUE)
    owner, attribute, topic = sources[which]
    swallow = Swallow(getattr(owner, attribute), topic, step * DT_NS)
    assert spinner.spin_until(lambda: swallow.swallowed == 1, timeout=30.0)
    began = time.monotonic()
    assert spinner.spin_until(plant.done.done, timeout=RECOVERY), (
        f"stalled at step {plant.step_count}")
    assert time.monotonic() - began < RECOVERY
    assert plant.stats.resent >= 1
    assert_run_complete(spinner, plant, collector, recorder, parameters)


# ---------------------------------------------------------------- never wait silently


def test_a_plant_without_controllers_names_what_it_waits_for_within_2_s(tmp_path) -> None:
    """The plant alone: one log line, 2 s after it started (by the log's own clock), names
    control/force, and says it again 5 s later."""
    config = params_file(tmp_path, "q2", {"plant": {"duration": 0.5}})
    plant = NodeProcess("plant", ["--ros-args", "--params-file", str(config)],
                        subprocess_environment(next_domain_id()), tmp_path)
    try:
        pattern = re.compile(r"\[(\d+\.\d+)\] \[plant\]: (.*)")
        deadline = time.monotonic() + 60.0
        while len([line for line in plant.stderr.splitlines() if "waiting" in line]) < 2:
            assert plant.running(), plant.stderr
            assert time.monotonic() < deadline, plant.stderr
            time.sleep(0.05)  # polling the log file, not a synchronisation
    finally:
        plant.kill()
    lines = [pattern.search(line) for line in plant.stderr.splitlines()]
    lines = [(float(m.group(1)), m.group(2)) for m in lines if m]
    up = next(t for t, text in lines if text.startswith("lockstep plant"))
    waits = [(t, text) for t, text in lines if "waiting" in text]
    # The wait counts from the node's construction, whose end logs "lockstep plant".
    assert 1.5 <= waits[0][0] - up < 3.0, (up, waits)
    assert "no publisher of control/force (expected: translational_controller)" in \
        waits[0][1], waits[0][1]
    assert "plant/pose has 0 of 1 subscriptions" in waits[0][1], waits[0][1]
    assert 4.5 < waits[1][0] - waits[0][0] < 6.0, waits


def test_waits_are_named_on_diagnostics_and_cleared_when_they_end(spinner) -> None:
    """No trajectory manager: the translational controller holds the plant's twist of t_0
    without setpoints, the plant waits for its force: each reports WARN ``waiting``
    naming the missing topic and who should send it, within 2.x s; when the answers come,
    one OK each."""
    listener = spinner.add(DiagnosticsListener(spinner.context))
    parameters = q2_parameters()
    attitude = node(spinner, AttitudeControllerNode, parameters["attitude_controller"])
    translational = node(spinner, TranslationalControllerNode,
                         parameters["translational_controller"])
    plant = node(spinner, PlantNode, {**parameters["plant"], "wait_for_subscribers": 1})
    assert attitude and spinner.spin_until(lambda: plant.started, timeout=30.0)
    began = time.monotonic()

    def warned(name: str, needle: str) -> bool:
        return any(level == WARN and needle in message for level, message in listener.of(name))

    plant_needle = ("waiting for control/force at t = 0 s: no answer from "
                    "/translational_controller for 2.")
    assert spinner.spin_until(lambda: warned("plant: waiting", plant_needle), timeout=10.0)
    assert time.monotonic() - began < 3.0
    controller_needle = ("waiting for trajectory/velocity_setpoint, trajectory/accel_setpoint "
                         "at t = 0 s: no publisher of trajectory/velocity_setpoint (expected: "
                         "trajectory_manager)")
    assert spinner.spin_until(
        lambda: warned("translational_controller: waiting", controller_needle), timeout=10.0), \
        listener.of("translational_controller: waiting")
    assert time.monotonic() - began < 3.5

    # The setpoints come (as a trajectory manager would send them): both go on, one OK each.
    source = spinner.add(Node("setpoint_source", context=spinner.context))
    publishers = [source.create_publisher(kind, name, qos.CHAIN_PUBLISHER) for kind, name in
                  ((TwistStamped, "trajectory/velocity_setpoint"),
                   (AccelStamped, "trajectory/accel_setpoint"))]
    assert spinner.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in publishers),
                              timeout=10.0)
    for publisher in publishers:
        publisher.publish(publisher.msg_type())  # stamp 0 = t_0, zeros
    assert spinner.spin_until(lambda: plant.step_count >= 1, timeout=10.0)
    assert translational.answered >= 1
    for name in ("plant: waiting", "translational_controller: waiting"):
        assert spinner.spin_until(lambda name=name: listener.of(name)[-1][0] == OK,
                                  timeout=5.0), listener.of(name)
        assert [level for level, _ in listener.of(name)].count(OK) == 1


# ---------------------------------------------------------------- start orders (processes)

NODES = ("plant", "trajectory_manager", "translational_controller", "attitude_controller")
ORDERS = {
    "plant_first": NODES,
    "plant_last": NODES[1:] + NODES[:1],
    "controllers_first": ("translational_controller", "attitude_controller",
                          "trajectory_manager", "plant"),
    "reversed": tuple(reversed(NODES)),
    "translational_last": ("plant", "trajectory_manager", "attitude_controller",
                           "translational_controller"),
}


def run_graph_in_order(tmp_path: Path, order: tuple[str, ...], delays: list[float],
                       tag: str) -> None:
    """Start the four nodes as processes in ``order``, ``delays[i]`` wall s before the
    i+1-th: the graph must step (a /clock past t_0 reaches this process) within 10 s of the
    last start, and the plant (a 0.5 s run) finish and exit 0. /clock, not plant/pose: a
    subscription of this process must not count in the plant's start condition."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rosgraph_msgs.msg import Clock

    config = params_file(tmp_path, "q2", {"plant": {"duration": 0.5}}, file_name=f"{tag}.yaml")
    domain = next_domain_id()
    env = subprocess_environment(domain)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    started: dict[str, NodeProcess] = {}
    try:
        watcher = Node("start_order_watcher", context=context)
        newest = [-1]
        watcher.create_subscription(
            Clock, "/clock", lambda msg: newest.__setitem__(
                0, max(newest[0], msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)),
            qos.CLOCK)
        executor = EventsExecutor(context=context)
        executor.add_node(watcher)
        for index, name in enumerate(order):
            if index:
                time.sleep(delays[index - 1])  # the start order under test, not a wait
            started[name] = NodeProcess(name, ["--ros-args", "--params-file", str(config)],
                                        env, tmp_path, tag=tag)
        last_start = time.monotonic()
        plant = started["plant"]

        def logs() -> str:
            return "\n".join(f"--- {name}\n{process.log_tail()}"
                             for name, process in started.items())

        # Stepped: a /clock past t_0 arrived, or the plant already finished (a short run can
        # end before this process's /clock subscription matches the new plant process).
        while (newest[0] < DT_NS and plant.running()
               and time.monotonic() - last_start < 10.0):
            executor.spin_once(timeout_sec=0.05)
        assert newest[0] >= DT_NS or "finished at t = 0.5 s" in plant.stderr, \
            f"{tag}: no step within 10 s of the last start\n{logs()}"
        # A safety net only: 500 steps of four processes take ~1 s on an idle machine.
        assert plant.wait(timeout=120.0) == 0, logs()
        assert "finished at t = 0.5 s" in plant.stderr, logs()
        executor.shutdown()
        watcher.destroy_node()
    finally:
        for process in started.values():
            process.kill()
        context.try_shutdown()


@pytest.mark.parametrize("order, delay", [("plant_first", 1.0), ("plant_last", 0.0),
                                          ("translational_last", 2.0)])
def test_the_graph_steps_whatever_the_start_order(tmp_path, order: str, delay: float) -> None:
    run_graph_in_order(tmp_path, ORDERS[order], [delay] * 3, f"{order}_{delay:g}")


@pytest.mark.stress
@pytest.mark.timeout(1800)  # 20 rounds of up to ~25 s each
@pytest.mark.parametrize("order", sorted(ORDERS))
def test_the_graph_steps_whatever_the_start_order_20_rounds(tmp_path, order: str) -> None:
    """20 rounds of each order, delays drawn from 0-3 s (seeded: the same every run)."""
    rng = np.random.default_rng(sorted(ORDERS).index(order))
    for round_index in range(20):
        delays = list(rng.choice([0.0, 0.0, 0.05, 0.2, 0.5, 1.0, 2.0, 3.0], size=3))
        run_graph_in_order(tmp_path, ORDERS[order], delays, f"{order}_{round_index}")
