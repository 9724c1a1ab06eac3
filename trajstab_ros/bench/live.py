"""The live view's cost: the four real nodes in one process with the live view node and a
Foxglove viewer in another process that reads what comes: subscribed to the topics the
layout ``foxglove/trajstab.json`` shows (the ``live`` case: the Foxglove app with our
layout), or to every channel (``live_all``, the worst case). Without a viewer the per-step
topics are not even subscribed.

The viewer is ``python -m trajstab_ros.bench.live PORT [TOPIC ...]`` (no topic: every
channel): a WebSocket client of the Foxglove protocol (the ``websockets`` library) that
prints ``subscribed N`` once it asked for them, then counts the message frames until the
server closes, and prints ``received M``.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from trajstab_ros.bench.harness import BenchError, lockstep_rate, scenario_parameters, session

#: What a viewer offers: the SDK's protocol name, and the one it replaced.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 0x01  # binary opcode of a message frame (server to client)
EVENTS_EXECUTOR = "EventsExecutor"
SETTLE = 1.0  # s wall without spinning before t_0: discovery settles, in both cases
ALL: tuple[str, ...] = ()  # ``viewed=ALL``: the viewer subscribes to every channel


def bench_live(executor_name: str, steps: int, domain_id: int,
               on_start: Callable[[], None] | None = None, *, live: bool = True,
               viewed: Sequence[str] | None = None, rate: float | None = None,
               settle: float = SETTLE, ready_timeout: float = 60.0) -> float:
    """Steps/s of the in-process graph with the live view and one viewer subscribed to the
    topics ``viewed`` (resolved names; None: the layout's; ``ALL``: every channel);
    ``rate``: the live view's (None: its default). ``live=False``: the same run without
    them, the baseline: both start only after the graph (and the viewer) matched and
    ``settle`` s more without spinning, so neither pays for discovery while it steps."""
    from trajstab_ros.nodes.graph import build_graph

    with session(domain_id, executor_name) as ros:
        with _live_view(ros, live, viewed, rate, ready_timeout) as ready:
            graph = build_graph(ros.context, scenario_parameters(
                steps, wait_for_subscribers=2), collect=False)
            for node in graph.nodes:
                ros.add(node)
            # The graph's executor does not spin before that, so the plant (its start-up
            # check is a timer) publishes t_0 only then.
            deadline = time.monotonic() + ready_timeout
            while not ready(graph):
                if time.monotonic() > deadline:
                    raise BenchError("the live view did not subscribe to the viewed topics")
                time.sleep(0.05)
            time.sleep(settle)
            return lockstep_rate(ros.executor, graph.plant, steps, on_start)


@contextmanager
def _live_view(ros, live: bool, viewed: Sequence[str] | None, rate: float | None,
               ready_timeout: float) -> Iterator[Callable[[Any], bool]]:
    """The live view and its viewer process (nothing if not ``live``); yields ``ready(graph)``:
    every per-step topic viewed is subscribed by the live view and matched."""
    if not live:
        yield lambda graph: True
        return
    from trajstab_ros.app.layout import layout_topics
    from trajstab_ros.contract import topics
    from trajstab_ros.contract.topics import TOPICS
    from trajstab_ros.nodes.live_view import LiveViewNode, per_step

    node = LiveViewNode(context=ros.context, port=0, rate=rate)
    node.spin_in_background()  # as trajstab run --live: a thread of its own
    chosen = layout_topics() if viewed is None else list(viewed)
    viewer = subprocess.Popen([sys.executable, "-m", "trajstab_ros.bench.live",
                               str(node.port), *chosen], stdout=subprocess.PIPE, text=True)
    wanted = [topic for topic in TOPICS if per_step(topic) and (
        chosen == list(ALL) or topic.resolved() in chosen)]

    def ready(graph) -> bool:
        published = [node.resolve_topic_name(t.name) for t in (*graph.step_topics,
                                                                topics.CLOCK_TOPIC)
                     if t in wanted]
        if len(node.watched) < len(wanted):
            return False
        if any(node.count_publishers(name) < 1 for name in published):
            return False
        return all(s.get_publisher_count() >= node.count_publishers(s.topic_name)
                   for s in node.subscriptions if s.topic_name in node.watched)

    try:
        line = viewer.stdout.readline()  # "subscribed N", or "" if it failed
        if not line.startswith("subscribed"):
            raise BenchError(f"the live viewer did not subscribe: {line!r}")
        yield ready
    finally:
        node.destroy_node()  # the server closes: the viewer reads that and exits
        try:
            viewer.wait(timeout=30)
        except subprocess.TimeoutExpired:
            viewer.kill()
            viewer.wait()


def _view(port: int, names: Sequence[str]) -> int:
    """The viewer process: subscribe to ``names`` (empty: every channel), count message
    frames."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    received = 0
    with connect(f"ws://127.0.0.1:{port}", subprotocols=list(SUBPROTOCOLS),
                 proxy=None, max_size=None) as socket:
        while True:
            frame = socket.recv()
            if isinstance(frame, str) and json.loads(frame).get("op") == "advertise":
                channels = [channel for channel in json.loads(frame)["channels"]
                            if not names or channel["topic"] in names]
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


def compare_cost(rounds: int, steps: int, domain_id: int) -> dict[str, list[float]]:
    """Per round, interleaved: wall steps/s and process CPU µs per step (from t_0 out to
    the end; the viewer's CPU is its own process's) of the graph alone, with the live view
    and the layout's viewer, and with a viewer on every channel. CPU time per step is far
    less sensitive than wall time to the other jobs of a shared machine."""
    def measure(run) -> tuple[float, float]:
        mark: dict[str, float] = {}
        rate = run(on_start=lambda: mark.setdefault("cpu", time.process_time()))
        return rate, (time.process_time() - mark["cpu"]) / steps * 1e6

    cases = {"alone": lambda **kw: bench_live(EVENTS_EXECUTOR, steps, domain_id, live=False,
                                              **kw),
             "layout": lambda **kw: bench_live(EVENTS_EXECUTOR, steps, domain_id, **kw),
             "all": lambda **kw: bench_live(EVENTS_EXECUTOR, steps, domain_id, viewed=ALL,
                                            **kw)}
    result: dict[str, list[float]] = {}
    for index in range(rounds):
        for name, run in cases.items():
            rate, cpu = measure(run)
            result.setdefault(f"{name}_steps_per_s", []).append(rate)
            result.setdefault(f"{name}_cpu_us_per_step", []).append(cpu)
            print(f"[round {index + 1}/{rounds}] {name}: {rate:,.0f} steps/s, "
                  f"{cpu:.0f} µs CPU per step", file=sys.stderr, flush=True)
    return result


def _cost_main(arguments: Sequence[str]) -> int:
    """``python -m trajstab_ros.bench.live --cost [ROUNDS [STEPS [DOMAIN]]]``: the medians
    of ``compare_cost`` per round, as ratios to the graph alone."""
    import os
    import statistics

    from trajstab_ros.app.processes import keep_discovery_local

    keep_discovery_local()
    rounds = int(arguments[0]) if arguments else 8
    steps = int(arguments[1]) if len(arguments) > 1 else 4000
    domain = int(arguments[2]) if len(arguments) > 2 else int(
        os.environ.get("ROS_DOMAIN_ID", "201"))
    result = compare_cost(rounds, steps, domain)
    for viewer in ("layout", "all"):
        wall = [a / b for a, b in zip(result["alone_steps_per_s"],
                                      result[f"{viewer}_steps_per_s"], strict=True)]
        cpu = [b / a for a, b in zip(result["alone_cpu_us_per_step"],
                                     result[f"{viewer}_cpu_us_per_step"], strict=True)]
        print(f"viewer on {viewer} topics: wall slowdown median {statistics.median(wall):.3f} "
              f"({min(wall):.3f} .. {max(wall):.3f}), CPU per step median "
              f"{statistics.median(cpu):.3f} ({min(cpu):.3f} .. {max(cpu):.3f}); "
              f"CPU µs/step alone {statistics.median(result['alone_cpu_us_per_step']):.0f}, "
              f"with {statistics.median(result[f'{viewer}_cpu_us_per_step']):.0f}")
    print(f"load average {os.getloadavg()[0]:.1f}, {os.cpu_count()} CPUs, {rounds} rounds of "
          f"{steps} steps")
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["--cost"]:
        sys.exit(_cost_main(sys.argv[2:]))
    sys.exit(_view(int(sys.argv[1]), sys.argv[2:]))
