"""Faults across processes (issue 8): a translational controller killed mid-run and started
again, a diverging plant process, bad parameter files.

The nodes run as their console scripts with a params file; the recorder and a listener run
in this test's process. The listener keeps what the publishers sent; the bag must hold
exactly that, each stamp once (and the plant/trajectory-manager topics exactly one message
per step): the chain publishers keep every sample until these readers have it, however far
this process lags behind the four others on 2 cores.
"""
from __future__ import annotations

import dataclasses
import signal
from functools import partial
from pathlib import Path

import pytest
from conftest import NodeProcess
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import (
    AccelStamped,
    PoseStamped,
    TwistStamped,
    Vector3Stamped,
    WrenchStamped,
)
from messages import stamp_to_ns
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from trajstab_ros.bag import BagReader
from trajstab_ros.contract import codec, qos
from trajstab_ros.contract.ports import message_class
from trajstab_ros.contract.topics import CHAIN, TOPICS
from trajstab_ros.core import scenarios
from trajstab_ros.core.config import loop_config_from_parameters
from trajstab_ros.core.reference import LoopDiverged, run_discrete
from trajstab_ros.nodes.recorder import Recorder

DT_NS = 1_000_000
OK, ERROR = DiagnosticStatus.OK, DiagnosticStatus.ERROR
STAMPED = ("/plant/pose", "/plant/twist", "/trajectory/velocity_setpoint",
           "/trajectory/accel_setpoint", "/trajectory/error", "/control/force",
           "/control/torque")
CONTROLLERS = ("trajectory_manager", "translational_controller", "attitude_controller")


def params_file(directory: Path, name: str, overrides: dict, drop: tuple[str, ...] = (),
                file_name: str | None = None) -> Path:
    """A preset's params file with {node: {...}} overrides and '<node>/<key>' keys dropped."""
    scenario = scenarios.get_scenario(name).with_parameters(overrides)
    parameters = {node: {key: value for key, value in values.items()
                         if f"{node}/{key}" not in drop}
                  for node, values in scenario.parameters.items()}
    path = directory / (file_name or f"{name}.yaml")
    path.write_text(scenarios.params_yaml(dataclasses.replace(scenario, parameters=parameters)))
    return path


class Counter(Node):
    """What the publishers sent: every message of the contract topics, raw, in arrival
    order (the recorder's QoS: reliable, keep-all, transient-local where offered). On a
    chain topic a message with the stamp of the previous one is a re-send of it (the plant
    sends the state it waits on again when a subscription joins): it must repeat that
    message byte for byte, and is counted in ``resent`` instead of kept."""

    def __init__(self, context) -> None:
        super().__init__("restart_counter", context=context)
        self.messages: dict[str, list[bytes]] = {}
        self.resent: dict[str, int] = {}
        for spec in TOPICS:
            topic = spec.resolved()
            self.messages[topic] = []
            self.resent[topic] = 0
            durability = qos.PUBLISHER[spec.role].durability
            profile = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                                 reliability=ReliabilityPolicy.RELIABLE, durability=durability)
            self.create_subscription(message_class(spec.type), topic,
                                     partial(self._on_message, topic, spec.role == CHAIN),
                                     profile, raw=True)

    def _on_message(self, topic: str, chain: bool, data: bytes) -> None:
        kept = self.messages[topic]
        if chain and kept and codec.decode_stamp(kept[-1]) == codec.decode_stamp(data):
            assert data == kept[-1], f"{topic}: a different message with the same stamp"
            self.resent[topic] += 1
            return
        kept.append(data)

    def stamps(self, topic: str, message_type) -> list[int]:
        return [stamp_to_ns(deserialize_message(data, message_type).header.stamp)
                for data in self.messages[topic]]

    def statuses(self, name: str) -> list[DiagnosticStatus]:
        return [status for data in self.messages["/diagnostics"]
                for status in deserialize_message(data, DiagnosticArray).status
                if status.name == name]


