"""The cases that run in this process: the monolithic loop, the floor graph, the four real
nodes (with or without a recorder) and bag writing. Each returns its figure."""
from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from trajstab_ros.bench.harness import lockstep_rate, scenario_parameters, session


def bench_monolithic(duration: float) -> tuple[float, float]:
    """Steps/s of core.reference.run_discrete on the Q2 preset: in wall time, and in the
    thread's CPU time (what ``bench.baseline`` recorded; steadier on a shared machine, and
    blind to the DDS threads that earlier cases leave running in this process)."""
    from trajstab_ros.core.config import loop_config_from_parameters
    from trajstab_ros.core.reference import run_discrete

    steps = int(round(duration / 0.001))
    loop = loop_config_from_parameters(scenario_parameters(steps))
    start, start_cpu = time.perf_counter(), time.thread_time()
    run = run_discrete(loop, duration)
    wall, cpu = time.perf_counter() - start, time.thread_time() - start_cpu
    return (len(run) - 1) / wall, (len(run) - 1) / cpu


def bench_floor(executor_name: str, steps: int, domain_id: int, raw: bool = False) -> float:
    """Steps/s of the floor graph in one process (``raw``: serialized messages only)."""
    from trajstab_ros.bench.floor import floor_nodes
    from trajstab_ros.core.plant import dt_ns

    with session(domain_id, executor_name) as ros:
        plant, nodes = floor_nodes(ros.context, steps, dt_ns(0.001), raw)
        for node in nodes:
            ros.add(node)
        return lockstep_rate(ros.executor, plant, steps)


def bench_inprocess(executor_name: str, steps: int, domain_id: int,
                    bag_directory: Path | None = None,
                    on_start: Callable[[], None] | None = None, tap: bool = True) -> float:
    """Steps/s of the four real nodes in one process; with ``bag_directory`` a Recorder on
    every contract topic records into it (and is matched before t_0 goes out), the per-step
    topics tapped from the graph's publishers as ``trajstab run`` does (``tap``; else all
    through its DDS subscriptions, as a recorder in another process)."""
    from trajstab_ros.nodes.graph import build_graph

    with session(domain_id, executor_name) as ros:
        # pose listeners: trajectory manager, attitude controller (+ the recorder's
        # subscription when it is not tapped)
        listeners = 3 if bag_directory is not None and not tap else 2
        parameters = scenario_parameters(steps, wait_for_subscribers=listeners)
        recorder = None
        if bag_directory is not None:
            from trajstab_ros.nodes.recorder import Recorder

            recorder = ros.add(Recorder(bag_directory, context=ros.context))
        graph = build_graph(ros.context, parameters, collect=False)
        if recorder is not None and tap:
            recorder.tap(graph.nodes)
        for node in graph.nodes:
            ros.add(node)
        return lockstep_rate(ros.executor, graph.plant, steps, on_start)


def bench_bag_write(messages: int, work_dir: Path) -> float:
    """Messages/s of BagWriter.write for the chain's serialized messages, round-robin over
    the topics a lockstep step produces (close() included: the bag is complete)."""
    from trajstab_ros.bag import BagWriter
    from trajstab_ros.contract import codec, topics

    # What one lockstep step publishes, in the order the graph publishes it.
    step = (topics.PLANT_POSE, topics.PLANT_TWIST, topics.CLOCK_TOPIC,
            topics.VELOCITY_SETPOINT, topics.ACCEL_SETPOINT, topics.PATH_ERROR,
            topics.FORCE, topics.TORQUE)
    payloads = [(topic.resolved(), codec.encode_clock(0) if topic.type == codec.CLOCK_TYPE
                 else codec.encode(topic, 0, "", (0.0,) * codec.doubles_of(topic)))
                for topic in step]
    path = Path(tempfile.mkdtemp(prefix="bag_", dir=work_dir)) / "bag"
    try:
        start = time.perf_counter()
        with BagWriter(path) as writer:
            for topic in step:
                writer.add_topic(topic.resolved(), topic.type)
            count = len(payloads)
            for i in range(messages):
                name, data = payloads[i % count]
                writer.write(name, data, i * 125_000)  # 8 messages per 1 ms step
        return messages / (time.perf_counter() - start)
    finally:
        shutil.rmtree(path.parent, ignore_errors=True)
