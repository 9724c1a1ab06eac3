"""Interoperable QoS (issue 12, point 3): every input of every node accepts a publisher with
ROS's default QoS (rclpy ``QoSProfile(depth=10)``: reliable, volatile, keep_last 10), the
plant closes the loop with such a controller, the controllers answer such inputs with the
core's numbers, late joiners get the state the plant waits on, and a lagging reader holds a
keep-all writer back without losing anything (``nodes.lockstep.Outbox``).

Expectations come from the core (``core.reference.run_discrete``, ``core.plant.step``,
``core.controllers``), never from a previous run.
"""
from __future__ import annotations

import time

import messages as conversions
import numpy as np
import pytest
from geometry_msgs.msg import (
    AccelStamped,
    PoseStamped,
    QuaternionStamped,
    TwistStamped,
    Vector3Stamped,
    WrenchStamped,
)
from rclpy._rclpy_pybind11 import RCLError
from rclpy.node import Node
from rclpy.qos import QoSProfile

from trajstab_ros.contract import qos
from trajstab_ros.contract.ports import message_class
from trajstab_ros.contract.topics import TOPICS
from trajstab_ros.core import attitude, scenarios
from trajstab_ros.core import plant as rigid_body
from trajstab_ros.core.config import attitude_config_from_parameters, loop_config_from_parameters
from trajstab_ros.core.controllers import attitude_command
from trajstab_ros.core.plant import Measurement
from trajstab_ros.core.reference import run_discrete
from trajstab_ros.core.vec3 import xyz, xyzw
from trajstab_ros.nodes.attitude_controller import AttitudeControllerNode
from trajstab_ros.nodes.diagnostics import OK, WARN, DiagnosticsReporter
from trajstab_ros.nodes.graph import NODE_CLASSES, build_graph, run_lockstep, to_ros_parameters
from trajstab_ros.nodes.lockstep import Outbox
from trajstab_ros.nodes.plant import PlantNode
from trajstab_ros.nodes.trajectory_manager import TrajectoryManagerNode
from trajstab_ros.nodes.translational_controller import TranslationalControllerNode

DT_NS = 1_000_000
DEFAULT = QoSProfile(depth=10)  # what rclpy, rclcpp and `ros2 topic pub` offer by default


def q2_parameters(duration: float, **overrides) -> dict[str, dict]:
    overrides.setdefault("plant", {})
    overrides["plant"] = {"duration": duration, **overrides["plant"]}
    scenario = scenarios.get_scenario("q2").with_parameters(overrides)
    return {node: dict(values) for node, values in scenario.parameters.items()}


def stamped(message_type, t_ns: int, field: str | None = None, values=()):
    """A message of ``message_type`` stamped ``t_ns`` (frame world), ``field`` set."""
    msg = message_type()
    msg.header.stamp = conversions.ns_to_stamp(t_ns)
    msg.header.frame_id = "world"
    if field is not None:
        target = msg
        for part in field.split("."):
            target = getattr(target, part)
        target.x, target.y, target.z = (float(v) for v in values)
    return msg


def vector(msg, field: str) -> tuple[float, float, float]:
    for part in field.split("."):
        msg = getattr(msg, part)
    return msg.x, msg.y, msg.z


class Answers(Node):
    """Subscriptions (default QoS unless ``profile``): (stamp, vector) of every message on
    ``topics``."""

    def __init__(self, context, topics: dict[str, tuple[type, str]],
                 profile: QoSProfile = DEFAULT) -> None:
        super().__init__("answers", context=context)
        self.received: dict[str, list[tuple[int, tuple[float, ...]]]] = {t: [] for t in topics}
        for topic, (message_type, field) in topics.items():
            self.create_subscription(
                message_type, topic,
                lambda msg, topic=topic, field=field: self.received[topic].append(
                    (conversions.stamp_to_ns(msg.header.stamp), vector(msg, field))),
                profile)

    def stamps(self, topic: str) -> list[int]:
        return [stamp for stamp, _ in self.received[topic]]

    def values(self, topic: str) -> np.ndarray:
        return np.array([row for _, row in self.received[topic]], dtype=float).reshape(-1, 3)


