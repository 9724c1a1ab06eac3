"""Recorder: every published message of a recorded topic is in the bag, readable by others.

A fake lockstep graph (the contract's topics and QoS) runs in-process with the recorder; the
bag is then read with mcap_ros2 and rosbags. The executable is tested in subprocesses:
SIGTERM finalises the bag, a full disk ends the recording with one error, bad output gives
one line and no traceback.
"""
from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, QuaternionStamped, TwistStamped, WrenchStamped
from mcap.reader import make_reader
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from trajstab_ros.bag import BagReader
from trajstab_ros.bag.metadata import BagMetadata
from trajstab_ros.contract import codec, topics
from trajstab_ros.contract.ports import message_class
from trajstab_ros.contract.topics import TOPICS
from trajstab_ros.nodes.recorder import Recorder
from trajstab_ros.nodes.runner import split_ros_args

DT_NS = 1_000_000  # 1 kHz lockstep
CHAIN = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                   reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.VOLATILE)


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def stamped(message_type, t_ns: int, value: float):
    msg = message_type()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    msg.header.frame_id = "world"
    if message_type is PoseStamped:
        msg.pose.position.x = value
    elif message_type is TwistStamped:
        msg.twist.linear.x = value
    else:
        msg.wrench.force.x = value
    return msg


def make_node(spinner, name: str):
    import rclpy

    return spinner.add(rclpy.create_node(name, context=spinner.context))


def matched(publishers, count: int = 1) -> bool:
    return all(p.get_subscription_count() >= count for p in publishers)


