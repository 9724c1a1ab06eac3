"""Player: every message once, in log-time order, on the schedule scaled by the rate.

Timing is asserted on the pure schedule (due offsets computed from log times) and on the
order and stamps of what subscribers receive, never on wall-clock durations.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from trajstab_ros.bag import BagWriter, OfferedQos
from trajstab_ros.bag.msgdef import MessageDefinition
from trajstab_ros.bag.playback import PlaybackSchedule
from trajstab_ros.nodes.player import Player, playback_qos

T0 = 1_700_000_000_000_000_000  # bag times are absolute (ns since the epoch)
# Irregular log times (ns after T0) so that a wrong offset or order shows.
POSE_TIMES = [0, 10_000_000, 25_000_000, 25_000_000, 60_000_000, 61_000_000, 120_000_000,
              200_000_000, 201_000_000, 300_000_000]
TWIST_TIMES = [5_000_000, 25_000_000, 90_000_000, 250_000_000, 299_000_000]


def write_bag(path: Path) -> Path:
    """Poses and twists (stamp = log time, x = index) and one message of an unknown type."""
    latched = OfferedQos(depth=1, durability="transient_local")
    with BagWriter(path) as writer:
        writer.add_topic("/plant/pose", "geometry_msgs/msg/PoseStamped", [latched])
        writer.add_topic("/plant/twist", "geometry_msgs/msg/TwistStamped", [latched])
        writer.add_topic("/segment", "std_msgs/msg/String", [OfferedQos()])
        writer.add_topic("/alien", "alien_msgs/msg/Probe", [],
                         definition=MessageDefinition("alien_msgs/msg/Probe", "ros2msg",
                                                      "float64 x\n"))
        events = [(t, "/plant/pose", k) for k, t in enumerate(POSE_TIMES)]
        events += [(t, "/plant/twist", k) for k, t in enumerate(TWIST_TIMES)]
        for t, topic, k in sorted(events, key=lambda e: (e[0], e[1] != "/plant/pose")):
            msg = PoseStamped() if topic == "/plant/pose" else TwistStamped()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + t, 1_000_000_000)
            if topic == "/plant/pose":
                msg.pose.position.x = float(k)
            else:
                msg.twist.linear.x = float(k)
            writer.write(topic, serialize_message(msg), T0 + t)
        writer.write("/segment", serialize_message(String(data="phi1")), T0 + 150_000_000)
        writer.write("/alien", b"\x00\x01\x00\x00" + bytes(8), T0 + 50_000_000)
    return path


# ---------------------------------------------------------------------- pure schedule
def test_schedule_scales_relative_log_time_by_rate():
    schedule = PlaybackSchedule(T0, T0 + 300_000_000, rate=4.0)
    assert schedule.start_ns == T0
    assert [schedule.due_offset(T0 + t) for t in POSE_TIMES] == \
        [t / 1e9 / 4.0 for t in POSE_TIMES]
    assert schedule.pass_duration == pytest.approx(0.075, abs=1e-15)
    slow = PlaybackSchedule(T0, T0 + 300_000_000, rate=0.5)
    assert slow.due_offset(T0 + 200_000_000) == pytest.approx(
        8 * schedule.due_offset(T0 + 200_000_000), rel=1e-15)


def test_schedule_start_offset_and_clock_ticks():
    schedule = PlaybackSchedule(T0, T0 + 300_000_000, rate=2.0, start_offset_s=0.1)
    assert schedule.start_ns == T0 + 100_000_000
    assert not schedule.includes(T0 + 61_000_000) and schedule.includes(T0 + 100_000_000)
    assert schedule.due_offset(T0 + 200_000_000) == pytest.approx(0.05, abs=1e-15)
    # Tick k at k/hz wall seconds carries bag time start + k * rate / hz.
    assert schedule.clock_tick(0, 100.0) == (0.0, T0 + 100_000_000)
    assert schedule.clock_tick(3, 100.0) == (0.03, T0 + 160_000_000)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            PlaybackSchedule(T0, T0 + 1, rate=bad)
    with pytest.raises(ValueError):
        PlaybackSchedule(T0, T0 + 1, start_offset_s=-1.0)


def test_playback_qos_follows_recorded_offers():
    latched = playback_qos([OfferedQos(depth=1, durability="transient_local")] * 2)
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert latched.reliability == ReliabilityPolicy.RELIABLE
    assert latched.history == HistoryPolicy.KEEP_ALL  # reliable: nothing replaced unread
    mixed = playback_qos([OfferedQos(durability="transient_local"), OfferedQos()])
    assert mixed.durability == DurabilityPolicy.VOLATILE  # differing offers: the default
    assert mixed.history == HistoryPolicy.KEEP_ALL
    best_effort = playback_qos([OfferedQos(reliability="best_effort", depth=50)])
    assert best_effort.reliability == ReliabilityPolicy.BEST_EFFORT
    assert best_effort.history == HistoryPolicy.KEEP_LAST and best_effort.depth == 50


# ---------------------------------------------------------------------- in-process playback
class Collector:
    """Subscribes to topics and keeps (topic, message) in arrival order."""

    def __init__(self, node, topics: dict[str, type], latched: bool = True) -> None:
        self.received: list[tuple[str, object]] = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                         else DurabilityPolicy.VOLATILE)
        for topic, message_type in topics.items():
            node.create_subscription(message_type, topic,
                                     lambda msg, topic=topic: self.received.append((topic, msg)),
                                     qos if topic != "/clock" else 100)

    def of(self, topic: str) -> list:
        return [msg for t, msg in self.received if t == topic]


def test_player_delivers_every_message_once_in_order_at_scaled_times(spinner, tmp_path):
    bag = write_bag(tmp_path / "bag")
    import rclpy

    listener = spinner.add(rclpy.create_node("listener", context=spinner.context))
    collector = Collector(listener, {"/replay/pose": PoseStamped, "/plant/twist": TwistStamped,
                                     "/clock": Clock})
    player = spinner.add(Player(bag, rate=4.0, remap={"/plant/pose": "/replay/pose"},
                                topics=["/plant/pose", "plant/twist", "/alien"], clock_hz=200.0,
                                wait_for_subscribers=1, record_log=True,
                                context=spinner.context))
    assert player.skipped == {"/alien": "type alien_msgs/msg/Probe is not installed"}
    player.start()
    total = len(POSE_TIMES) + len(TWIST_TIMES)
    assert spinner.spin_until(
        lambda: player.done.is_set() and len(collector.received) - len(collector.of("/clock"))
        >= total, timeout=20)
    spinner.spin_until(lambda: False, timeout=0.2)  # a late duplicate would show up here
    assert player.error is None and player.passes == 1

    poses = collector.of("/replay/pose")
    twists = collector.of("/plant/twist")
    assert [p.pose.position.x for p in poses] == [float(k) for k in range(len(POSE_TIMES))]
    assert [t.twist.linear.x for t in twists] == [float(k) for k in range(len(TWIST_TIMES))]
    assert player.counts == {"/plant/pose": len(POSE_TIMES), "/plant/twist": len(TWIST_TIMES)}

    # Published in log-time order, each due (log time - start) / rate after the start, and
    # never sent before it was due.
    log_times = [p.log_time for p in player.played]
    assert log_times == sorted(T0 + t for t in POSE_TIMES + TWIST_TIMES)
    assert [p.due_offset for p in player.played] == \
        [(t - T0) / 1e9 / 4.0 for t in log_times]
    assert all(p.sent_offset >= p.due_offset for p in player.played)
    # ... and not much after: the player sleeps until each due time, then publishes. On this
    # 2-core machine the lateness measured 0.15-0.3 ms median, 1-2.7 ms worst (2026-12-16,
    # load 1-4); 3 ms for the median and 50 ms for the worst (a scheduler stall) still fail
    # a player that sleeps a tick too long or drifts (the 15 messages span 75 ms).
    lateness = sorted(p.sent_offset - p.due_offset for p in player.played)
    assert lateness[len(lateness) // 2] < 0.003 and lateness[-1] < 0.05, lateness
    # Per topic the receive order is the publish order (stamps ascending as in the bag).
    stamps = [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in poses]
    assert stamps == [T0 + t for t in POSE_TIMES]

    # /clock: bag time, 200 Hz wall ticks = 20 ms of bag time each at rate 4, through the bag.
    clocks = [c.clock.sec * 10**9 + c.clock.nanosec for c in collector.of("/clock")]
    assert player.clock_stamps == [T0 + k * 20_000_000 for k in range(len(clocks))]
    assert clocks == player.clock_stamps and len(clocks) in (15, 16)


def test_a_subscription_made_while_the_player_settles_gets_every_message(spinner, tmp_path):
    """With no wait asked for, the player still waits until the graph has held still for
    ``discovery_settle`` s with every subscription it shows matched: a subscription made
    0.3 s after the player started (as a subscriber's match arrives some time after a
    player's start) gets every message; starting at once, the first 300 ms of the bag
    (rate 1) would already have gone to nobody."""
    import rclpy

    bag = write_pose_bag(tmp_path / "poses", 1000)
    player = spinner.add(Player(bag, discovery_settle=1.0, context=spinner.context))
    player.start()
    assert not spinner.spin_until(player.done.is_set, timeout=0.3)
    listener = spinner.add(rclpy.create_node("late_listener", context=spinner.context))
    collector = Collector(listener, {"/plant/pose": PoseStamped}, latched=False)
    assert spinner.spin_until(
        lambda: player.done.is_set() and len(collector.of("/plant/pose")) >= 1000, timeout=30)
    stamps = [stamp.sec * 10**9 + stamp.nanosec
              for stamp in (message.header.stamp for message in collector.of("/plant/pose"))]
    assert stamps == [k * 1_000_000 for k in range(1000)]


def test_player_start_offset_topic_selection_and_loop(spinner, tmp_path):
    bag = write_bag(tmp_path / "bag")
    player = spinner.add(Player(bag, rate=10.0, topics=["/plant/pose"], start_offset=0.1,
                                loop=True, record_log=True, context=spinner.context))
    player.start()
    played_after = [T0 + t for t in POSE_TIMES if t >= 100_000_000]
    assert spinner.spin_until(lambda: len(player.played) >= 2 * len(played_after), timeout=20)
    player.stop()
    first, second = (([p.log_time for p in player.played if p.pass_index == i]) for i in (0, 1))
    assert first == second == played_after  # the loop starts over from the start offset
    assert {p.topic for p in player.played} == {"/plant/pose"}
    assert player.played[0].due_offset == pytest.approx(0.002)  # (120 ms - 100 ms) / 10


def test_player_plays_a_rosbags_written_bag(spinner, tmp_path):
    import rclpy
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / "foreign"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/chatter", "std_msgs/msg/String",
                                           typestore=typestore)
        for k in range(4):
            writer.write(connection, T0 + k * 1_000_000, typestore.serialize_cdr(
                typestore.types["std_msgs/msg/String"](data=f"m{k}"), "std_msgs/msg/String"))
    listener = spinner.add(rclpy.create_node("listener", context=spinner.context))
    collector = Collector(listener, {"/chatter": String}, latched=False)
    player = spinner.add(Player(path, wait_for_subscribers=1, context=spinner.context))
    player.start()
    assert spinner.spin_until(lambda: len(collector.received) >= 4, timeout=20)
    assert [m.data for m in collector.of("/chatter")] == ["m0", "m1", "m2", "m3"]


# ---------------------------------------------------------------------- executable
def run_player(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "trajstab_ros.nodes.player", *args],
                          capture_output=True, text=True, env=env, timeout=60)


def write_pose_bag(path: Path, poses: int, first: int = 0) -> Path:
    """``poses`` plant/pose at 1 kHz (stamp = log time = k ms, k from ``first``), offered as
    the recorder of the time before keep-all recorded it: reliable, transient-local, depth 1."""
    with BagWriter(path) as writer:
        writer.add_topic("/plant/pose", "geometry_msgs/msg/PoseStamped",
                         [OfferedQos(depth=1, durability="transient_local")])
        message = PoseStamped()
        for k in range(first, first + poses):
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(
                k * 1_000_000, 1_000_000_000)
            writer.write("/plant/pose", serialize_message(message), k * 1_000_000)
    return path


LISTENER = """
import sys, time
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.experimental import EventsExecutor
from rclpy.serialization import deserialize_message
from geometry_msgs.msg import PoseStamped

expected, topic, announce = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
rclpy.init()
node = rclpy.create_node("lagging_listener")
stamps = []


def on_pose(data):
    stamp = deserialize_message(data, PoseStamped).header.stamp
    stamps.append(stamp.sec * 10**9 + stamp.nanosec)
    if len(stamps) == announce:
        print(announce, flush=True)


node.create_subscription(PoseStamped, topic, on_pose, QoSProfile(
    history=HistoryPolicy.KEEP_ALL, depth=1, reliability=ReliabilityPolicy.RELIABLE), raw=True)
executor = EventsExecutor()
executor.add_node(node)
deadline = time.monotonic() + 120.0
while len(stamps) < expected and time.monotonic() < deadline:
    executor.spin_once(timeout_sec=0.1)
print(len(stamps), stamps == [k * 1_000_000 for k in range(expected)], flush=True)
# Stay matched until the test has the player's flush: a reader acknowledges on the writer's
# next heartbeat, and one that exits first leaves the writer waiting for its lease to end.
sys.stdin.read()
"""


@pytest.mark.parametrize("rate, poses", [(1.0, 5001), (20.0, 10001)])
def test_a_subscriber_in_another_process_that_lags_receives_every_message(
        spinner, tmp_path, subprocess_env, rate: float, poses: int) -> None:
    """A reliable keep-all subscriber in another process is stopped (SIGSTOP: its DDS
    threads too, so it acknowledges nothing) once it has taken the first 1000 messages: at
    rate 1 for 2000 messages (more than the shared-memory port queue (512) and a keep_last
    10 history hold: a listener got 3,676 of 5,001 that way), at rate 20 (a 10 s bag) until
    the player is held back by its full 5000-message history. It still gets every message,
    in order, once.

    The stop point is a protocol, not a race with the player: the first 1000 messages come
    from one player, the rest from a second one that starts only once the listener is
    stopped (both matched it before: a stopped process cannot be discovered). With one
    player stopped after its 1000th message, a fast player had sometimes published so much
    more before the signal landed that fewer than 5000 (or 2000) were left to hold back."""
    import os
    import select
    import signal
    import subprocess
    import sys
    import time

    first = 1000
    head = write_pose_bag(tmp_path / "head", first)
    tail = write_pose_bag(tmp_path / "tail", poses - first, first=first)
    script = tmp_path / "listener.py"
    script.write_text(LISTENER)
    # A topic of this test's own: another suite's graph on this host may share the domain.
    topic = f"/lagging_listener_{os.getpid()}/pose"
    listener = subprocess.Popen([sys.executable, str(script), str(poses), topic, str(first)],
                                env=subprocess_env, stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        head_player, tail_player = players = [
            spinner.add(Player(bag, rate=rate, wait_for_subscribers=1,
                               remap={"/plant/pose": topic}, node_name=f"player_{name}",
                               context=spinner.context))
            for name, bag in (("head", head), ("tail", tail))]
        assert spinner.spin_until(lambda: all(
            p.subscription_counts()["/plant/pose"] >= 1 for p in players), timeout=60.0)
        head_player.start()
        assert select.select([listener.stdout], [], [], 60.0)[0], "no message taken"
        assert listener.stdout.readline().split() == [str(first)]
        listener.send_signal(signal.SIGSTOP)
        deadline = time.monotonic() + 10.0
        while Path(f"/proc/{listener.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] \
                != "T":
            assert time.monotonic() < deadline, "the listener did not stop"
            time.sleep(0.01)
        tail_player.start()
        played = lambda: tail_player.counts["/plant/pose"]  # noqa: E731
        if rate == 1.0:
            assert spinner.spin_until(lambda: played() >= 2000, timeout=30.0)
        else:
            assert spinner.spin_until(lambda: tail_player.blocked > 0, timeout=30.0), played()
        listener.send_signal(signal.SIGCONT)
        assert spinner.spin_until(tail_player.done.is_set, timeout=60.0)
        assert head_player.flush(timeout=30.0) and tail_player.flush(timeout=30.0)
        stdout, stderr = listener.communicate(timeout=60.0)
    finally:
        if listener.poll() is None:
            listener.send_signal(signal.SIGCONT)
            listener.kill()
    assert listener.returncode == 0, stderr
    assert stdout.split() == [str(poses), "True"], (stdout, stderr)
    assert head_player.counts == {"/plant/pose": first} and head_player.error is None
    assert tail_player.counts == {"/plant/pose": poses - first} and tail_player.error is None
    assert (tail_player.blocked > 0) == (rate == 20.0)


def test_player_cli_rejects_bad_bags_cleanly(tmp_path, subprocess_env):
    bag = write_bag(tmp_path / "bag")
    truncated = tmp_path / "truncated.mcap"
    content = (bag / "bag_0.mcap").read_bytes()
    truncated.write_bytes(content[: len(content) * 2 // 3])
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not a bag\n" * 100)
    empty = tmp_path / "empty.mcap"
    empty.touch()
    for path, expected in ((truncated, "truncated"), (garbage, "not an MCAP file"),
                           (tmp_path / "missing", "not found"), (empty, "empty")):
        result = run_player([str(path)], subprocess_env)
        assert result.returncode == 1, (path, result.stderr)  # a bad bag: a runtime error
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], result.stderr
        assert "Traceback" not in result.stderr + result.stdout


def test_player_cli_plays_to_the_end_with_summary(tmp_path, subprocess_env):
    bag = write_bag(tmp_path / "bag")
    result = run_player([str(bag), "--rate", "20", "--clock", "--remap",
                         "/plant/pose:=/replay/pose"], subprocess_env)
    assert result.returncode == 0, result.stderr
    summary = result.stdout.strip().splitlines()[-1]
    assert f"played {len(POSE_TIMES) + len(TWIST_TIMES) + 1} messages" in summary
    assert f"/plant/pose {len(POSE_TIMES)}" in summary and "/segment 1" in summary
    assert "skipped /alien" in summary
    assert "alien_msgs/msg/Probe is not installed" in result.stderr
    assert "Traceback" not in result.stderr
    help_result = run_player(["--help"], subprocess_env)
    assert help_result.returncode == 0 and "--start-offset" in help_result.stdout


LISTENER_SCRIPT = Path(__file__).with_name("pose_listener.py")


def start_listener(processes, env: dict[str, str], directory: Path, topic: str, tag: str,
                   *options: str):
    """A pose_listener.py process on ``topic``, once its subscription exists."""
    import time

    from conftest import NodeProcess

    listener = NodeProcess("pose_listener", [topic, *options], env, directory, tag=tag,
                           command=[sys.executable, str(LISTENER_SCRIPT)])
    processes.append(listener)
    deadline = time.monotonic() + 30.0
    while "subscribed" not in listener.stdout_path.read_text():
        assert listener.running() and time.monotonic() < deadline, listener.log_tail()
        time.sleep(0.02)
    return listener


def listener_result(listener, timeout: float = 30.0) -> dict:
    """What the listener received (it ends once the player's publisher is gone)."""
    import json

    assert listener.wait(timeout) == 0, listener.log_tail()
    return json.loads(listener.stdout_path.read_text().splitlines()[-1])


def test_a_subscriber_in_its_own_process_receives_every_message_in_five_rounds_of_five(
        tmp_path, subprocess_env, processes):
    """A reliable keep-all subscriber in a process of its own, started before the player
    executable (``--wait-for-subscribers 1``, 5 kHz): every message of a 5,001-message bag,
    in order, once, in each of 5 rounds. (Starting at once, as ros2 bag play does, the
    messages published before the publisher had matched the subscription were lost: 60 to
    all 5,001 at rate 1.)"""
    import os

    poses = 5001
    bag = write_pose_bag(tmp_path / "poses", poses)
    topic = f"/own_process_{os.getpid()}/pose"
    for round_ in range(5):
        listener = start_listener(processes, subprocess_env, tmp_path, topic, str(round_),
                                  "--keep-all")
        result = run_player([str(bag), "--rate", "5", "--wait-for-subscribers", "1",
                             "--remap", f"/plant/pose:={topic}"], subprocess_env)
        assert result.returncode == 0, result.stderr
        assert f"/plant/pose {poses}" in result.stdout.strip().splitlines()[-1]
        received = listener_result(listener)
        assert received["stamps"] == [k * 1_000_000 for k in range(poses)], (
            round_, received["received"])


def test_a_reliable_subscriber_that_never_acknowledges_makes_the_player_fail(
        tmp_path, subprocess_env, processes):
    """Of two subscribers, one is stopped (SIGSTOP) once the player has matched it: the
    player says what it waits for, plays to the other, waits ``--wait-for-all-acked`` for
    the stopped one and exits EXIT_NOT_ACKNOWLEDGED with one error line naming the topic;
    its summary counts what it sent."""
    import os
    import signal
    import time

    from conftest import NodeProcess

    from trajstab_ros.nodes.player import EXIT_NOT_ACKNOWLEDGED

    bag = write_pose_bag(tmp_path / "poses", 200)
    topic = f"/never_acked_{os.getpid()}/pose"
    stopped = start_listener(processes, subprocess_env, tmp_path, topic, "stopped")
    player = NodeProcess("player", [str(bag), "--wait-for-subscribers", "2",
                                    "--wait-for-all-acked", "1000",
                                    "--remap", f"/plant/pose:={topic}"],
                         subprocess_env, tmp_path,
                         command=[sys.executable, "-m", "trajstab_ros.nodes.player"])
    processes.append(player)
    deadline = time.monotonic() + 30.0
    while f"{topic} 1 of 2" not in player.stderr:  # matched the first one, waits for two
        assert player.running() and time.monotonic() < deadline, player.log_tail()
        time.sleep(0.05)
    stopped.popen.send_signal(signal.SIGSTOP)
    try:
        while Path(f"/proc/{stopped.popen.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] \
                != "T":
            assert time.monotonic() < deadline
            time.sleep(0.01)
        other = start_listener(processes, subprocess_env, tmp_path, topic, "other",
                               "--keep-all")
        assert player.wait(30.0) == EXIT_NOT_ACKNOWLEDGED, player.log_tail()
    finally:
        stopped.popen.send_signal(signal.SIGCONT)
    errors = [line for line in player.stderr.splitlines() if "error" in line.lower()
              and "RTPS_TRANSPORT_SHM" not in line]
    assert len(errors) == 1 and topic in errors[0] and "acknowledged" in errors[0], errors
    assert "/plant/pose 200" in player.stdout_path.read_text().strip().splitlines()[-1]
    assert listener_result(other)["stamps"] == [k * 1_000_000 for k in range(200)]