def all_matched(publishers) -> bool:
    return all(p.get_subscription_count() >= 1 for p in publishers)


# --------------------------------------------------------------------------- compatibility


def test_every_input_of_every_node_matches_a_default_qos_publisher(spinner) -> None:
    """For each topic a node subscribes, a default-QoS publisher is matched by it (the
    latched half of attitude/setpoint aside, which only transient-local publishers serve)."""
    parameters = q2_parameters(0.01)
    nodes = [spinner.add(cls(context=spinner.context, namespace=f"/n{index}",
                             parameter_overrides=to_ros_parameters(parameters[name])))
             for index, (name, cls) in enumerate(NODE_CLASSES.items())]
    source = spinner.add(Node("default_qos_source", context=spinner.context))
    contract = {topic.resolved(): topic.type for topic in TOPICS}
    inputs = {}
    for node in nodes:
        prefix = node.get_namespace()
        for subscription in node.subscriptions:
            relative = subscription.topic_name.removeprefix(prefix)
            assert relative in contract, subscription.topic_name
            if subscription.topic_name not in inputs:
                inputs[subscription.topic_name] = source.create_publisher(
                    message_class(contract[relative]), subscription.topic_name, DEFAULT)
    assert len(inputs) == 2 + 2 + 3 + 3  # plant, trajectory manager, both controllers
    assert spinner.spin_until(lambda: all_matched(inputs.values()), timeout=10.0), {
        topic: p.get_subscription_count() for topic, p in inputs.items()}
    for node in nodes:
        by_topic: dict[str, int] = {}
        for subscription in node.subscriptions:
            by_topic[subscription.topic_name] = max(by_topic.get(subscription.topic_name, 0),
                                                    subscription.get_publisher_count())
        assert all(count >= 1 for count in by_topic.values()), (node.get_name(), by_topic)


# --------------------------------------------------------------------------- the plant


