"""Faults in process (issue 8): every one is reported on /diagnostics (level, name, message)
once per episode, no node publishes a NaN, and the plant's state stays finite.

Plant-only tests drive the real PlantNode with a scripted controller in the test; closed-loop
tests run the real graph (``build_graph``) and inject the fault. Expectations come from the
core (``core.plant.step``, ``core.reference.run_discrete``), never from a previous run.
``diagnostics_period`` is set to an hour where the number of reports is asserted, so the
throttle, not the machine's speed, decides what is published.
"""
from __future__ import annotations

import dataclasses
import inspect
import math
import time
from collections.abc import Callable

import messages as conversions
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import (
    AccelStamped,
    PoseStamped,
    QuaternionStamped,
    TwistStamped,
    Vector3Stamped,
    WrenchStamped,
)
from hypothesis import example, given, settings
from hypothesis import strategies as st
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from trajstab_ros.contract import codec, qos, topics
from trajstab_ros.core import attitude, scenarios
from trajstab_ros.core import plant as rigid_body
from trajstab_ros.core.config import ConfigError, loop_config_from_parameters
from trajstab_ros.core.reference import LoopDiverged, run_discrete
from trajstab_ros.core.vec3 import xyz, xyzw
from trajstab_ros.nodes.diagnostics import DiagnosticsReporter
from trajstab_ros.nodes.graph import Graph, build_graph, run_lockstep, to_ros_parameters
from trajstab_ros.nodes.lockstep import OutputGate
from trajstab_ros.nodes.plant import PlantNode
from trajstab_ros.nodes.trajectory_manager import TrajectoryManagerNode
from trajstab_ros.nodes.translational_controller import TranslationalControllerNode

DT_NS = 1_000_000
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
HOUR = 3600.0  # diagnostics_period where report counts are asserted
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
NODES = ("plant", "trajectory_manager", "translational_controller", "attitude_controller")


# --------------------------------------------------------------------------- harness


def scenario_parameters(name: str, **overrides) -> dict:
    """A preset's per-node parameters with {node: {...}} overrides; throttle of an hour."""
    for node in NODES:
        overrides.setdefault(node, {})
        overrides[node] = {"diagnostics_period": HOUR, **overrides[node]}
    scenario = scenarios.get_scenario(name)
    overrides = {node: values for node, values in overrides.items()
                 if node in scenario.parameters}
    return {node: dict(values) for node, values in
            scenario.with_parameters(overrides).parameters.items()}


@dataclasses.dataclass
class Status:
    level: bytes
    name: str
    message: str
    values: dict[str, str]
    stamp_ns: int


_VECTORS: dict[type, Callable] = {
    PoseStamped: lambda m: (m.pose.position.x, m.pose.position.y, m.pose.position.z,
                            m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                            m.pose.orientation.w),
    TwistStamped: lambda m: (m.twist.linear.x, m.twist.linear.y, m.twist.linear.z,
                             m.twist.angular.x, m.twist.angular.y, m.twist.angular.z),
    AccelStamped: lambda m: (m.accel.linear.x, m.accel.linear.y, m.accel.linear.z,
                             m.accel.angular.x, m.accel.angular.y, m.accel.angular.z),
    Vector3Stamped: lambda m: (m.vector.x, m.vector.y, m.vector.z),
    WrenchStamped: lambda m: (m.wrench.force.x, m.wrench.force.y, m.wrench.force.z,
                              m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z),
    QuaternionStamped: lambda m: (m.quaternion.x, m.quaternion.y, m.quaternion.z,
                                  m.quaternion.w),
}
CHAIN = {
    "plant/pose": PoseStamped, "plant/twist": TwistStamped,
    "trajectory/velocity_setpoint": TwistStamped, "trajectory/accel_setpoint": AccelStamped,
    "trajectory/error": Vector3Stamped, "control/force": WrenchStamped,
    "control/torque": WrenchStamped, "attitude/setpoint": QuaternionStamped,
}


class Listener(Node):
    """Everything published on the chain topics (stamp, every float) and /diagnostics.

    A reader of the chain as the contract says: a message with the stamp of the previous
    one on its topic is a re-send (the plant sends the state it waits on again when a
    subscription joins); it must repeat that message exactly, and is counted in ``resent``
    instead of kept."""

    def __init__(self, context) -> None:
        super().__init__("robustness_listener", context=context)
        self.stamps: dict[str, list[int]] = {topic: [] for topic in CHAIN}
        self.rows: dict[str, list[tuple[float, ...]]] = {topic: [] for topic in CHAIN}
        self.resent: dict[str, int] = {topic: 0 for topic in CHAIN}
        self.statuses: list[Status] = []
        for topic, message_type in CHAIN.items():
            self.create_subscription(message_type, topic,
                                     lambda msg, topic=topic: self._on_chain(topic, msg),
                                     KEEP_ALL)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics,
                                 QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                                            reliability=ReliabilityPolicy.RELIABLE))

    def _on_chain(self, topic: str, msg) -> None:
        stamp, row = conversions.stamp_to_ns(msg.header.stamp), _VECTORS[type(msg)](msg)
        stamps = self.stamps[topic]
        if stamps and stamps[-1] == stamp and topic != "attitude/setpoint":
            assert np.array_equal(row, self.rows[topic][-1], equal_nan=True), topic
            self.resent[topic] += 1
            return
        stamps.append(stamp)
        self.rows[topic].append(row)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        stamp = conversions.stamp_to_ns(msg.header.stamp)
        self.statuses.extend(
            Status(s.level, s.name, s.message, {kv.key: kv.value for kv in s.values}, stamp)
            for s in msg.status)

    def values(self, topic: str) -> np.ndarray:
        return np.array(self.rows[topic], dtype=float).reshape(len(self.rows[topic]), -1)

    def reports(self, name: str, level: bytes | None = None) -> list[Status]:
        return [s for s in self.statuses
                if s.name == name and (level is None or s.level == level)]

    def non_finite(self, skip: Callable[[str, int], bool] = lambda topic, stamp: False
                   ) -> list[tuple[str, int]]:
        """(topic, stamp) of every published message holding a NaN or inf."""
        return [(topic, stamp) for topic in CHAIN
                for stamp, row in zip(self.stamps[topic], self.rows[topic], strict=True)
                if not all(map(math.isfinite, row)) and not skip(topic, stamp)]


