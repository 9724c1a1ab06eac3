"""Replay: a run's plant/pose and plant/twist, played from its bag into fresh controllers,
give the commands the recording holds (same gains) or the ones the core predicts (new gains).

The replay workflow of issue 5, in process: a short Q2 lockstep run of the four
nodes is recorded; then a trajectory manager, translational and attitude controller (no
plant) run in the namespace /replay, the Player plays only /plant/pose and /plant/twist of
the bag remapped into it, and a second Recorder records what the controllers answer.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from geometry_msgs.msg import (
    AccelStamped,
    PoseStamped,
    TwistStamped,
    Vector3Stamped,
    WrenchStamped,
)
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from trajstab_ros.app import cli
from trajstab_ros.bag import BagReader
from trajstab_ros.contract import qos
from trajstab_ros.core import scenarios, schema
from trajstab_ros.core.config import (
    trajectory_config_from_parameters,
    translational_config_from_parameters,
)
from trajstab_ros.core.controllers import TrajectoryLogic, translational_command
from trajstab_ros.core.plant import Measurement, seconds
from trajstab_ros.nodes.attitude_controller import AttitudeControllerNode
from trajstab_ros.nodes.graph import build_graph, run_lockstep, to_ros_parameters
from trajstab_ros.nodes.player import Player
from trajstab_ros.nodes.recorder import Recorder
from trajstab_ros.nodes.trajectory_manager import TrajectoryManagerNode
from trajstab_ros.nodes.translational_controller import TranslationalControllerNode

DT_NS = 1_000_000  # the preset's 1 kHz
DURATION = 0.3  # s simulated
SAMPLES = 301  # states t_0 .. t_300
NAMESPACE = "replay"
# Playback speed: 0.3 s of bag in 1.2 s wall (250 states/s). Nothing paces the replayed
# chain (no plant waits for the commands): if the player outruns the controllers, the
# states pile up in the keep-all chain subscriptions and are answered late but all of them
# (test_a_burst_of_states_... below; with depth 100 rate >= 20 answered only the last
# 100). A slow rate keeps this test's log times realistic.
RATE = 0.25

STATE_TYPES = {"plant/pose": PoseStamped, "plant/twist": TwistStamped}
OUTPUT_TYPES = {
    "trajectory/velocity_setpoint": TwistStamped,
    "trajectory/accel_setpoint": AccelStamped,
    "trajectory/error": Vector3Stamped,
    "control/force": WrenchStamped,
    "control/torque": WrenchStamped,
}


def q2_parameters(**overrides) -> dict[str, dict]:
    """The q2 preset's per-node parameters, DURATION long, with {node: {...}} overrides."""
    overrides.setdefault(schema.PLANT, {})
    overrides[schema.PLANT] = {"duration": DURATION, **overrides[schema.PLANT]}
    scenario = scenarios.get_scenario("q2").with_parameters(overrides)
    return {node: dict(values) for node, values in scenario.parameters.items()}


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def read_messages(bag: Path, namespace: str, types: dict[str, type]) -> dict[str, list]:
    """The deserialized messages of each relative topic under ``namespace``, in bag order."""
    prefix = f"/{namespace}/" if namespace else "/"
    reader = BagReader(bag)
    by_name = {prefix + topic: topic for topic in types}
    messages: dict[str, list] = {topic: [] for topic in types}
    for message in reader.messages(list(by_name)):
        topic = by_name[message.topic]
        messages[topic].append(deserialize_message(message.data, types[topic]))
    return messages


def stamps(messages: list) -> np.ndarray:
    return np.array([stamp_ns(m) for m in messages], dtype=np.int64)


def vectors(messages: list, field: str) -> np.ndarray:
    """Rows (x, y, z) of a dotted message field, e.g. 'wrench.force'."""
    rows = []
    for msg in messages:
        for part in field.split("."):
            msg = getattr(msg, part)
        rows.append((msg.x, msg.y, msg.z))
    return np.array(rows, dtype=float).reshape(-1, 3)


#: The vector each output topic carries.
OUTPUT_FIELDS = {
    "trajectory/velocity_setpoint": "twist.linear",
    "trajectory/accel_setpoint": "accel.linear",
    "trajectory/error": "vector",
    "control/force": "wrench.force",
    "control/torque": "wrench.torque",
}


