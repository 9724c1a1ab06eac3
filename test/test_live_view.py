"""The live view: a real WebSocket client of the Foxglove protocol (``websockets``) against
the live_view node next to the in-process graph, and against ``trajstab run --live``.

What arrives is checked against what the graph did: the channels carry the bag writer's
ros2msg definitions, the frames the CDR bytes the plant published (decoded with the
package's codec and with rclpy, equal to the collector's state at the same stamp), and a
slow viewer neither blocks the server nor loses the newest message.
"""
from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import foxglove
import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMessage
from rclpy.serialization import deserialize_message
from test_nodes_lockstep import scenario_parameters, start_graph
from visualization_msgs.msg import Marker, MarkerArray
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from trajstab_ros.bag.msgdef import message_definition
from trajstab_ros.contract import codec, topics
from trajstab_ros.contract.topics import TOPICS
from trajstab_ros.nodes.graph import run_lockstep
from trajstab_ros.nodes.live_view import LiveViewNode

#: What the client offers: the SDK's protocol name and the one it replaced (v0.30 of the
#: SDK accepts only the former; older servers only the latter).
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = 0x01
TIME = 0x02
TRAJSTAB = Path(sys.executable).with_name("trajstab")


def frame(data: bytes) -> tuple[int, int, bytes]:
    """A Message Data frame: (subscription id, log time ns, payload)."""
    assert data[0] == MESSAGE_DATA
    subscription, log_time = struct.unpack_from("<IQ", data, 1)
    return subscription, log_time, data[13:]