class ScriptedController(Node):
    """Answers every plant/twist with ``command(k)`` -> (force, torque) on control/force and
    control/torque (stamp of the state); ``None`` from ``command`` answers nothing."""

    def __init__(self, context, command: Callable[[int], tuple | None], torque: bool) -> None:
        super().__init__("scripted_controller", context=context)
        self.command = command
        self._force = self.create_publisher(WrenchStamped, "control/force",
                                            qos.CHAIN_PUBLISHER)
        self._torque = (self.create_publisher(WrenchStamped, "control/torque",
                                              qos.CHAIN_PUBLISHER) if torque else None)
        self.create_subscription(TwistStamped, "plant/twist", self._on_twist,
                                 qos.CHAIN_SUBSCRIPTION)

    def _on_twist(self, msg: TwistStamped) -> None:
        t_ns = conversions.stamp_to_ns(msg.header.stamp)
        answer = self.command(t_ns // DT_NS)
        if answer is not None:
            self.send(t_ns, *answer)

    def send(self, t_ns: int, force, torque=(0.0, 0.0, 0.0)) -> None:
        for publisher, field, values in ((self._force, "force", force),
                                         (self._torque, "torque", torque)):
            if publisher is None:
                continue
            msg = WrenchStamped()
            msg.header.stamp = conversions.ns_to_stamp(t_ns)
            msg.header.frame_id = "world"
            vector = getattr(msg.wrench, field)
            vector.x, vector.y, vector.z = (float(v) for v in values)
            publisher.publish(msg)


def plant_parameters(**overrides) -> dict:
    """The q2 plant (from rest at [18, 0, 0]) with overrides, short and throttled an hour."""
    return {**scenario_parameters("q2")["plant"], "duration": 0.03,
            "wait_for_subscribers": 1, **overrides}


def start_graph(spinner, parameters: dict) -> Graph:
    graph = build_graph(spinner.context, parameters)
    for node in graph.nodes:
        spinner.add(node)
    return graph


def finish(spinner, plant: PlantNode, listener: Listener, answered: tuple[str, ...],
           timeout: float = 60.0) -> None:
    """Spin until the plant is done and ``answered`` topics hold the answer to its last state."""
    assert spinner.spin_until(plant.done.done, timeout=timeout), plant.step_count
    last = plant.stamp_ns
    assert spinner.spin_until(lambda: all(
        listener.stamps[topic] and listener.stamps[topic][-1] == last for topic in answered),
        timeout=10.0), {topic: listener.stamps[topic][-1:] for topic in answered}


def assert_state_finite(plant: PlantNode) -> None:
    state = plant.state
    for vector in (state.position, state.velocity, state.quaternion, state.angular_velocity):
        assert np.all(np.isfinite(vector)), state


def assert_one_episode(listener: Listener, name: str, level: bytes, *needles: str) -> Status:
    """Exactly one report at ``level`` (the throttle is an hour), its message naming every
    needle, and one OK that ends the episode after it."""
    reports = listener.reports(name)
    faults = [s for s in reports if s.level == level]
    assert len(faults) == 1, [(s.level, s.message) for s in reports]
    for needle in needles:
        assert needle in faults[0].message, faults[0].message
    after = reports[reports.index(faults[0]) + 1:]
    assert [s.level for s in after] == [OK], [(s.level, s.message) for s in after]
    return faults[0]


# --------------------------------------------------------------------------- commands


GOOD_FORCE = np.array([1.5, -2.0, 0.5])
BAD_STEPS = (10, 11, 12)  # one episode of three rejected commands


@pytest.mark.parametrize("kind, bad, policy, needle", [
    ("force", (math.nan, 0.0, 0.0), "hold", "force is not finite"),
    ("force", (0.0, -math.inf, 0.0), "zero", "force is not finite"),
    ("force", (2.0e6, 0.0, 0.0), "hold", "exceeds max_force = 1e+06 N"),
    ("torque", (0.0, 0.0, math.nan), "zero", "torque is not finite"),
    ("torque", (0.0, 2.0e4, 0.0), "hold", "exceeds max_torque = 10000 N*m"),
])
def test_rejected_command_never_reaches_the_integrator(
        spinner, kind: str, bad: tuple, policy: str, needle: str) -> None:
    def good(k: int) -> tuple[np.ndarray, np.ndarray]:
        # Different every step, so 'hold' (the last valid) and 'zero' are distinguishable.
        return GOOD_FORCE * (1.0 + 0.1 * k), GOOD_FORCE[::-1] * (1.0 - 0.05 * k)

    def command(k: int):
        force, torque = good(k)
        if k in BAD_STEPS:
            return (bad, torque) if kind == "force" else (force, bad)
        return force, torque

    listener = spinner.add(Listener(spinner.context))
    spinner.add(ScriptedController(spinner.context, command, torque=True))
    plant = spinner.add(PlantNode(context=spinner.context, parameter_overrides=to_ros_parameters(
        plant_parameters(invalid_command=policy))))
    finish(spinner, plant, listener, ("plant/pose",))

    # The states are those of core.plant.step under the commands the policy lets through.
    config = loop_config_from_parameters(scenario_parameters("q2")).plant
    state, expected = config.initial_state, [config.initial_state]
    held = good(BAD_STEPS[0] - 1)
    for k in range(plant.step_count):
        force, torque = good(k)
        if k in BAD_STEPS:
            replacement = held[0 if kind == "force" else 1] if policy == "hold" else np.zeros(3)
            force, torque = (replacement, torque) if kind == "force" else (force, replacement)
        state = rigid_body.step(state, config.params, xyz(force), xyz(torque), config.dt)
        expected.append(state)
    poses = listener.values("plant/pose")
    assert len(poses) == plant.step_count + 1 == 31
    np.testing.assert_allclose(poses[:, :3], [s.position for s in expected], rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(listener.values("plant/twist")[:, :3],
                               [s.velocity for s in expected], rtol=0, atol=1e-12)
    assert plant.stats.invalid == len(BAD_STEPS)

    fault = assert_one_episode(listener, f"plant: invalid_{kind}", ERROR,
                               f"rejected control/{kind}", needle,
                               "the last valid one" if policy == "hold" else "zero")
    assert fault.stamp_ns == BAD_STEPS[0] * DT_NS and fault.values["invalid_command"] == policy
    # The plant published no NaN (the injected commands themselves aside).
    assert listener.non_finite(lambda topic, stamp: topic.startswith("control/")) == []
    assert_state_finite(plant)


def test_dead_controller_in_lockstep_holds_the_command_then_the_loop_resumes(spinner) -> None:
    """The translational controller dies mid-run: the plant holds its last force at the
    command_timeout pace (ERROR once), a new controller node resumes the loop (OK)."""
    # command_timeout 0.2 s: a held step is a timeout; with 0.05 s a scheduler stall of a
    # loaded machine also timed out a step the new controller answered (a second episode).
    parameters = scenario_parameters("q2", plant={"duration": 0.3, "command_timeout": 0.2})
    listener = spinner.add(Listener(spinner.context))
    graph = start_graph(spinner, parameters)
    plant = graph.plant
    assert spinner.spin_until(lambda: plant.step_count >= 100, timeout=60.0)
    dead = graph.translational_controller
    spinner.executor.remove_node(dead)
    spinner.nodes.remove(dead)
    dead.destroy_node()

    assert spinner.spin_until(lambda: plant.stats.timeouts >= 3, timeout=30.0)
    # Held, exactly: the last force the dead controller published.
    np.testing.assert_array_equal(plant.applied_force, listener.values("control/force")[-1, :3])
    assert listener.reports("plant: command_timeout", ERROR)

    reborn = spinner.add(TranslationalControllerNode(
        context=spinner.context,
        parameter_overrides=to_ros_parameters(parameters["translational_controller"])))
    finish(spinner, plant, listener, ("control/force", "control/torque", "trajectory/error"))
    assert reborn.answered > 0 and plant.exit_code == 0 and plant.failure is None

    samples = plant.step_count + 1
    assert samples == 301
    everything = list(range(0, samples * DT_NS, DT_NS))
    for topic in ("plant/pose", "plant/twist", "trajectory/error", "control/torque"):
        assert listener.stamps[topic] == everything, topic
    forces = listener.stamps["control/force"]
    assert forces == sorted(set(forces))  # each stamp answered at most once, in order
    missing = sorted(set(everything) - set(forces))
    assert missing == list(range(missing[0], missing[-1] + DT_NS, DT_NS))  # one gap
    # Every missing answer was a held step; the stamp the new node answered first may have
    # timed out just before (then its answer came late and was ignored).
    assert len(missing) <= plant.stats.timeouts <= len(missing) + 1
    # Every state of the gap is the core's RK4 step from the one before under the held
    # force (the last one the dead controller sent) and the torque the attitude controller
    # answered for it: held at every step, not only where it was looked at (a zero or a
    # stale force would move the velocity by |F|/m·dt ≈ 1e-3 m/s a step).
    config = loop_config_from_parameters(parameters).plant
    held = listener.values("control/force")[forces.index(missing[0] - DT_NS), :3]
    pose, twist = listener.values("plant/pose"), listener.values("plant/twist")
    torque = listener.values("control/torque")[:, 3:6]
    for k in (stamp // DT_NS for stamp in missing):
        rotation = attitude.quat_to_matrix(pose[k, 3:7])
        state = rigid_body.RigidBodyState(xyz(pose[k, :3]), xyz(twist[k, :3]),
                                          xyzw(pose[k, 3:7]), xyz(rotation.T @ twist[k, 3:6]))
        after = rigid_body.measure(rigid_body.step(state, config.params, xyz(held),
                                                   xyz(torque[k]), config.dt))
        np.testing.assert_allclose(pose[k + 1, :3], after.position, rtol=0, atol=1e-9)
        np.testing.assert_allclose(twist[k + 1, :3], after.linear_velocity, rtol=0, atol=1e-9)
        np.testing.assert_allclose(twist[k + 1, 3:6], after.angular_velocity, rtol=0,
                                   atol=1e-9)

    assert_one_episode(listener, "plant: command_timeout", ERROR, "no control/force",
                       "command_timeout = 0.2 s", "last command held")
    assert listener.non_finite() == []
    assert_state_finite(plant)


def test_realtime_stale_commands_are_detected_by_their_stamps(spinner) -> None:
    answering = [True]
    listener = spinner.add(Listener(spinner.context))
    controller = spinner.add(ScriptedController(
        spinner.context, lambda k: (GOOD_FORCE, np.zeros(3)) if answering[0] else None,
        torque=True))
    plant = spinner.add(PlantNode(context=spinner.context, parameter_overrides=to_ros_parameters(
        plant_parameters(mode="realtime", rate=200.0, command_timeout=0.05, duration=0.0))))
    assert spinner.spin_until(lambda: plant.step_count >= 20, timeout=30.0)
    # A command for an older state than the newest applied is ignored, not applied.
    stale_before = plant.stats.stale
    controller.send(0, (1.0e3, 0.0, 0.0))
    assert spinner.spin_until(lambda: plant.stats.stale > stale_before, timeout=10.0)
    np.testing.assert_array_equal(plant.applied_force, GOOD_FORCE)

    answering[0] = False
    seen = len(listener.statuses)
    name = "plant: stale_command"
    assert spinner.spin_until(lambda: any(
        s.name == name and s.level == ERROR for s in listener.statuses[seen:]), timeout=30.0)
    fault = [s for s in listener.statuses[seen:] if s.name == name][0]
    assert "control/force and control/torque older than command_timeout = 0.05 s" in \
        fault.message, fault.message
    assert float(fault.values["force_age_s"]) > 0.05
    answering[0] = True
    seen = len(listener.statuses)
    assert spinner.spin_until(lambda: any(
        s.name == name and s.level == OK for s in listener.statuses[seen:]), timeout=30.0)
    assert listener.non_finite() == []
    assert_state_finite(plant)


def test_a_restarted_controller_holds_its_first_answer_until_its_subscribers_match(
        spinner) -> None:
    """wait_for_subscribers = 2 on control/force: with one subscription the answer is held
    (not published into a graph that would miss it) for longer than the gate's settle time,
    with the second it goes out, once, to both."""
    listener = spinner.add(Listener(spinner.context))  # subscription 1 on control/force
    source = spinner.add(Node("state_source", context=spinner.context))
    inputs = {topic: source.create_publisher(message_type, topic, qos.CHAIN_PUBLISHER)
              for topic, message_type in (("plant/twist", TwistStamped),
                                          ("trajectory/velocity_setpoint", TwistStamped),
                                          ("trajectory/accel_setpoint", AccelStamped))}
    controller = spinner.add(TranslationalControllerNode(
        context=spinner.context, parameter_overrides=to_ros_parameters({
            **scenario_parameters("q2")["translational_controller"],
            "wait_for_subscribers": 2})))
    # Volatile chain: the inputs reach the controller only once its subscriptions matched.
    assert spinner.spin_until(lambda: all(p.get_subscription_count() >= 1
                                          for p in inputs.values())
                              and controller.count_subscribers("control/force") == 1,
                              timeout=10.0)
    t_ns = 7 * DT_NS
    for topic, publisher in inputs.items():
        msg = CHAIN[topic]()
        msg.header.stamp = conversions.ns_to_stamp(t_ns)
        publisher.publish(msg)
    # Reliable: once acknowledged, every input is in the controller's readers, so the
    # spinning below hands it the complete set at once.
    for publisher in inputs.values():
        assert publisher.wait_for_all_acked(Duration(seconds=10.0))
    settle = inspect.signature(OutputGate).parameters["settle"].default  # the node's (wall s)
    held_until = time.monotonic() + settle + 0.2
    spinner.spin_until(lambda: listener.stamps["control/force"]
                       or time.monotonic() > held_until, timeout=10.0)
    assert listener.stamps["control/force"] == [] and controller.answered == 0, \
        "answered with one of the two subscriptions"

    plant_side = spinner.add(Node("second_subscriber", context=spinner.context))
    second: list[int] = []
    plant_side.create_subscription(
        WrenchStamped, "control/force",
        lambda msg: second.append(conversions.stamp_to_ns(msg.header.stamp)),
        qos.CHAIN_SUBSCRIPTION)
    assert spinner.spin_until(lambda: listener.stamps["control/force"] and second,
                              timeout=10.0)
    assert listener.stamps["control/force"] == [t_ns] == second
    assert listener.resent["control/force"] == 0 and controller.answered == 1


# --------------------------------------------------------------------------- divergence


def test_divergence_stops_the_plant_where_the_reference_loop_diverges(spinner) -> None:
    parameters = scenario_parameters("q2", plant={"duration": 0.3, "envelope_speed": 16.0})
    with pytest.raises(LoopDiverged) as diverged:
        run_discrete(loop_config_from_parameters(parameters))
    reference = diverged.value.run
    listener = spinner.add(Listener(spinner.context))
    graph = start_graph(spinner, parameters)
    result = run_lockstep(graph, spinner.executor, timeout=60.0)
    plant = graph.plant

    # Stopped at the same step as the core's loop, for the same reason; exit code 1.
    assert plant.finished and plant.exit_code == 1 and result.failure == plant.failure
    assert plant.failure == str(diverged.value)  # the reference loop's words
    assert plant.step_count == len(reference) - 1 == 41
    # Every published state is one of the reference's (the one outside was not published).
    np.testing.assert_array_equal(listener.stamps["plant/pose"],
                                  np.arange(len(reference)) * DT_NS)
    np.testing.assert_allclose(listener.values("plant/pose")[:, :3], reference.position,
                               rtol=0, atol=1e-9)
    speeds = np.linalg.norm(listener.values("plant/twist")[:, :3], axis=1)
    assert speeds.max() <= 16.0
    assert spinner.spin_until(lambda: listener.reports("plant: diverged"))
    (report,) = listener.reports("plant: diverged")
    assert report.level == ERROR and report.message == plant.failure
    assert report.values["quantity"] == "speed" and report.values["parameter"] == \
        "envelope_speed"
    assert listener.non_finite() == []
    assert_state_finite(plant)


# --------------------------------------------------------------------------- bad states


def _nan_quaternion(pose, twist):
    pose.pose.orientation.w = math.nan


def _non_unit_quaternion(pose, twist):
    q = pose.pose.orientation
    q.x, q.y, q.z, q.w = 1.1 * q.x, 1.1 * q.y, 1.1 * q.z, 1.1 * q.w


def _nan_position(pose, twist):
    pose.pose.position.x = math.nan


def _nan_velocity(pose, twist):
    twist.twist.linear.y = math.nan


def _inf_angular_velocity(pose, twist):
    twist.twist.angular.z = -math.inf


BAD_STATE_STEP = 30


@pytest.mark.parametrize("corrupt, needle", [
    (_nan_quaternion, "pose.orientation is not finite"),
    (_non_unit_quaternion, "pose.orientation is not a unit quaternion: |q| = 1.1"),
    (_nan_position, "pose.position is not finite"),
    (_nan_velocity, "twist.linear is not finite"),
    (_inf_angular_velocity, "twist.angular is not finite"),
], ids=["nan_quaternion", "non_unit_quaternion", "nan_position", "nan_velocity",
        "inf_angular_velocity"])
def test_bad_state_is_rejected_and_the_plant_timeout_holds(
        spinner, monkeypatch, corrupt, needle: str) -> None:
    """A bad measurement (injected into what the plant publishes, as a faulty driver would)
    is rejected by every node that reads it; nothing answers its stamp, so in lockstep the
    plant steps once with the last commands held, and the loop goes on."""
    bad_stamp = BAD_STATE_STEP * DT_NS
    original = codec.measurement_to_cdr

    def faulty(measurement, t_ns, frame_id):
        if t_ns != bad_stamp:
            return original(measurement, t_ns, frame_id)
        # The plant publishes CDR bytes: corrupt the typed messages, then serialise them.
        pose, twist = conversions.measurement_to_msgs(measurement, t_ns, frame_id)
        corrupt(pose, twist)
        return serialize_message(pose), serialize_message(twist)

    monkeypatch.setattr(codec, "measurement_to_cdr", faulty)  # what the plant calls
    # command_timeout 0.5 s: the one timeout is the bad stamp's; with 0.05 s a scheduler stall
    # of the loaded test machine passed for a second one (1 run in 3 at load 10).
    parameters = scenario_parameters("q2", plant={"duration": 0.08, "command_timeout": 0.5})
    listener = spinner.add(Listener(spinner.context))
    graph = start_graph(spinner, parameters)
    plant = graph.plant
    finish(spinner, plant, listener, ("control/force", "control/torque", "trajectory/error"))

    everything = list(range(0, (plant.step_count + 1) * DT_NS, DT_NS))
    assert len(everything) == 81
    answered = [stamp for stamp in everything if stamp != bad_stamp]
    assert listener.stamps["plant/pose"] == everything
    for topic in ("trajectory/velocity_setpoint", "trajectory/accel_setpoint",
                  "trajectory/error", "control/force", "control/torque"):
        assert listener.stamps[topic] == answered, topic
    assert plant.stats.timeouts == 1
    for node in ("trajectory_manager", "attitude_controller"):
        fault = assert_one_episode(listener, f"{node}: invalid_state", ERROR,
                                   "rejected plant/pose + plant/twist", needle)
        assert fault.stamp_ns == bad_stamp
    assert_one_episode(listener, "plant: command_timeout", ERROR, "no control/force")
    # No node published a NaN (the injected state itself aside).
    assert listener.non_finite(lambda topic, stamp: stamp == bad_stamp
                               and topic.startswith("plant/")) == []
    assert_state_finite(plant)


def test_bad_attitude_setpoint_is_ignored(spinner) -> None:
    parameters = scenario_parameters("q2", plant={"duration": 0.05})
    listener = spinner.add(Listener(spinner.context))
    source = spinner.add(Node("setpoint_source", context=spinner.context))
    # Latched and sent before the attitude controller exists: it still gets it.
    setpoint = source.create_publisher(QuaternionStamped, "attitude/setpoint", qos.LATCHED)
    msg = QuaternionStamped()
    msg.quaternion.x, msg.quaternion.w = math.nan, 1.0
    setpoint.publish(msg)
    graph = start_graph(spinner, parameters)
    finish(spinner, graph.plant, listener, ("control/torque",))
    assert spinner.spin_until(lambda: listener.reports("attitude_controller: invalid_setpoint"))
    (fault,) = listener.reports("attitude_controller: invalid_setpoint")
    assert fault.level == ERROR and "attitude/setpoint.quaternion is not finite" in \
        fault.message and "target unchanged" in fault.message
    # The target stayed the parameter's: the torques are the reference loop's.
    reference = run_discrete(loop_config_from_parameters(parameters))
    np.testing.assert_allclose(listener.values("control/torque")[:, 3:], reference.torque,
                               rtol=0, atol=1e-9)
    assert listener.non_finite(lambda topic, stamp: topic == "attitude/setpoint") == []


def test_a_force_that_overflows_is_reported_and_not_published(spinner) -> None:
    """Finite inputs whose force overflows (m·a_ff with a_ff = 1.7e308 m/s² is inf): an
    invalid_force ERROR and nothing on control/force for that stamp; the next stamp, with
    a finite force, is answered (so the first answer, had it gone out, would be there:
    one reliable writer delivers in order)."""
    listener = spinner.add(Listener(spinner.context))
    source = spinner.add(Node("overflow_source", context=spinner.context))
    inputs = {topic: source.create_publisher(CHAIN[topic], topic, qos.CHAIN_PUBLISHER)
              for topic in ("plant/twist", "trajectory/velocity_setpoint",
                            "trajectory/accel_setpoint")}
    controller = spinner.add(TranslationalControllerNode(
        context=spinner.context, parameter_overrides=to_ros_parameters(
            scenario_parameters("q2")["translational_controller"])))
    assert spinner.spin_until(lambda: all(p.get_subscription_count() >= 1
                                          for p in inputs.values())
                              and controller.count_subscribers("control/force") >= 1)
    mass = scenario_parameters("q2")["translational_controller"]["mass"]
    huge = 1.7e308
    assert math.isfinite(huge) and not math.isfinite(mass * huge)  # the premise
    bad_ns, good_ns = 3 * DT_NS, 4 * DT_NS
    for t_ns, accel in ((bad_ns, huge), (good_ns, 1.0)):
        for topic, publisher in inputs.items():
            msg = CHAIN[topic]()
            msg.header.stamp = conversions.ns_to_stamp(t_ns)
            msg.header.frame_id = "world"
            if topic == "trajectory/accel_setpoint":
                msg.accel.linear.x = accel
            publisher.publish(msg)
    assert spinner.spin_until(lambda: listener.stamps["control/force"] == [good_ns]
                              and listener.reports("translational_controller: invalid_force")
                              ), (listener.stamps["control/force"], controller.answered)
    (fault,) = listener.reports("translational_controller: invalid_force")
    assert fault.level == ERROR and fault.stamp_ns == bad_ns
    assert "not published: force is not finite" in fault.message, fault.message
    np.testing.assert_array_equal(listener.values("control/force")[0, :3], [mass, 0.0, 0.0])
    assert listener.non_finite() == []


# --------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("case, scenario, overrides, node", [
    ("circle centre", "q1", {"plant": {"initial_position": [-7.0, -5.0, 0.0]}},
     "trajectory_manager"),
    ("cylinder axis (x = y = 0)", "q2", {"plant": {"initial_position": [0.0, 0.0, 10.0]}},
     "trajectory_manager"),
    ("parallel normals", "q2", {"trajectory_manager": {
        "curve.surface2.normal": [1.0, 0.0, 0.0], "curve.surface2.offset": -20.0}},
     "trajectory_manager"),
    ("q2 attitude at pi", "q2", {"plant": {"initial_rotvec": [0.0, math.pi, 0.0]},
                                 "attitude_controller": {"target_rotvec": [0.0, 0.0, 0.0]}},
     "attitude_controller"),
    ("q3 attitude at pi", "q3", {"plant": {"initial_rotvec": [0.0, math.pi, 0.0]},
                                 "attitude_controller": {"target_rotvec": [0.0, 0.0, 0.0]}},
     "attitude_controller"),
], ids=["circle_centre", "cylinder_axis", "parallel_normals", "q2_attitude_at_pi",
        "q3_attitude_at_pi"])
def test_singular_geometry_gives_bounded_commands_and_a_warning(
        spinner, case: str, scenario: str, overrides: dict, node: str) -> None:
    overrides.setdefault("plant", {})
    overrides["plant"] = {"duration": 0.02, **overrides["plant"]}
    parameters = scenario_parameters(scenario, **overrides)
    listener = spinner.add(Listener(spinner.context))
    graph = start_graph(spinner, parameters)
    answered = ("control/force",) + (("control/torque",) if graph.attitude_controller else ())
    finish(spinner, graph.plant, listener, answered)

    warnings = listener.reports(f"{node}: singular", WARN)
    assert len(warnings) == 1, (case, [s.message for s in listener.statuses])
    assert "singular point" in warnings[0].message and "bounded" in warnings[0].message
    assert warnings[0].stamp_ns == 0
    # Bounded: every state answered, every command finite and accepted by the plant.
    for topic in answered + ("trajectory/error",):
        assert len(listener.stamps[topic]) == graph.plant.step_count + 1, topic
    assert graph.plant.stats.invalid == 0 and graph.plant.stats.timeouts == 0
    assert listener.non_finite() == []
    assert_state_finite(graph.plant)
    assert not any(s.level == ERROR for s in listener.statuses), case


# --------------------------------------------------------------------------- parameters


def q1_with_expression(expression: str = "(x-10)**2 + (y-10)**2 - 36") -> dict:
    """q1's trajectory manager with phi3 written as an expression."""
    values = scenario_parameters("q1")["trajectory_manager"]
    for key in ("phi3.center", "phi3.radius"):
        del values[key]
    return {**values, "phi3.shape": "expression", "phi3.expression": expression}


@pytest.mark.parametrize("change, needle", [
    ({"phi1.shape": "hexagon"}, "'phi1.shape': 'hexagon' is not one of"),
    ({"phi2.switch": "sometimes"}, "'phi2.switch'"),
    ({"phi3.expression": "(x-10)**2 +"}, "'phi3.expression'"),
    ({"phi3.expression": "x + q"}, "'phi3.expression'"),
    ({"k_e": -10.0}, "'k_e'"),
    ({"segments": ["phi1", "phi9"]}, "unknown segment 'phi9'"),
    ({"phi1.radius": None}, "'phi1.radius': is required"),
])
def test_bad_trajectory_configuration_stops_the_node_at_start(ros_context, change, needle):
    values = {**q1_with_expression(), **change}
    values = {name: value for name, value in values.items() if value is not None}
    with pytest.raises(ConfigError) as error:
        TrajectoryManagerNode(context=ros_context,
                              parameter_overrides=to_ros_parameters(values))
    text = str(error.value)
    assert text.startswith("trajectory_manager: parameter ") and "\n" not in text
    assert needle in text, text


def test_initial_state_outside_the_envelope_stops_the_plant_at_start(ros_context) -> None:
    with pytest.raises(ConfigError, match="'envelope_position': the initial state is outside "
                       "the envelope: position 18 m beyond envelope_position = 10 m"):
        PlantNode(context=ros_context, parameter_overrides=to_ros_parameters(
            plant_parameters(envelope_position=10.0)))


def test_bad_values_at_run_time_are_rejected_with_a_reason(spinner) -> None:
    trajectory = spinner.add(TrajectoryManagerNode(
        context=spinner.context, parameter_overrides=to_ros_parameters(q1_with_expression())))
    plant = spinner.add(PlantNode(context=spinner.context, parameter_overrides=to_ros_parameters(
        plant_parameters(wait_for_subscribers=100))))
    client_node = spinner.add(Node("param_client", context=spinner.context))
    clients = {name: AsyncParameterClient(client_node, name)
               for name in ("trajectory_manager", "plant")}
    for client in clients.values():
        assert client.wait_for_services(timeout_sec=10.0)

    rejections = [
        ("trajectory_manager", "phi3.expression", "(x-10)**2 +", "phi3.expression"),
        ("trajectory_manager", "phi3.expression", "x + q", "phi3.expression"),
        ("trajectory_manager", "phi1.shape", "line", "read-only"),
        ("trajectory_manager", "k_e", -10.0, "k_e"),
        ("trajectory_manager", "segments", ["phi1", "phi9"], "unknown segment 'phi9'"),
        ("trajectory_manager", "phi1.radius", None, "cannot be undeclared"),  # rclpy's
        ("plant", "max_force", -1.0, "max_force"),
        ("plant", "invalid_command", "drop", "invalid_command"),
        ("plant", "envelope_position", 10.0, "the current state is outside the envelope"),
        ("plant", "diagnostics_period", 0.0, "diagnostics_period"),
    ]
    for node, name, value, needle in rejections:
        parameter = Parameter(name) if value is None else Parameter(name, value=value)
        future = clients[node].set_parameters([parameter])
        assert spinner.spin_until(future.done, timeout=10.0)
        (result,) = future.result().results
        assert not result.successful, (node, name, value)
        assert needle in result.reason, (name, value, result.reason)
    # The old values stayed.
    assert trajectory.get_parameter("phi3.expression").value == "(x-10)**2 + (y-10)**2 - 36"
    assert trajectory.get_parameter("k_e").value == 10.0
    assert plant.get_parameter("invalid_command").value == "hold"
    assert plant.get_parameter("envelope_position").value == 1000.0


# --------------------------------------------------------------------------- adapters


def test_diagnostics_reporter_publishes_an_episode_once_and_clears_it(spinner) -> None:
    listener = spinner.add(Listener(spinner.context))
    node = spinner.add(Node("reporter", context=spinner.context))
    reporter = DiagnosticsReporter(node, throttle=HOUR)
    for k in range(50):  # a persisting fault whose details change every time
        reporter.report("fault", ERROR, f"bad at step {k}", {"k": k}, stamp_ns=k)
    reporter.report("fault", WARN, "less bad", stamp_ns=50)  # a new level: a new episode
    reporter.clear("fault", "fine", stamp_ns=51)
    reporter.clear("fault", "fine again")  # no episode open: nothing
    assert spinner.spin_until(lambda: len(listener.statuses) >= 3)
    spinner.spin_until(lambda: False, timeout=0.2)  # nothing else arrives
    assert [(s.level, s.message, s.stamp_ns) for s in listener.statuses] == [
        (ERROR, "bad at step 0", 0), (WARN, "less bad", 50), (OK, "fine", 51)]
    assert listener.statuses[0].name == "reporter: fault"
    assert listener.statuses[0].values == {"count": "1", "k": "0"}
    assert listener.statuses[2].values == {"previous_count": "1"}
    assert reporter.published == 3


anything = st.floats(allow_nan=True, allow_infinity=True, width=64)
# Mostly plausible values, so both outcomes (refused, accepted) are drawn often.
value = st.one_of(anything, st.floats(-1e3, 1e3))
unit = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda v: math.hypot(*v) > 0.1).map(lambda v: [x / math.hypot(*v) for x in v])
# Unit quaternions scaled by 1 + ε, |ε| up to 3e-6: either side of the 1e-6 tolerance.
scaled_unit = st.tuples(unit, st.floats(-3e-6, 3e-6)).map(
    lambda qe: [x * (1.0 + qe[1]) for x in qe[0]])


