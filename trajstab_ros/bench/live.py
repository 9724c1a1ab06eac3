"""The live view's cost: the four real nodes in one process with the live view node and a
Foxglove viewer in another process that subscribes to every channel and reads what comes
(the worst case: a viewer of the layout watches fewer topics; without a viewer the per-step
topics are not even subscribed).

The viewer is ``python -m trajstab_ros.bench.live PORT``: a WebSocket client of the
Foxglove protocol (the ``websockets`` library) that prints ``subscribed N`` once it asked
for every channel, then counts the message frames until the server closes, and prints
``received M``.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time

from trajstab_ros.bench.harness import BenchError, lockstep_rate, scenario_parameters, session

#: What a viewer offers: the SDK's protocol name, and the one it replaced.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 0x01  # binary opcode of a message frame (server to client)


def bench_live(executor_name: str, steps: int, domain_id: int,
               ready_timeout: float = 60.0) -> float:
    """Steps/s of the in-process graph with the live view and one viewer on every channel."""
    from trajstab_ros.contract import topics
    from trajstab_ros.contract.topics import TOPICS
    from trajstab_ros.nodes.graph import build_graph
    from trajstab_ros.nodes.live_view import LiveViewNode, per_step

    with session(domain_id, executor_name) as ros:
        live = LiveViewNode(context=ros.context, port=0)
        live.spin_in_background()  # as trajstab run --live: its own thread and executor
        viewer = subprocess.Popen([sys.executable, "-m", "trajstab_ros.bench.live",
                                   str(live.port)], stdout=subprocess.PIPE, text=True)
        try:
            line = viewer.stdout.readline()  # "subscribed N", or "" if it failed
            if not line.startswith("subscribed"):
                raise BenchError(f"the live viewer did not subscribe: {line!r}")
            graph = build_graph(ros.context, scenario_parameters(
                steps, wait_for_subscribers=2), collect=False)
            for node in graph.nodes:
                ros.add(node)
            wanted = [topic for topic in TOPICS if per_step(topic)]
            published = [live.resolve_topic_name(t.name) for t in (*graph.step_topics,
                                                                    topics.CLOCK_TOPIC)]

            def ready() -> bool:  # every per-step topic subscribed and matched
                if len(live.watched) < len(wanted):
                    return False
                if any(live.count_publishers(name) < 1 for name in published):
                    return False
                return all(s.get_publisher_count() >= live.count_publishers(s.topic_name)
                           for s in live.subscriptions if s.topic_name in live.watched)

            deadline = time.monotonic() + ready_timeout
            while not ready():
                if time.monotonic() > deadline:
                    raise BenchError(f"the live view watches only {live.watched}")
                ros.executor.spin_once(timeout_sec=0.05)
            return lockstep_rate(ros.executor, graph.plant, steps)
        finally:
            live.destroy_node()  # the server closes: the viewer reads that and exits
            try:
                viewer.wait(timeout=30)
            except subprocess.TimeoutExpired:
                viewer.kill()
                viewer.wait()


def _view(port: int) -> int:
    """The viewer process: subscribe to every channel, count message frames."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    received = 0
    with connect(f"ws://127.0.0.1:{port}", subprotocols=list(SUBPROTOCOLS),
                 proxy=None, max_size=None) as socket:
        while True:
            frame = socket.recv()
            if isinstance(frame, str) and json.loads(frame).get("op") == "advertise":
                channels = json.loads(frame)["channels"]
                socket.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": index, "channelId": channel["id"]}
                    for index, channel in enumerate(channels)]}))
                print(f"subscribed {len(channels)}", flush=True)
                break
        try:
            while True:
                frame = socket.recv()
                if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                    received += 1
        except ConnectionClosed:
            pass
    print(f"received {received}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_view(int(sys.argv[1])))