class DefaultQosController(Node):
    """A user's controller with rclpy's default QoS: keeps the latest plant/pose, answers
    every plant/twist with ``command(k)`` on control/force and control/torque."""

    def __init__(self, context, command) -> None:
        super().__init__("user_controller", context=context)
        self.command = command
        self.pose: PoseStamped | None = None
        self.force = self.create_publisher(WrenchStamped, "control/force", DEFAULT)
        self.torque = self.create_publisher(WrenchStamped, "control/torque", DEFAULT)
        self.create_subscription(PoseStamped, "plant/pose",
                                 lambda msg: setattr(self, "pose", msg), DEFAULT)
        self.create_subscription(TwistStamped, "plant/twist", self._on_twist, DEFAULT)

    def _on_twist(self, msg: TwistStamped) -> None:
        t_ns = conversions.stamp_to_ns(msg.header.stamp)
        force, torque = self.command(t_ns // DT_NS)
        self.force.publish(stamped(WrenchStamped, t_ns, "wrench.force", force))
        self.torque.publish(stamped(WrenchStamped, t_ns, "wrench.torque", torque))


def test_the_plant_closes_the_loop_with_a_default_qos_controller(spinner) -> None:
    def command(k: int) -> tuple[np.ndarray, np.ndarray]:
        return np.array([1.0, -0.5, 0.2]) * (1 + 0.1 * k), np.array([0.1, 0.0, -0.2]) * k

    spinner.add(DefaultQosController(spinner.context, command))
    parameters = q2_parameters(0.05)["plant"] | {"wait_for_subscribers": 1}
    plant = spinner.add(PlantNode(context=spinner.context,
                                  parameter_overrides=to_ros_parameters(parameters)))
    assert spinner.spin_until(plant.done.done, timeout=30.0), plant.step_count
    assert plant.exit_code == 0 and plant.step_count == 50
    assert plant.stats.timeouts == 0 and plant.stats.stale == 0 and plant.stats.invalid == 0

    config = loop_config_from_parameters(q2_parameters(0.05)).plant
    state = config.initial_state
    for k in range(plant.step_count):
        force, torque = command(k)
        state = rigid_body.step(state, config.params, xyz(force), xyz(torque), config.dt)
    np.testing.assert_array_equal(plant.state.position, state.position)
    np.testing.assert_array_equal(plant.state.quaternion, state.quaternion)


# --------------------------------------------------------------------------- the controllers


def test_the_controllers_answer_default_qos_inputs_with_the_core_numbers(spinner) -> None:
    """The trajectory manager and the attitude controller read plant/pose and plant/twist,
    the translational controller (in a namespace of its own) twist and both setpoints, all
    from default-QoS publishers; default-QoS subscribers get every answer, each stamp once,
    equal to the core's discrete loop on the same states."""
    parameters = q2_parameters(0.02)
    ref = run_discrete(loop_config_from_parameters(parameters))

    def make(cls, name: str, namespace: str):
        return spinner.add(cls(context=spinner.context, namespace=namespace,
                               parameter_overrides=to_ros_parameters(parameters[name])))

    nodes = [make(TrajectoryManagerNode, "trajectory_manager", "/state"),
             make(AttitudeControllerNode, "attitude_controller", "/state"),
             make(TranslationalControllerNode, "translational_controller", "/tc")]
    source = spinner.add(Node("default_qos_source", context=spinner.context))
    publishers = {topic: source.create_publisher(message_type, topic, DEFAULT)
                  for topic, message_type in (
                      ("/state/plant/pose", PoseStamped), ("/state/plant/twist", TwistStamped),
                      ("/tc/plant/twist", TwistStamped),
                      ("/tc/trajectory/velocity_setpoint", TwistStamped),
                      ("/tc/trajectory/accel_setpoint", AccelStamped))}
    answers = spinner.add(Answers(spinner.context, {
        "/state/trajectory/velocity_setpoint": (TwistStamped, "twist.linear"),
        "/state/trajectory/accel_setpoint": (AccelStamped, "accel.linear"),
        "/state/trajectory/error": (Vector3Stamped, "vector"),
        "/state/control/torque": (WrenchStamped, "wrench.torque"),
        "/tc/control/force": (WrenchStamped, "wrench.force")}))
    assert spinner.spin_until(lambda: all_matched(publishers.values()) and all(
        p.get_subscription_count() >= 1 for node in nodes for p in node.publishers
        if p.topic_name in answers.received), timeout=10.0)

    for k in range(len(ref)):  # one sample at a time, as the plant would
        t_ns = k * DT_NS
        measurement = Measurement(xyz(ref.position[k]), xyzw(ref.quaternion[k]),
                                  xyz(ref.velocity[k]), xyz(ref.angular_velocity[k]))
        pose, twist = conversions.measurement_to_msgs(measurement, t_ns, "world")
        publishers["/state/plant/pose"].publish(pose)
        publishers["/state/plant/twist"].publish(twist)
        publishers["/tc/plant/twist"].publish(twist)
        publishers["/tc/trajectory/velocity_setpoint"].publish(
            stamped(TwistStamped, t_ns, "twist.linear", ref.velocity_setpoint[k]))
        publishers["/tc/trajectory/accel_setpoint"].publish(
            stamped(AccelStamped, t_ns, "accel.linear", ref.accel_setpoint[k]))
        assert spinner.spin_until(lambda k=k: all(
            len(rows) == k + 1 for rows in answers.received.values()), timeout=10.0), k

    stamps = [k * DT_NS for k in range(len(ref))]
    expected = {"/state/trajectory/velocity_setpoint": ref.velocity_setpoint,
                "/state/trajectory/accel_setpoint": ref.accel_setpoint,
                "/state/trajectory/error": np.column_stack(
                    [ref.phi1, ref.phi2, ref.speed_error]),
                "/state/control/torque": ref.torque, "/tc/control/force": ref.force}
    for topic, values in expected.items():
        assert answers.stamps(topic) == stamps, topic
        np.testing.assert_allclose(answers.values(topic), values, rtol=0, atol=1e-9,
                                   err_msg=topic)


@pytest.mark.parametrize("latched", [False, True], ids=["default_qos", "latched_earlier"])
def test_attitude_setpoint_from_a_default_qos_or_an_earlier_latched_publisher(
        spinner, latched: bool) -> None:
    """A default-QoS target reaches a running attitude controller; a latched one published
    before the controller existed reaches it too (its transient-local half)."""
    parameters = q2_parameters(0.01)
    source = spinner.add(Node("setpoint_source", context=spinner.context))
    target = attitude.rotvec_to_matrix(np.array([0.0, 0.3, -0.2]))
    setpoint = source.create_publisher(QuaternionStamped, "attitude/setpoint",
                                       qos.LATCHED if latched else DEFAULT)
    message = QuaternionStamped()
    conversions.array_to_quaternion(attitude.matrix_to_quat(target), message.quaternion)
    if latched:
        setpoint.publish(message)  # before the controller exists
    controller = spinner.add(AttitudeControllerNode(
        context=spinner.context,
        parameter_overrides=to_ros_parameters(parameters["attitude_controller"])))
    states = {topic: source.create_publisher(message_type, topic, DEFAULT)
              for topic, message_type in (("plant/pose", PoseStamped),
                                          ("plant/twist", TwistStamped))}
    answers = spinner.add(Answers(spinner.context,
                                  {"control/torque": (WrenchStamped, "wrench.torque")}))
    torque = [p for p in controller.publishers if p.topic_name == "/control/torque"]
    # Every half of the controller's setpoint reading this publisher can serve is matched (a
    # latched publisher serves both; the latched half delivers the history once matched).
    assert spinner.spin_until(lambda: all_matched([setpoint, *states.values(), *torque])
                              and setpoint.get_subscription_count() == (2 if latched else 1),
                              timeout=10.0)
    if not latched:
        setpoint.publish(message)
    measurement = Measurement((18.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0),
                              (0.1, -0.2, 0.3))
    config = attitude_config_from_parameters(parameters["attitude_controller"])
    wanted = attitude_command(config, measurement, target).torque
    # The target arrives on its own topic: answer states until a torque shows it.
    k = 0
    deadline = time.monotonic() + 20.0  # a safety net: the history arrives soon after the match
    while True:
        pose, twist = conversions.measurement_to_msgs(measurement, k * DT_NS, "world")
        states["plant/pose"].publish(pose)
        states["plant/twist"].publish(twist)
        assert spinner.spin_until(lambda k=k: len(answers.received["control/torque"]) > k,
                                  timeout=10.0), k
        if np.array_equal(answers.values("control/torque")[-1], wanted):
            break
        k += 1
        assert time.monotonic() < deadline, f"the target never reached the controller ({k})"
    assert not np.allclose(wanted, attitude_command(config, measurement).torque)


# --------------------------------------------------------------------------- late joiners


def test_controllers_started_after_the_first_state_answer_it(spinner) -> None:
    """t_0 goes out before any controller exists (the plant waits for one pose listener
    and the commands' publishers only): the plant sends it again when their subscriptions
    match, so the run is still the core's discrete loop, without a single held step."""
    parameters = q2_parameters(0.05)
    ref = run_discrete(loop_config_from_parameters(parameters))
    early = spinner.add(Node("early_commands", context=spinner.context))
    # Something that offers both commands (never publishes): enough for the plant's gate.
    early.create_publisher(WrenchStamped, "control/force", DEFAULT)
    early.create_publisher(WrenchStamped, "control/torque", DEFAULT)
    answers = spinner.add(Answers(spinner.context, {
        "control/force": (WrenchStamped, "wrench.force"),
        "control/torque": (WrenchStamped, "wrench.torque")}, qos.CHAIN_SUBSCRIPTION))
    answers.create_subscription(PoseStamped, "plant/pose", lambda msg: None, DEFAULT)
    answers.create_subscription(TwistStamped, "plant/twist", lambda msg: None, DEFAULT)
    plant = spinner.add(PlantNode(context=spinner.context, parameter_overrides=to_ros_parameters(
        parameters["plant"] | {"wait_for_subscribers": 1})))
    assert spinner.spin_until(lambda: plant.started, timeout=10.0)
    for name, cls in (("attitude_controller", AttitudeControllerNode),
                      ("translational_controller", TranslationalControllerNode),
                      ("trajectory_manager", TrajectoryManagerNode)):
        spinner.add(cls(context=spinner.context,
                        parameter_overrides=to_ros_parameters(parameters[name])))
    assert spinner.spin_until(lambda: plant.done.done() and all(
        len(rows) == len(ref) for rows in answers.received.values()), timeout=30.0), (
        plant.step_count)
    assert plant.stats.resent >= 1 and plant.stats.timeouts == 0 and plant.stats.stale == 0
    assert answers.stamps("control/force") == [k * DT_NS for k in range(len(ref))]
    np.testing.assert_allclose(answers.values("control/force"), ref.force, rtol=0, atol=1e-9)
    np.testing.assert_allclose(answers.values("control/torque"), ref.torque, rtol=0,
                               atol=1e-9)


# --------------------------------------------------------------------------- back-pressure


class RefusingPublisher:
    """Stands in for a keep-all publisher whose history a lagging reader filled: refuses
    the first ``refusals`` calls as rmw_fastrtps does (RCLError), then takes everything."""

    def __init__(self, topic: str, sent: list, refusals: int = 0) -> None:
        self.topic_name = topic
        self.sent = sent
        self.refusals = refusals

    def publish(self, data: bytes) -> None:
        if self.refusals > 0:
            self.refusals -= 1
            raise RCLError("Failed to publish: cannot publish data")
        self.sent.append((self.topic_name, data))


def test_outbox_keeps_refused_samples_in_order_and_sends_them_later(spinner) -> None:
    node = spinner.add(Node("outbox_owner", context=spinner.context))
    diagnostics = DiagnosticsReporter(node, throttle=3600.0)
    drained: list[bool] = []
    outbox = Outbox(node, diagnostics, retry_period=0.001, on_drained=lambda: drained.append(True))
    sent: list[tuple[str, bytes]] = []
    first, second = RefusingPublisher("/a", sent), RefusingPublisher("/b", sent, refusals=3)

    assert outbox.send((first, b"1"), (second, b"2")) is False
    assert sent == [("/a", b"1")] and not outbox.empty
    assert diagnostics.level("backpressure") == WARN  # while held
    assert outbox.send((first, b"3")) is False  # queued behind the held sample
    assert spinner.spin_until(lambda: outbox.empty, timeout=5.0)
    assert sent == [("/a", b"1"), ("/b", b"2"), ("/a", b"3")]
    assert outbox.stalls == 3 and drained == [True]
    assert diagnostics.level("backpressure") == OK  # cleared
    assert outbox.send((first, b"4")) is True and sent[-1] == ("/a", b"4")


def test_a_graph_runs_bit_identical_through_back_pressure(spinner, monkeypatch) -> None:
    """A reader that holds every writer back for a while (simulated: the plant's clock
    publisher refuses 5 times in a row, each as a full keep-all history does after 100 ms)
    pauses the in-process lockstep; no state is lost, nothing is held, the numbers are the
    core's discrete loop's."""
    parameters = q2_parameters(0.05)
    ref = run_discrete(loop_config_from_parameters(parameters))
    graph = build_graph(spinner.context, parameters)
    for node in graph.nodes:
        spinner.add(node)
    plant = graph.plant
    clock = plant._clock_pub
    real_publish = clock.publish
    refusals = {"left": 5}

    def publish(data: bytes) -> None:
        if plant.step_count == 20 and refusals["left"] > 0:
            refusals["left"] -= 1
            raise RCLError("Failed to publish: cannot publish data")
        real_publish(data)

    monkeypatch.setattr(clock, "publish", publish)
    result = run_lockstep(graph, spinner.executor, timeout=60.0)
    assert refusals["left"] == 0 and plant.outbox.stalls == 5
    assert plant.stats.timeouts == 0 and result.failure is None
    np.testing.assert_array_equal(result.data.pose_stamps,
                                  np.arange(len(ref), dtype=np.int64) * DT_NS)
    np.testing.assert_allclose(result.data.position, ref.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.data.force, ref.force, rtol=0, atol=1e-9)