@settings(max_examples=300, deadline=None)
@given(position=st.lists(value, min_size=3, max_size=3),
       quaternion=st.one_of(st.lists(anything, min_size=4, max_size=4), unit, scaled_unit),
       velocity=st.lists(value, min_size=3, max_size=3),
       angular=st.lists(value, min_size=3, max_size=3))
def test_state_adapter_rejects_or_returns_finite_unit_states(position, quaternion, velocity,
                                                             angular) -> None:
    pose, twist = PoseStamped(), TwistStamped()
    p, q = pose.pose.position, pose.pose.orientation
    p.x, p.y, p.z = position
    q.x, q.y, q.z, q.w = quaternion
    v, w = twist.twist.linear, twist.twist.angular
    v.x, v.y, v.z = velocity
    w.x, w.y, w.z = angular
    # What must be refused, decided here: a non-finite value anywhere, an orientation whose
    # norm is off 1 by more than 1e-6; the error names the first bad field, in this order.
    fields = {"pose.position": position, "pose.orientation": quaternion,
              "twist.linear": velocity, "twist.angular": angular}
    bad = [name for name, values in fields.items()
           if not all(map(math.isfinite, values))
           or (name == "pose.orientation" and not abs(math.hypot(*values) - 1.0) <= 1e-6)]
    try:
        measurement = conversions.measurement_from_msgs(pose, twist)
    except conversions.InvalidMessage as error:
        assert bad, f"a valid state was refused: {error}"
        assert str(error).startswith(bad[0]), (str(error), bad)
        return
    assert not bad, f"a state with bad {bad} was accepted"
    for vector in (measurement.position, measurement.quaternion,
                   measurement.linear_velocity, measurement.angular_velocity):
        assert np.all(np.isfinite(vector))
    assert abs(math.hypot(*measurement.quaternion) - 1.0) <= 1e-6
    np.testing.assert_array_equal(measurement.position, position)