def test_lockstep_run_recorded_without_loss(spinner, tmp_path):
    steps = 300
    plant = make_node(spinner, "fake_plant")
    segment = plant.create_publisher(String, "trajectory/segment", CHAIN)
    segment.publish(String(data="phi1"))  # before the recorder exists: latched, still recorded
    clock = plant.create_publisher(Clock, "/clock", CLOCK)
    chain = {topic: plant.create_publisher(message_type, topic, CHAIN)
             for topic, message_type in (("plant/pose", PoseStamped),
                                         ("plant/twist", TwistStamped),
                                         ("control/force", WrenchStamped))}
    recorder = spinner.add(Recorder(tmp_path / "run", use_sim_time=True,
                                    context=spinner.context))
    # /clock has two subscriptions in the recorder: its time source and the recording.
    assert spinner.spin_until(lambda: matched(chain.values()) and matched([segment])
                              and clock.get_subscription_count() >= 2)
    assert spinner.spin_until(lambda: recorder.message_counts.get("/trajectory/segment") == 1)

    for k in range(steps):  # lockstep: the next step only when the last one is answered
        t_k = k * DT_NS
        clock.publish(Clock(clock=stamped(PoseStamped, t_k, 0.0).header.stamp))
        assert spinner.spin_until(lambda t_k=t_k: recorder.get_clock().now().nanoseconds == t_k)
        chain["plant/pose"].publish(stamped(PoseStamped, t_k, 0.5 * k))
        chain["plant/twist"].publish(stamped(TwistStamped, t_k, -0.25 * k))
        chain["control/force"].publish(stamped(WrenchStamped, t_k, 3.0 + k))
        expected = 1 + 4 * (k + 1)
        assert spinner.spin_until(lambda n=expected: recorder.message_count == n), k
    recorder.close()

    bag = tmp_path / "run"
    counts = {"/clock": steps, "/plant/pose": steps, "/plant/twist": steps,
              "/control/force": steps, "/trajectory/segment": 1}
    contract = {topic.resolved(): topic.type for topic in TOPICS}

    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:  # through metadata.yaml
        assert {c.topic: c.msgtype for c in reader.connections} == contract
        assert {c.topic: c.msgcount for c in reader.connections} == \
            {topic: counts.get(topic, 0) for topic in contract}
        poses = [typestore.deserialize_cdr(raw, c.msgtype)
                 for c, _, raw in reader.messages() if c.topic == "/plant/pose"]
        assert [p.pose.position.x for p in poses] == [0.5 * k for k in range(steps)]
        pose_connection = next(c for c in reader.connections if c.topic == "/plant/pose")
        assert pose_connection.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"

    from mcap_ros2.decoder import DecoderFactory

    with (bag / "run_0.mcap").open("rb") as stream:
        decoded: dict[str, list] = {}
        for _, channel, message, msg in make_reader(
                stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            decoded.setdefault(channel.topic, []).append((message.log_time, msg))
    assert {t: len(v) for t, v in decoded.items()} == counts
    for topic in ("/plant/pose", "/plant/twist", "/control/force"):
        # Contiguous stamps, each once; log time = simulated time of the step (use_sim_time).
        assert [stamp_ns(m) for _, m in decoded[topic]] == [k * DT_NS for k in range(steps)]
        assert [log for log, _ in decoded[topic]] == [k * DT_NS for k in range(steps)]
    assert [m.wrench.force.x for _, m in decoded["/control/force"]] == \
        [3.0 + k for k in range(steps)]
    assert decoded["/trajectory/segment"][0][1].data == "phi1"


def _recorded_q2_run(context, bag: Path, tap: bool) -> Recorder:
    """A 0.3 s Q2 lockstep run of the four nodes in one executor, recorded into ``bag`` as
    ``trajstab run`` does (use_sim_time): ``tap`` from the graph's publishers, else through
    the recorder's DDS subscriptions."""
    from rclpy.experimental import EventsExecutor

    from trajstab_ros.core import scenarios
    from trajstab_ros.nodes.graph import build_graph, spin_lockstep

    scenario = scenarios.get_scenario("q2").with_parameters(
        # pose listeners: trajectory manager and attitude controller (+ the subscribing
        # recorder)
        {"plant": {"duration": 0.3, "wait_for_subscribers": 2 if tap else 3}})
    parameters = {node: dict(values) for node, values in scenario.parameters.items()}
    executor = EventsExecutor(context=context)
    recorder = Recorder(bag, use_sim_time=True, context=context)
    graph = build_graph(context, parameters, collect=False)
    try:
        if tap:
            assert recorder.tap(graph.nodes) == sorted(
                t.resolved() for t in (*graph.step_topics, topics.VELOCITY_SETPOINT,
                                       topics.ACCEL_SETPOINT, topics.CLOCK_TOPIC))
        for node in (recorder, *graph.nodes):
            executor.add_node(node)
        run = spin_lockstep(graph.plant, executor, [recorder], graph.step_topics)
        assert run.steps == 300
        recorder.close()
    finally:
        executor.shutdown()
        graph.destroy()
        recorder.destroy_node()
    return recorder


def test_a_tapped_recording_equals_the_dds_recording_of_the_same_run(ros_context, tmp_path):
    """``Recorder.tap`` (the graph's publishers hand their bytes to the bag) records what
    the DDS subscriptions record: the same topics with the same types, QoS and type hashes,
    and per topic the same messages (bytes and log times) in the same order. (The lockstep
    graph is deterministic: two runs publish the same values.)"""
    dds = _recorded_q2_run(ros_context, tmp_path / "dds", tap=False)
    tapped = _recorded_q2_run(ros_context, tmp_path / "tapped", tap=True)
    assert tapped.tapped_topics and not dds.tapped_topics
    assert not set(tapped.tapped_topics) & set(tapped.subscribed_topics)
    # The chain and /clock are published as CDR bytes (contract.codec): compared as bytes.
    raw = {t.resolved() for t in TOPICS if t.role in (topics.CHAIN, topics.CLOCK)}

    def content(bag: Path):
        reader = BagReader(bag)
        topics_ = {name: (t.type, t.offered_qos_profiles, t.type_description_hash)
                   for name, t in reader.topics.items()}
        messages: dict[str, list[tuple[int, object]]] = {}
        for message in reader.messages():
            value = message.data
            if message.topic not in raw:  # rmw leaves the CDR padding of a typed message
                value = str(deserialize_message(value, message_class(message.type)))  # as is
            messages.setdefault(message.topic, []).append((message.log_time, value))
        return topics_, messages

    dds_topics, dds_messages = content(tmp_path / "dds")
    tapped_topics, tapped_messages = content(tmp_path / "tapped")
    assert tapped_topics == dds_topics
    assert {t: len(m) for t, m in tapped_messages.items()} == \
        {t: len(m) for t, m in dds_messages.items()}
    assert len(dds_messages["/plant/pose"]) == 301  # t_0 .. t_300, each once
    for topic, messages in dds_messages.items():
        assert tapped_messages[topic] == messages, topic


def test_burst_recorded_completely(spinner, tmp_path):
    """A publisher that does not wait (deep history) still loses nothing: keep_all reader."""
    burst = 3000
    node = make_node(spinner, "burster")
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=burst,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
    publisher = node.create_publisher(PoseStamped, "plant/pose", deep)
    recorder = spinner.add(Recorder(tmp_path / "burst", topics=["plant/pose"],
                                    context=spinner.context))
    assert spinner.spin_until(lambda: matched([publisher]))
    for k in range(burst):
        publisher.publish(stamped(PoseStamped, k, float(k)))
    assert spinner.spin_until(lambda: recorder.message_count == burst, timeout=30)
    recorder.close()
    reader = BagReader(tmp_path / "burst")
    stamps = [stamp_ns(deserialize_message(m.data, PoseStamped)) for m in reader.messages()]
    assert stamps == list(range(burst))


def test_discovered_types_and_weaker_offers(spinner, tmp_path):
    """A topic outside the contract is typed from the graph; a volatile publisher of a
    contract topic makes the recorder resubscribe volatile (as ros2 bag record adapts)."""
    node = make_node(spinner, "someone")
    extra = node.create_publisher(String, "/extra", 10)  # default QoS: volatile
    attitude = node.create_publisher(QuaternionStamped, "attitude/setpoint", 10)
    recorder = spinner.add(Recorder(tmp_path / "mixed", topics=["/extra", "attitude/setpoint"],
                                    context=spinner.context, discovery_period=0.05))
    assert recorder.pending_topics == ["/extra"]
    assert spinner.spin_until(lambda: matched([extra, attitude]))
    assert recorder.subscribed_topics == ["/attitude/setpoint", "/extra"]
    for k in range(20):
        extra.publish(String(data=f"x{k}"))
        target = QuaternionStamped()
        target.header.stamp.nanosec = k
        target.quaternion.w = 1.0
        attitude.publish(target)
    assert spinner.spin_until(lambda: recorder.message_count == 40)
    recorder.close()
    reader = BagReader(tmp_path / "mixed")
    assert reader.topics["/extra"].type == "std_msgs/msg/String"
    assert [deserialize_message(m.data, String).data for m in reader.messages(["/extra"])] == \
        [f"x{k}" for k in range(20)]
    assert reader.topics["/attitude/setpoint"].message_count == 20
    assert reader.topics["/attitude/setpoint"].offered_qos_profiles[0].durability == "volatile"


def test_split_ros_args():
    own, ros = split_ros_args(["-o", "x", "--ros-args", "-r", "a:=b", "--", "--topics", "t"])
    assert own == ["-o", "x", "--topics", "t"] and ros == ["--ros-args", "-r", "a:=b", "--"]


# ---------------------------------------------------------------------- executable
def start_recorder(args: list[str], env: dict[str, str], **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "trajstab_ros.nodes.recorder", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            **popen)


def flushed_count(bag: Path) -> int:
    try:
        return BagMetadata.from_yaml((bag / "metadata.yaml").read_text()).message_count
    except (OSError, ValueError):
        return -1


def test_cli_sigterm_finalises_the_bag(spinner, tmp_path, subprocess_env):
    bag = tmp_path / "cli"
    process = start_recorder(["-o", str(bag), "--topics", "plant/pose", "--flush-period",
                              "0.1"], subprocess_env)
    try:
        node = make_node(spinner, "publisher")
        deep = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
        publisher = node.create_publisher(PoseStamped, "plant/pose", deep)
        assert spinner.spin_until(lambda: matched([publisher]), timeout=30)
        for k in range(100):
            publisher.publish(stamped(PoseStamped, k * DT_NS, float(k)))
        assert spinner.spin_until(lambda: flushed_count(bag) == 100, timeout=30)
        process.send_signal(signal.SIGTERM)
        stdout, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, stderr
    assert "Traceback" not in stderr and "100 messages" in stdout
    reader = BagReader(bag)  # strict: finalised, with summary and footer
    assert not reader.truncated and reader.topics["/plant/pose"].message_count == 100


def _limit_file_size() -> None:
    """In the child: writes beyond 2 MB fail with EFBIG (a full disk, as far as it knows)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (2_000_000, 2_000_000))


def test_cli_full_disk_ends_with_one_error_and_a_readable_bag(spinner, tmp_path,
                                                              subprocess_env):
    bag = tmp_path / "full"
    process = start_recorder(["-o", str(bag), "--topics", "trajectory/segment",
                              "--chunk-size", "65536"], subprocess_env,
                             preexec_fn=_limit_file_size)
    try:
        node = make_node(spinner, "publisher")
        # A deep writer history: the test bursts 50 kB messages, which a depth-1 writer may
        # replace before a busy reader has them (lockstep never bursts; this test does).
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
        publisher = node.create_publisher(String, "trajectory/segment", deep)
        assert spinner.spin_until(lambda: matched([publisher]), timeout=30)
        padding = "x" * 50_000
        k = 0
        deadline = time.monotonic() + 60
        while process.poll() is None and time.monotonic() < deadline:
            for _ in range(5):
                publisher.publish(String(data=f"{k:08d}{padding}"))
                k += 1
            spinner.spin_until(lambda: process.poll() is not None, timeout=0.01)
        stdout, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 1, stderr
    assert "Traceback" not in stderr
    errors = [line for line in stderr.splitlines() if "ERROR" in line or "error:" in line]
    assert len(errors) == 1 and "full" in errors[0] and str(bag) in errors[0], stderr
    recovered = BagReader(bag, recover=True)
    numbers = [int(deserialize_message(m.data, String).data[:8]) for m in recovered.messages()]
    assert len(numbers) > 20 and numbers == list(range(numbers[0], numbers[0] + len(numbers)))
    assert 0 < flushed_count(bag) <= len(numbers)


def test_cli_unusable_output_and_help(tmp_path, subprocess_env):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    result = subprocess.run([sys.executable, "-m", "trajstab_ros.nodes.recorder", "-o",
                             str(blocker / "bag")], capture_output=True, text=True,
                            env=subprocess_env, timeout=60)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        f"recorder: error: cannot create the bag directory {blocker / 'bag'}: Not a directory"]
    # --help is answered before rclpy starts: an unusable ROS domain does not matter.
    broken_env = dict(subprocess_env, ROS_DOMAIN_ID="not-a-number")
    for module in ("recorder", "player"):
        help_result = subprocess.run([sys.executable, "-m", f"trajstab_ros.nodes.{module}",
                                      "--help"], capture_output=True, text=True,
                                     env=broken_env, timeout=60)
        assert help_result.returncode == 0 and "usage:" in help_result.stdout, module


def test_recorder_node_destroy_finalises(spinner, tmp_path):
    node = make_node(spinner, "pub")
    publisher = node.create_publisher(String, "trajectory/segment", CHAIN)
    recorder = Recorder(tmp_path / "destroyed", topics=["trajectory/segment"],
                        context=spinner.context)
    spinner.add(recorder)
    assert spinner.spin_until(lambda: matched([publisher]))
    publisher.publish(String(data="phi2"))
    assert spinner.spin_until(lambda: recorder.message_count == 1)
    spinner.executor.remove_node(recorder)
    spinner.nodes.remove(recorder)
    recorder.destroy_node()
    assert BagReader(tmp_path / "destroyed").message_count == 1


# ---------------------------------------------------------------------- across processes
RECORDED = ("plant/pose", "plant/twist", "trajectory/velocity_setpoint",
            "trajectory/accel_setpoint", "trajectory/error", "control/force",
            "control/torque")


def _recorder_beside_a_graph(spinner, tmp_path, subprocess_env, processes, name: str,
                             duration: float, options: list[str]):
    """The ``recorder`` executable (``options``) on RECORDED in a namespace of this test's
    own (another suite's graph on this host may share the domain), then the q2 graph of
    ``duration`` s in this process, once the graph shows the recorder's subscriptions (the
    controllers' first answers wait for every subscription they see). Returns (recorder
    process, bag, graph, the absolute recorded topics, the parameters)."""
    from conftest import NodeProcess

    from trajstab_ros.core import scenarios
    from trajstab_ros.nodes.graph import build_graph

    bag = tmp_path / "bag"
    namespace = f"/{name}_{os.getpid()}"
    recorder = NodeProcess("recorder", ["-o", str(bag), "--topics", *RECORDED, *options,
                                        "--ros-args", "-r", f"__ns:={namespace}"],
                           subprocess_env, tmp_path)
    processes.append(recorder)
    watcher = make_node(spinner, "watcher")
    absolute = [f"{namespace}/{topic}" for topic in RECORDED]
    assert spinner.spin_until(lambda: all(watcher.count_subscribers(t) >= 1 for t in absolute),
                              timeout=60.0), recorder.stderr
    parameters = {node: dict(values) for node, values in scenarios.get_scenario("q2")
                  .with_parameters({"plant": {"duration": duration}}).parameters.items()}
    # plant/pose listeners: trajectory manager, attitude controller, collector, recorder.
    parameters["plant"]["wait_for_subscribers"] = 4
    graph = build_graph(spinner.context, parameters, namespace=namespace)
    for node in graph.nodes:
        spinner.add(node)
    return recorder, bag, graph, absolute, parameters


#: A participant lease (s) longer than any stop below. The writers drop a reader whose
#: participant stays silent for its lease (Fast DDS's default: 20 s), and with it the
#: samples it has not acknowledged; a stopped recorder slows the writers (their unacknowledged
#: history grows), so with the default lease the run may lose the reader before 5000
#: samples wait for it (seen here: still no refusal after 24 s, then 1402 of 84,007 samples
#: in the bag).
LONG_LEASE_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="stopped_recorder" is_default_profile="true">
    <rtps><builtin><discovery_config>
      <leaseDuration><sec>600</sec></leaseDuration>
    </discovery_config></builtin></rtps>
  </participant>
</profiles>
"""


@pytest.mark.parametrize("duration, stop", [(2.0, False), (12.0, True)],
                         ids=["full_speed", "recorder_stopped_mid_run"])
def test_a_recorder_process_records_every_sample_of_a_full_speed_lockstep_run(
        spinner, tmp_path, subprocess_env, processes, duration: float, stop: bool) -> None:
    """The four nodes at full speed in this process, the recorder in its own, started before
    the first state: every stamp of every chain topic is in the bag exactly once, in order.
    Undisturbed, the run is the core's discrete loop. In the second case the recorder
    process (its participant's lease longer than the stop) is stopped (SIGSTOP: it
    acknowledges nothing) at step 200 until a writer holds 5000 unacknowledged samples and
    refuses one (Outbox's back-pressure: the run waits for the recorder); continued, the
    recorder gets everything: the bag still has every sample."""
    from trajstab_ros.core.config import loop_config_from_parameters
    from trajstab_ros.core.reference import run_discrete
    from trajstab_ros.nodes.graph import run_lockstep

    if stop:
        profile = tmp_path / "long_lease.xml"
        profile.write_text(LONG_LEASE_PROFILE)
        subprocess_env = {**subprocess_env, "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)}
    recorder, bag, graph, absolute, parameters = _recorder_beside_a_graph(
        spinner, tmp_path, subprocess_env, processes, "recorded", duration, [])
    outboxes = [node.outbox for node in graph.nodes if hasattr(node, "outbox")]
    if stop:
        assert spinner.spin_until(lambda: graph.plant.step_count >= 200, timeout=60.0)
        recorder.popen.send_signal(signal.SIGSTOP)
        try:
            # (a safety net; the refusal comes after 5000 steps, 5 to 25 s here)
            assert spinner.spin_until(lambda: any(o.stalls for o in outboxes), timeout=120.0), \
                (graph.plant.step_count, graph.plant.finished)
            assert not graph.plant.finished  # the back-pressure holds the run
        finally:
            recorder.popen.send_signal(signal.SIGCONT)
    result = run_lockstep(graph, spinner.executor, timeout=120.0)
    samples = int(round(duration * 1e9 / DT_NS)) + 1
    assert result.failure is None and result.steps == samples - 1
    if not stop:
        assert graph.plant.stats.timeouts == 0
        ref = run_discrete(loop_config_from_parameters(parameters))
        np.testing.assert_allclose(result.data.position, ref.position, rtol=0, atol=1e-9)
        np.testing.assert_allclose(result.data.force, ref.force, rtol=0, atol=1e-9)

    # The recorder flushes every second: once the metadata counts everything, stop it.
    assert spinner.spin_until(lambda: flushed_count(bag) == len(RECORDED) * samples,
                              timeout=60.0), (flushed_count(bag), recorder.stderr)
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=30.0) == 0, recorder.stderr
    stamps: dict[str, list[int]] = {topic: [] for topic in absolute}
    for message in BagReader(bag).messages():
        stamps[message.topic].append(codec.decode_stamp(message.data))
    everything = [k * DT_NS for k in range(samples)]
    for topic in absolute:
        assert stamps[topic] == everything, topic


def test_a_recorder_process_killed_mid_run_leaves_a_readable_prefix(
        spinner, tmp_path, subprocess_env, processes) -> None:
    """SIGKILL the ``recorder`` executable while it records a live lockstep graph: no
    finalisation runs, yet the bag (metadata rewritten after every flushed chunk, the file
    read with ``recover``) holds, per chain topic, every stamp from 0 up to where it got,
    once each, with no gap."""
    from trajstab_ros.nodes.graph import run_lockstep

    recorder, bag, graph, absolute, _ = _recorder_beside_a_graph(
        spinner, tmp_path, subprocess_env, processes, "killed", 3.0,
        ["--flush-period", "0.1", "--chunk-size", "4096"])
    # Killed once a chunk is on disk and while the run goes on (3000 states: below the 5000
    # samples after which the writers would wait for the dead reader).
    # (step count first: reading the metadata on every spin would pace the run)
    assert spinner.spin_until(lambda: graph.plant.step_count > 300 and flushed_count(bag) > 0,
                              timeout=60.0), (flushed_count(bag), graph.plant.step_count)
    recorder.popen.send_signal(signal.SIGKILL)
    assert not graph.plant.finished  # mid-run
    assert recorder.wait(timeout=10.0) == -signal.SIGKILL
    run = run_lockstep(graph, spinner.executor, timeout=60.0)
    assert run.failure is None

    stamps: dict[str, list[int]] = {topic: [] for topic in absolute}
    for message in BagReader(bag, recover=True).messages():
        stamps[message.topic].append(codec.decode_stamp(message.data))
    assert sum(map(len, stamps.values())) >= flushed_count(bag) > 0
    for topic, got in stamps.items():
        assert got == [k * DT_NS for k in range(len(got))], topic  # a prefix, no gap


CHAIN_TOPICS = ("plant/pose", "plant/twist", "trajectory/error", "control/force", "control/torque")


@pytest.mark.parametrize("when", ["before", "with", "after"])
def test_a_recorder_process_started_before_with_or_after_the_graph_records_every_stamp(
        spinner, tmp_path, subprocess_env, processes, when: str) -> None:
    """The four nodes and the recorder, each in a process of its own, with the waits that
    sim.launch.py gives them (the plant waits for its three plant/pose readers, the recorder
    among them; every other node holds its first answer until its outputs have two matched
    readers: the next node and the recorder). Whether the recorder starts before the
    nodes, with them or once they are all up, the bag holds every chain stamp once, from
    t_0 on."""
    from conftest import NodeProcess

    duration = 0.5
    samples = int(round(duration * 1e9 / DT_NS)) + 1
    config = Path(__file__).resolve().parents[1] / "config" / "q2.yaml"
    bag = tmp_path / "bag"
    watcher = make_node(spinner, "watcher")

    def start_recorder() -> NodeProcess:
        process = NodeProcess("recorder", ["-o", str(bag), "--topics", *CHAIN_TOPICS],
                              subprocess_env, tmp_path)
        processes.append(process)
        return process

    def start_nodes() -> NodeProcess:
        common = ["--ros-args", "--params-file", str(config)]
        for name in ("trajectory_manager", "translational_controller", "attitude_controller"):
            processes.append(NodeProcess(name, [*common, "-p", "wait_for_subscribers:=2"],
                                         subprocess_env, tmp_path))
        plant = NodeProcess("plant", [*common, "-p", f"duration:={duration}",
                                      "-p", "wait_for_subscribers:=3"], subprocess_env, tmp_path)
        processes.append(plant)
        return plant

    def visible() -> set[str]:
        return {name for name, _ in watcher.get_node_names_and_namespaces()}

    if when == "before":
        recorder = start_recorder()
        assert spinner.spin_until(lambda: "recorder" in visible(), timeout=60.0)
        plant = start_nodes()
    elif when == "with":
        recorder = start_recorder()
        plant = start_nodes()
    else:
        plant = start_nodes()
        assert spinner.spin_until(lambda: {"plant", "trajectory_manager",
                                           "translational_controller",
                                           "attitude_controller"} <= visible(), timeout=60.0)
        recorder = start_recorder()
    assert plant.wait(timeout=90.0) == 0, plant.stderr
    assert spinner.spin_until(lambda: flushed_count(bag) == len(CHAIN_TOPICS) * samples,
                              timeout=60.0), (flushed_count(bag), recorder.stderr)
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=30.0) == 0, recorder.stderr
    stamps: dict[str, list[int]] = {f"/{topic}": [] for topic in CHAIN_TOPICS}
    for message in BagReader(bag).messages():
        stamps[message.topic].append(codec.decode_stamp(message.data))
    everything = [k * DT_NS for k in range(samples)]
    for topic, values in stamps.items():
        assert values == everything, (topic, len(values))