def handshake(port: int, timeout: float = 20.0) -> tuple[ClientConnection, dict, dict]:
    """Connect (retrying until the server is up), read serverInfo and advertise: the
    connection, serverInfo, and the channels by topic."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            client = connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, proxy=None,
                             max_size=None, open_timeout=5).__enter__()
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)
    info, channels = None, None
    while info is None or channels is None:
        message = client.recv(timeout=timeout)
        if isinstance(message, str):
            op = json.loads(message)
            if op["op"] == "serverInfo":
                info = op
            elif op["op"] == "advertise":
                channels = {channel["topic"]: channel for channel in op["channels"]}
    return client, info, channels


def subscribe(client: ClientConnection, channels: dict, *names: str) -> dict[int, str]:
    """Subscribe to ``names``; subscription id -> topic."""
    ids = {index + 1: name for index, name in enumerate(names)}
    client.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": sid, "channelId": channels[name]["id"]} for sid, name in ids.items()]}))
    return ids


class Reader(threading.Thread):
    """Reads message frames into ``frames[topic]`` (log time, payload) until stopped."""

    def __init__(self, client: ClientConnection, ids: dict[int, str]) -> None:
        super().__init__(daemon=True)
        self.client, self.ids = client, ids
        self.frames: dict[str, list[tuple[int, bytes]]] = {name: [] for name in ids.values()}
        self.times: list[int] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                data = self.client.recv(timeout=0.1)
            except TimeoutError:
                continue
            except ConnectionClosed:  # the run ended: its server closed
                return
            if isinstance(data, bytes) and data[0] == MESSAGE_DATA:
                subscription, log_time, payload = frame(data)
                self.frames[self.ids[subscription]].append((log_time, payload))
            elif isinstance(data, bytes) and data[0] == TIME:
                self.times.append(struct.unpack_from("<Q", data, 1)[0])


def wait_for(predicate, spinner=None, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        if spinner is not None:
            spinner.executor.spin_once(timeout_sec=0.02)
        else:
            time.sleep(0.02)
    return True


@pytest.fixture
def live(spinner, request):
    # A test may ask for another rate: @pytest.mark.parametrize("live", [RATE], indirect=True)
    node = LiveViewNode(context=spinner.context, port=0, rate=getattr(request, "param", None))
    node.spin_in_background()
    try:
        yield node
    finally:
        node.destroy_node()


# 100 Hz: a 0.5 s run takes well over 10 ms of wall time but far less than a second (at the
# default 10 Hz a fast machine ran it between two samples).
@pytest.mark.parametrize("live", [100.0], indirect=True)
def test_a_viewer_gets_the_channels_and_the_plant_pose_bytes_as_published(
        spinner, live) -> None:
    parameters = scenario_parameters("q2", 0.5)
    graph = start_graph(spinner, parameters)
    client, info, channels = handshake(live.port)
    try:
        assert client.subprotocol in SUBPROTOCOLS
        assert "time" in info["capabilities"]
        # One channel per contract topic, with the bag writer's schema, CDR encoded.
        assert set(channels) == {topic.resolved() for topic in TOPICS}
        for topic in TOPICS:
            channel = channels[topic.resolved()]
            assert channel["encoding"] == "cdr"
            assert channel["schemaName"] == topic.type
            assert channel["schemaEncoding"] == "ros2msg"
            assert channel["schema"] == message_definition(topic.type).text
        assert live.watched == []  # nobody watches: no per-step subscription at all

        pose_topic, markers_topic = topics.PLANT_POSE.resolved(), topics.MARKERS.resolved()
        path_topic = topics.PATH.resolved()
        reader = Reader(client, subscribe(client, channels, pose_topic, markers_topic,
                                          path_topic))
        reader.start()
        assert wait_for(lambda: live.watched == [pose_topic], spinner), live.watched
        assert wait_for(lambda: all(s.get_publisher_count() == 1 for s in live.subscriptions
                                    if s.topic_name == pose_topic), spinner)
        run = run_lockstep(graph, spinner.executor, timeout=120.0)
        last_stamp = run.steps * 1_000_000
        # The newest state always reaches the viewer (the readers keep the latest).
        assert wait_for(lambda: any(t == last_stamp for t, _ in reader.frames[pose_topic]),
                        spinner), reader.frames[pose_topic][-3:]
        assert wait_for(lambda: reader.frames[path_topic], spinner)
        reader.stop.set()
        reader.join()
    finally:
        client.close()

    data = run.data
    row_of = {int(stamp): row for row, stamp in enumerate(data.pose_stamps)}
    poses = reader.frames[pose_topic]
    log_times = [log_time for log_time, _ in poses]
    assert log_times == sorted(set(log_times))  # each state once, in order
    for log_time, payload in poses:
        decoded = codec.decode(topics.PLANT_POSE, payload)
        assert decoded.stamp_ns == log_time  # log time = the state's stamp (simulated)
        assert decoded.frame_id == "world"
        row = row_of[log_time]
        np.testing.assert_array_equal(decoded.values[:3], data.position[row])
        np.testing.assert_array_equal(decoded.values[3:], data.quaternion[row])
        message = deserialize_message(payload, PoseStamped)  # rclpy reads the bytes too
        assert message.pose.position.x == data.position[row][0]
    # Sampled, not every step (at most `rate` per second of wall time), but the run moved.
    assert 1 < len(poses) < len(data.pose_stamps)
    assert np.linalg.norm(codec.decode(topics.PLANT_POSE, poses[-1][1]).values[:3]
                          - data.position[0]) > 1.0
    assert reader.times and max(reader.times) <= last_stamp

    # Latched topics published before the viewer subscribed were sent again to it.
    markers = deserialize_message(reader.frames[markers_topic][-1][1], MarkerArray)
    strips = [m for m in markers.markers if m.type == Marker.LINE_STRIP]
    assert [m.text for m in strips] == ["curve"]
    path = deserialize_message(reader.frames[path_topic][-1][1], PathMessage)
    assert path.header.frame_id == "world" and len(path.poses) > 20


def test_unsubscribing_drops_the_per_step_subscription(spinner, live) -> None:
    client, _, channels = handshake(live.port)
    try:
        name = topics.PLANT_TWIST.resolved()
        subscribe(client, channels, name)
        assert wait_for(lambda: live.watched == [name], spinner)
        client.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [1]}))
        assert wait_for(lambda: live.watched == [], spinner)
        assert all(s.topic_name != name for s in live.subscriptions)
    finally:
        client.close()


def test_a_stalled_viewer_never_blocks_logging_and_keeps_the_newest() -> None:
    """What the SDK does with a viewer that reads nothing (the live view's configuration:
    a bounded queue per client, ``message_backlog_size``): ``Channel.log`` returns at once,
    the oldest messages are dropped, the newest arrive."""
    context = foxglove.Context()
    channel = foxglove.Channel("/big", message_encoding="cdr", context=context,
                               schema=foxglove.Schema(name="std_msgs/msg/String",
                                                      encoding="ros2msg", data=b"string data"))
    server = foxglove.start_server(port=0, context=context, message_backlog_size=16)
    try:
        client, _, channels = handshake(server.port)
        subscribe(client, channels, "/big")
        assert wait_for(channel.has_sinks)
        count, payload = 3000, bytes(65536)  # 196 MB: far more than any socket buffers
        for index in range(count):
            channel.log(struct.pack("<I", index) + payload, log_time=index)
        received = []
        while True:  # the stalled viewer now reads what was kept for it
            try:
                data = client.recv(timeout=2.0)
            except TimeoutError:
                break
            if isinstance(data, bytes) and data[0] == MESSAGE_DATA:
                received.append(struct.unpack_from("<I", frame(data)[2])[0])
        client.close()
    finally:
        server.stop()
    assert received == sorted(received) and len(received) < count
    assert received[-1] == count - 1


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_trajstab_run_live_serves_the_run(tmp_path, subprocess_env) -> None:
    port = _free_port()
    env = {**subprocess_env, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        [str(TRAJSTAB), "run", "q2", "--duration", "5", "--engine", "ros", "--live",
         str(port), "--out", str(tmp_path / "run")], env=env, cwd=tmp_path,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        client, _, channels = handshake(port, timeout=60.0)
        name = topics.PLANT_POSE.resolved()
        reader = Reader(client, subscribe(client, channels, name))
        reader.start()
        assert wait_for(lambda: len(reader.frames[name]) >= 3, timeout=60.0)
        _, stderr = process.communicate(timeout=120)
        reader.stop.set()
        reader.join()
        client.close()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, stderr[-2000:]
    assert f"live view: ws://127.0.0.1:{port}" in stderr
    from trajstab_ros.bag import BagReader

    recorded = {codec.decode_stamp(message.data): message.data
                for message in BagReader(tmp_path / "run" / "bag").messages()
                if message.topic == name}
    assert len(recorded) == 5001
    for log_time, payload in reader.frames[name]:
        pose = codec.decode(topics.PLANT_POSE, payload)
        assert pose.stamp_ns == log_time and pose.frame_id == "world"
        assert abs(np.linalg.norm(pose.values[3:]) - 1.0) < 1e-12
        assert payload == recorded[log_time]  # the bytes the plant published, as recorded


def test_the_live_view_executable_serves_and_stops_cleanly_on_sigint(
        tmp_path, subprocess_env, processes) -> None:
    """``ros2 run trajstab_ros live_view``: a viewer gets every contract channel; SIGINT
    ends it with exit code 0 and no server listens on the port any more."""
    import signal

    from conftest import NodeProcess

    port = _free_port()
    process = NodeProcess("live_view", ["--ros-args", "-p", f"port:={port}", "-p",
                                        "rate:=20.0"], subprocess_env, tmp_path)
    processes.append(process)
    client, info, channels = handshake(port, timeout=60.0)
    assert set(channels) == {topic.resolved() for topic in TOPICS}
    client.close()
    process.popen.send_signal(signal.SIGINT)
    assert process.wait(timeout=30.0) == 0, process.stderr
    assert "Traceback" not in process.stderr
    with socket.socket() as probe:  # nobody listens there (TIME_WAIT sockets aside)
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind(("127.0.0.1", port))
        probe.listen()


def test_a_taken_port_is_one_line_and_exit_1(tmp_path, subprocess_env) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = subprocess.run(
            [str(TRAJSTAB), "run", "q2", "--duration", "0.1", "--live", str(port), "--out",
             str(tmp_path / "run")], env=subprocess_env, capture_output=True, text=True,
            timeout=120)
    assert result.returncode == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert lines[-1].startswith(f"trajstab run: error: --live: cannot serve on "
                                f"127.0.0.1:{port}"), result.stderr
    assert "Traceback" not in result.stderr