# ---------------------------------------------------------------------- the two runs


def record_run(spinner, bag: Path, parameters: dict[str, dict]) -> None:
    """The four nodes in lockstep with a Recorder (log time = simulated time) into ``bag``."""
    recorder = spinner.add(Recorder(bag, use_sim_time=True, context=spinner.context))
    plant = parameters[schema.PLANT]
    # t_0 only once the recorder, the trajectory manager and attitude controller listen.
    plant["wait_for_subscribers"] = 3
    graph = build_graph(spinner.context, parameters, collect=False)
    for node in graph.nodes:
        spinner.add(node)
    result = run_lockstep(graph, spinner.executor, timeout=60.0)
    assert result.failure is None and result.steps == SAMPLES - 1
    chain = ["/plant/pose", "/plant/twist", *("/" + topic for topic in OUTPUT_TYPES)]
    assert spinner.spin_until(
        lambda: all(recorder.message_counts.get(t, 0) >= SAMPLES for t in chain), timeout=20)
    recorder.close()


def matched(node, topics: dict[str, int]) -> bool:
    """Each of ``node``'s publishers on these relative topics has that many subscriptions."""
    counts = {pub.topic_name: pub.get_subscription_count() for pub in node.publishers}
    return all(counts.get(f"/{NAMESPACE}/{topic}", 0) >= n for topic, n in topics.items())


def replay(spinner, bag: Path, out: Path, parameters: dict[str, dict],
           record_topics: list[str] | None) -> tuple[Player, list]:
    """Fresh trajectory manager and controllers in /replay with ``parameters``; the Player
    plays the bag's /plant/pose and /plant/twist into /replay; a Recorder in /replay records
    ``record_topics`` (None: the whole contract) into ``out``. Returns the player and the
    three nodes once every answer to every played state is recorded."""
    def make(node_class, node: str):
        return spinner.add(node_class(
            context=spinner.context, namespace=NAMESPACE,
            parameter_overrides=to_ros_parameters(parameters[node])))

    trajectory = make(TrajectoryManagerNode, schema.TRAJECTORY_MANAGER)
    translational = make(TranslationalControllerNode, schema.TRANSLATIONAL_CONTROLLER)
    attitude = make(AttitudeControllerNode, schema.ATTITUDE_CONTROLLER)
    recorder = spinner.add(Recorder(out, record_topics, namespace=NAMESPACE,
                                    context=spinner.context))
    # The controllers' own chain must be matched before the first state: a node holds only
    # the latest inputs until its outputs are matched (nodes/lockstep.OutputGate), so a
    # state played earlier would go unanswered.
    assert spinner.spin_until(lambda: matched(trajectory, {
        "trajectory/velocity_setpoint": 2, "trajectory/accel_setpoint": 2,
        "trajectory/error": 1}) and matched(translational, {"control/force": 1})
        and matched(attitude, {"control/torque": 1}), timeout=20)

    player = spinner.add(Player(
        bag, rate=RATE, topics=["/plant/pose", "/plant/twist"],
        remap={"/plant/pose": f"/{NAMESPACE}/plant/pose",
               "/plant/twist": f"/{NAMESPACE}/plant/twist"},
        wait_for_subscribers=2, record_log=True, context=spinner.context))
    player.start()
    outputs = ["/" + NAMESPACE + "/" + topic for topic in OUTPUT_TYPES]
    assert spinner.spin_until(
        lambda: player.done.is_set()
        and all(recorder.message_counts.get(t, 0) >= SAMPLES for t in outputs), timeout=30), (
        player.counts, recorder.message_counts)
    spinner.spin_until(lambda: False, timeout=0.2)  # a late duplicate would show up here
    recorder.close()
    assert player.error is None and player.skipped == {}
    assert player.counts == {"/plant/pose": SAMPLES, "/plant/twist": SAMPLES}
    return player, [trajectory, translational, attitude]


def assert_every_state_answered_once(recorded: dict[str, list], replayed: dict[str, list],
                                     nodes: list) -> None:
    expected = np.arange(SAMPLES, dtype=np.int64) * DT_NS
    for topic in STATE_TYPES:
        np.testing.assert_array_equal(stamps(recorded[topic]), expected, err_msg=topic)
    for topic in OUTPUT_TYPES:
        np.testing.assert_array_equal(stamps(replayed[topic]), expected, err_msg=topic)
    assert [node.answered for node in nodes] == [SAMPLES] * 3