def matched(node: Node, publishers: dict[str, int]) -> bool:
    """Every subscription of ``node`` on these topics matched at least that many publishers."""
    counts = {sub.topic_name: sub.get_publisher_count() for sub in node.subscriptions}
    return all(counts.get(topic, 0) >= n for topic, n in publishers.items())


def bag_messages(path: Path) -> dict[str, list[bytes]]:
    by_topic: dict[str, list[bytes]] = {}
    for message in BagReader(path).messages():
        by_topic.setdefault(message.topic, []).append(message.data)
    return by_topic


def test_killed_translational_controller_restarts_and_the_bag_loses_nothing(
        spinner, subprocess_env, tmp_path, processes) -> None:
    duration, timeout = 1.0, 0.5
    config = params_file(tmp_path, "q2", {"plant": {"duration": duration,
                                                    "command_timeout": timeout}})
    common = ["--ros-args", "--params-file", str(config)]
    recorder = spinner.add(Recorder(tmp_path / "bag", context=spinner.context))
    counter = spinner.add(Counter(spinner.context))
    started = {name: NodeProcess(name, common, subprocess_env, tmp_path) for name in CONTROLLERS}
    processes.extend(started.values())
    # The plant gates t_0 on its own subscribers only: the recorder's and the counter's
    # subscriptions to the controllers' topics must be matched before it starts.
    controller_topics = {topic: 1 for topic in STAMPED if not topic.startswith("/plant/")}
    controller_topics["/diagnostics"] = 3
    assert spinner.spin_until(lambda: matched(recorder, controller_topics)
                              and matched(counter, controller_topics), timeout=60.0)
    # plant/pose listeners: trajectory manager, attitude controller, recorder, counter.
    plant = NodeProcess("plant", [*common, "-p", "wait_for_subscribers:=4"], subprocess_env,
                    tmp_path)
    processes.append(plant)

    pose = counter.messages["/plant/pose"]
    assert spinner.spin_until(lambda: len(pose) >= 300, timeout=60.0), plant.stderr
    # The forces this process had from the controller before the kill: the ones the
    # controller published after them were still in its writer (unacknowledged) and die with
    # it, so the gap starts at or after this one (forces arrive in order).
    forces_before_kill = len(counter.messages["/control/force"])
    started["translational_controller"].popen.send_signal(signal.SIGKILL)
    started["translational_controller"].popen.wait()
    assert spinner.spin_until(
        lambda: any(s.level == ERROR for s in counter.statuses("plant: command_timeout")),
        timeout=30.0), plant.stderr
    # A new process: its subscriptions joining make the plant send the state it waits on
    # again (or it answers the next one, after the timeout step); it holds its first answer
    # until the plant, the recorder and the counter have matched it.
    reborn = NodeProcess("translational_controller", [*common, "-p", "wait_for_subscribers:=3"],
                     subprocess_env, tmp_path, tag="_reborn")
    processes.append(reborn)

    samples = int(round(duration * 1e9 / DT_NS)) + 1
    assert spinner.spin_until(lambda: not plant.running() and len(pose) >= samples,
                              timeout=90.0), plant.stderr
    assert plant.popen.wait() == 0, plant.stderr
    assert "Traceback" not in plant.stderr + reborn.stderr
    # Nothing else was restarted.
    assert started["trajectory_manager"].running() and started["attitude_controller"].running()

    # The plant reported the gap once and its end once (the throttle is 1 s, the gap
    # shorter than that or reported again with the same message).
    reports = counter.statuses("plant: command_timeout")
    assert reports[0].level == ERROR and reports[-1].level == OK
    # On a loaded machine the torque of that step may be late too ("no control/force or
    # control/torque within ..."): the report still names the missing force.
    assert reports[0].message.startswith("no control/force")
    assert f"within command_timeout = {timeout:g} s" in reports[0].message
    assert all(s.level == ERROR and s.message.startswith("no control/force")
               for s in reports[:-1]), [(s.level, s.message) for s in reports]
    held_steps = int(dict((kv.key, kv.value) for kv in reports[-1].values)["timeouts"])

    # What the publishers sent: one state, setpoint, error and torque per step; the forces
    # of both controller processes, every stamp once, with one gap where none ran.
    types = dict(zip(STAMPED, (PoseStamped, TwistStamped, TwistStamped, AccelStamped,
                               Vector3Stamped, WrenchStamped, WrenchStamped), strict=True))
    everything = list(range(0, samples * DT_NS, DT_NS))
    for topic in STAMPED:
        if topic != "/control/force":
            assert counter.stamps(topic, types[topic]) == everything, topic
    forces = counter.stamps("/control/force", WrenchStamped)
    missing = sorted(set(everything) - set(forces))
    assert forces == sorted(set(forces))
    assert missing and missing == list(range(missing[0], missing[-1] + DT_NS, DT_NS))
    assert missing[0] >= forces_before_kill * DT_NS  # the gap is where the kill was
    assert len(missing) <= held_steps <= len(missing) + 1

    # The bag holds exactly what was sent, per topic, in the same order, each stamp once:
    # the recorder dropped the same re-sends as the counter.
    contract = [topic for topic in counter.messages if counter.messages[topic]]
    assert spinner.spin_until(lambda: all(
        recorder.message_counts.get(topic, 0) >= len(counter.messages[topic])
        for topic in contract), timeout=30.0)
    recorder.close()
    assert recorder.duplicates == {topic: n for topic, n in counter.resent.items() if n}
    bag = bag_messages(recorder.bag_path)
    assert sorted(bag) == sorted(contract)
    for topic in contract:
        recorded, sent = bag[topic], counter.messages[topic]
        if topic == "/clock":
            # The plant gates t_0 on its plant/pose listeners, not on /clock's: a reader's
            # /clock subscription may match the new plant process a few steps later (a CI
            # run: the counter's, 67 steps late). From the first tick both hold on, the bag
            # has exactly what was sent, and each is every tick from its first.
            first = max(codec.decode_stamp(recorded[0]), codec.decode_stamp(sent[0]))
            recorded = [m for m in recorded if codec.decode_stamp(m) >= first]
            sent = [m for m in sent if codec.decode_stamp(m) >= first]
            assert [codec.decode_stamp(m) for m in sent] == [
                stamp for stamp in everything if stamp >= first], topic
        assert recorded == sent, topic