@settings(max_examples=200, deadline=None)
@given(values=st.lists(anything, min_size=3, max_size=3), t_ns=st.integers(0, 2**40))
@example(values=[1.0, math.nan, 0.0], t_ns=0)
@example(values=[math.inf, -math.inf, 0.0], t_ns=1)  # their sum is NaN
@example(values=[0.0, 0.0, -math.inf], t_ns=2)
@example(values=[1e308, 1e308, 0.0], t_ns=3)  # finite, though their sum overflows
def test_command_encoders_never_publish_a_non_finite_value(values, t_ns) -> None:
    """The controllers' own encoders (codec.force_to_cdr / torque_to_cdr): a NaN or inf
    anywhere raises InvalidMessage; anything else goes out unchanged, with its stamp."""
    for encode, topic, ours, zero in ((codec.force_to_cdr, topics.FORCE, 0, 3),
                                      (codec.torque_to_cdr, topics.TORQUE, 3, 0)):
        try:
            data = encode(np.array(values), t_ns, "world")
        except codec.InvalidMessage as refused:
            assert not all(map(math.isfinite, values)), refused
            continue
        assert all(map(math.isfinite, values)), f"{encode.__name__} sent {values}"
        sent = codec.decode(topic, data)
        assert sent.stamp_ns == t_ns
        assert sent.values[ours:ours + 3] == tuple(values)
        assert sent.values[zero:zero + 3] == (0.0, 0.0, 0.0)