def rclpy_node(name: str, context) -> Node:
    """A bare node in /replay (a publisher or listener of a test)."""
    return Node(name, context=context, namespace=NAMESPACE)


# ---------------------------------------------------------------------- tests


def test_replay_with_the_same_gains_reproduces_the_recorded_commands(spinner, tmp_path,
                                                                      capsys):
    """Bit for bit: the same float64 states through the same core code. The outputs-only
    bag has no plant/pose, so ``trajstab report`` refuses it with one clear error line."""
    parameters = q2_parameters()
    run_bag, replay_bag = tmp_path / "run", tmp_path / "replayed"
    record_run(spinner, run_bag, q2_parameters())
    player, nodes = replay(spinner, run_bag, replay_bag, parameters, list(OUTPUT_TYPES))
    # Played in log-time (= simulated-time, from 0) order, each at t / rate into the pass.
    log_times = [p.log_time for p in player.played]
    assert log_times == sorted(log_times) and log_times[-1] <= DURATION * 1e9
    assert all(p.due_offset == seconds(p.log_time) / RATE for p in player.played)

    recorded = read_messages(run_bag, "", {**STATE_TYPES, **OUTPUT_TYPES})
    replayed = read_messages(replay_bag, NAMESPACE, OUTPUT_TYPES)
    assert_every_state_answered_once(recorded, replayed, nodes)
    for topic, field in OUTPUT_FIELDS.items():
        np.testing.assert_array_equal(vectors(replayed[topic], field),
                                      vectors(recorded[topic], field), err_msg=topic)
    assert np.abs(vectors(recorded["control/force"], "wrench.force")).max() > 1.0  # not idle

    assert cli.main(["report", str(replay_bag)]) == cli.EXIT_RUNTIME
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no plant/pose topic" in err[0], err


def test_replay_with_new_gains_gives_the_commands_the_core_predicts(spinner, tmp_path,
                                                                    capsys):
    """K_s 50 -> 20 in the trajectory manager and m 2.3 -> 3.0 kg in the translational
    controller: forces as TrajectoryLogic + translational_command compute them from the
    recorded states, not the recorded ones; the attitude loop is unchanged, so is the
    torque. Recorded with the whole contract in /replay, the replay bag has the played
    states too, and ``trajstab report`` analyses it (the recorded motion: open loop)."""
    new_gains = {schema.TRAJECTORY_MANAGER: {"k_s": 20.0},
                 schema.TRANSLATIONAL_CONTROLLER: {"mass": 3.0}}
    parameters = q2_parameters(**new_gains)
    run_bag, replay_bag = tmp_path / "run", tmp_path / "replayed"
    record_run(spinner, run_bag, q2_parameters())
    _, nodes = replay(spinner, run_bag, replay_bag, parameters, None)

    recorded = read_messages(run_bag, "", {**STATE_TYPES, **OUTPUT_TYPES})
    replayed = read_messages(replay_bag, NAMESPACE, {**STATE_TYPES, **OUTPUT_TYPES})
    assert_every_state_answered_once(recorded, replayed, nodes)

    # The expectation, independently of the nodes: core on the recorded float64 states.
    logic = TrajectoryLogic(trajectory_config_from_parameters(
        parameters[schema.TRAJECTORY_MANAGER]))
    translational = translational_config_from_parameters(
        parameters[schema.TRANSLATIONAL_CONTROLLER])
    velocity_setpoints, accel_setpoints, errors, forces = [], [], [], []
    for pose, twist in zip(recorded["plant/pose"], recorded["plant/twist"], strict=True):
        p, q = pose.pose.position, pose.pose.orientation
        v, w = twist.twist.linear, twist.twist.angular
        measurement = Measurement(position=(p.x, p.y, p.z), quaternion=(q.x, q.y, q.z, q.w),
                                  linear_velocity=(v.x, v.y, v.z),
                                  angular_velocity=(w.x, w.y, w.z))
        _, setpoint = logic.setpoint(seconds(stamp_ns(pose)), measurement)
        velocity_setpoints.append(setpoint.velocity)
        accel_setpoints.append(setpoint.acceleration)
        errors.append((setpoint.phi1, setpoint.phi2, setpoint.speed_error))
        forces.append(translational_command(translational, setpoint.velocity,
                                            setpoint.acceleration, measurement))
    expected = {"trajectory/velocity_setpoint": velocity_setpoints,
                "trajectory/accel_setpoint": accel_setpoints, "trajectory/error": errors,
                "control/force": forces}
    for topic, values in expected.items():
        np.testing.assert_allclose(vectors(replayed[topic], OUTPUT_FIELDS[topic]),
                                   np.array(values), rtol=0, atol=1e-9, err_msg=topic)
    np.testing.assert_array_equal(vectors(replayed["control/torque"], "wrench.torque"),
                                  vectors(recorded["control/torque"], "wrench.torque"))
    # ... and the new gains visibly changed the commands.
    force_change = np.abs(vectors(replayed["control/force"], "wrench.force")
                          - vectors(recorded["control/force"], "wrench.force"))
    assert force_change.max() > 1.0

    # The replay is open loop: its bag holds the recorded states, so the report (tracking of
    # those states) is the recorded run's, whatever the new commands are.
    assert cli.main(["report", str(replay_bag)]) == cli.EXIT_OK
    replay_report = capsys.readouterr().out.splitlines()
    assert cli.main(["report", str(run_bag)]) == cli.EXIT_OK
    run_report = capsys.readouterr().out.splitlines()
    assert replay_report[0] == f"replayed: {SAMPLES} samples, t = 0..0.3 s", replay_report
    assert replay_report[1:] == run_report[1:]