def test_diverging_plant_process_exits_1_and_the_bag_holds_the_run_until_then(
        spinner, subprocess_env, tmp_path, processes) -> None:
    overrides = {"plant": {"duration": 0.5, "envelope_speed": 17.0}}
    with pytest.raises(LoopDiverged) as diverged:
        run_discrete(loop_config_from_parameters(
            scenarios.get_scenario("q2").with_parameters(overrides).parameters))
    config = params_file(tmp_path, "q2", overrides)
    common = ["--ros-args", "--params-file", str(config)]
    recorder = spinner.add(Recorder(tmp_path / "bag", context=spinner.context))
    # Every /diagnostics message, as the recorder gets them (keep-all): the plant's ERROR
    # "diverged" is not its only report (a node that waits says so).
    diagnostics: list[DiagnosticArray] = []
    listener = spinner.add(Node("diagnostics_listener", context=spinner.context))
    listener.create_subscription(
        DiagnosticArray, "/diagnostics", diagnostics.append,
        QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
    controllers = [NodeProcess(name, common, subprocess_env, tmp_path) for name in CONTROLLERS]
    processes.extend(controllers)
    assert spinner.spin_until(lambda: matched(recorder, {
        "/control/force": 1, "/control/torque": 1, "/trajectory/error": 1}), timeout=60.0)
    plant = NodeProcess("plant", [*common, "-p", "wait_for_subscribers:=3"], subprocess_env,
                    tmp_path)
    processes.append(plant)
    assert spinner.spin_until(lambda: not plant.running(), timeout=60.0), plant.stderr
    assert plant.popen.wait() == 1, plant.stderr
    lines = [line for line in plant.stderr.splitlines() if line.strip()]
    assert "Traceback" not in plant.stderr
    assert lines[-1] == f"plant: error: {diverged.value}"  # the reference loop's words

    samples = len(diverged.value.run)  # the states the reference loop accepted
    # The plant waited for its last messages to be acknowledged before it exited.
    def reported() -> int:  # the /diagnostics messages up to the plant's "diverged"
        for count, array in enumerate(diagnostics, start=1):
            if any(status.name == "plant: diverged" for status in array.status):
                return count
        return 0

    assert spinner.spin_until(lambda: reported() > 0, timeout=30.0), len(diagnostics)
    assert spinner.spin_until(
        lambda: recorder.message_counts.get("/plant/pose", 0) >= samples
        and recorder.message_counts.get("/control/force", 0) >= samples
        and recorder.message_counts.get("/diagnostics", 0) >= reported(), timeout=30.0)
    recorder.close()
    bag = bag_messages(recorder.bag_path)
    stamps = [stamp_to_ns(deserialize_message(data, PoseStamped).header.stamp)
              for data in bag["/plant/pose"]]
    assert stamps == list(range(0, samples * DT_NS, DT_NS))
    statuses = [status for data in bag["/diagnostics"]
                for status in deserialize_message(data, DiagnosticArray).status]
    diverged_reports = [s for s in statuses if s.name == "plant: diverged"]
    assert len(diverged_reports) == 1 and diverged_reports[0].level == ERROR
    for process in controllers:
        process.popen.send_signal(signal.SIGINT)
    for process in controllers:
        assert process.popen.wait(timeout=15.0) == 0, process.stderr


def test_bad_params_files_stop_each_node_at_start_with_one_line(
        subprocess_env, tmp_path, processes) -> None:
    cases = [
        ("trajectory_manager", "q1", {"trajectory_manager": {"phi2.shape": "hexagon"}}, (),
         "'phi2.shape'"),
        ("trajectory_manager", "q1", {"trajectory_manager": {
            "phi3.shape": "expression", "phi3.expression": "(x-10)**2 + (y-10"}},
         ("trajectory_manager/phi3.center", "trajectory_manager/phi3.radius"),
         "'phi3.expression'"),
        ("trajectory_manager", "q1", {}, ("trajectory_manager/phi1.radius",),
         "'phi1.radius': is required"),
        ("trajectory_manager", "q1", {"trajectory_manager": {"k_e": -10.0}}, (), "'k_e'"),
        ("attitude_controller", "q2", {"attitude_controller": {"k_r": -50.0}}, (), "'k_r'"),
        ("plant", "q2", {"plant": {"envelope_position": 5.0}}, (),
         "the initial state is outside the envelope"),
        ("plant", "q2", {"plant": {"invalid_command": "ignore"}}, (), "'invalid_command'"),
    ]
    runs = []
    for index, (name, scenario, overrides, drop, needle) in enumerate(cases):
        path = params_file(tmp_path, scenario, overrides, drop, file_name=f"bad{index}.yaml")
        process = NodeProcess(name, ["--ros-args", "--params-file", str(path)], subprocess_env,
                          tmp_path, tag=f"_bad{index}")
        processes.append(process)
        runs.append((process, needle))
    for process, needle in runs:
        code = process.popen.wait(timeout=60.0)
        lines = [line for line in process.stderr.splitlines() if line.strip()]
        assert code == 2, (process.name, needle, process.stderr)
        assert len(lines) == 1, (process.name, process.stderr)
        assert lines[0].startswith(f"{process.name}: error: {process.name}: parameter "), \
            lines
        assert needle in lines[0], lines