def test_a_burst_of_states_faster_than_any_playback_is_answered_in_full(spinner):
    """2,000 states published at once into a trajectory manager (harsher than a player at
    rate 20, which nothing paces either): every one is answered exactly once, downstream
    too (the translational controller's force for each). Keep-all chain subscriptions and
    the pairer's buffer hold the whole burst (with depth 100 only the last 100 states were
    answered)."""
    count = 2000
    parameters = q2_parameters()
    trajectory = spinner.add(TrajectoryManagerNode(
        context=spinner.context, namespace=NAMESPACE,
        parameter_overrides=to_ros_parameters(parameters[schema.TRAJECTORY_MANAGER])))
    controller = spinner.add(TranslationalControllerNode(
        context=spinner.context, namespace=NAMESPACE,
        parameter_overrides=to_ros_parameters(parameters[schema.TRANSLATIONAL_CONTROLLER])))
    source = spinner.add(rclpy_node("burst_source", spinner.context))
    publishers = [source.create_publisher(cls, topic, qos.CHAIN_PUBLISHER)
                  for topic, cls in STATE_TYPES.items()]
    answered: list[int] = []
    forces: list[int] = []
    sink = spinner.add(rclpy_node("burst_sink", spinner.context))
    sink.create_subscription(TwistStamped, "trajectory/velocity_setpoint",
                             lambda msg: answered.append(stamp_ns(msg)),
                             qos.CHAIN_SUBSCRIPTION)
    sink.create_subscription(WrenchStamped, "control/force",
                             lambda msg: forces.append(stamp_ns(msg)), qos.CHAIN_SUBSCRIPTION)
    # Matched: the sink on both outputs, the controller on the manager's setpoints and on
    # the source's twist (plant/twist: the manager and the controller).
    assert spinner.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in publishers)
                              and publishers[1].get_subscription_count() >= 2
                              and matched(trajectory, {"trajectory/velocity_setpoint": 2,
                                                       "trajectory/accel_setpoint": 1})
                              and matched(controller, {"control/force": 1}),
                              timeout=20)
    for k in range(count):
        pose, twist = PoseStamped(), TwistStamped()
        pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(k * DT_NS, 1_000_000_000)
        pose.header.frame_id = "world"
        pose.pose.position.x, pose.pose.orientation.w = 1.0, 1.0
        twist.header = pose.header
        publishers[0].publish(pose)
        publishers[1].publish(twist)
    assert spinner.spin_until(lambda: len(answered) >= count and len(forces) >= count,
                              timeout=30), (trajectory.answered, len(answered), len(forces))
    assert trajectory.answered == count and controller.answered == count
    np.testing.assert_array_equal(answered, np.arange(count, dtype=np.int64) * DT_NS)
    np.testing.assert_array_equal(forces, np.arange(count, dtype=np.int64) * DT_NS)
