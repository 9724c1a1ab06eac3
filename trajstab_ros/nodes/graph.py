"""The four nodes in one process: build them for a scenario's parameters, run lockstep.

Used by the tests, the ``trajstab`` CLI and the benchmarks::

    graph = build_graph(context, scenario.parameters)
    run = run_lockstep(graph, executor)      # until the plant's duration
    run.data.position, run.steps_per_second

``spin_lockstep`` is the one lockstep loop (``trajstab run``, the bench and the tests use
it); ``run_lockstep`` is it with the graph's collector as the sink.

``parameters`` is {node_name: {flat parameter name: value}} (``core.scenarios``); a node
without an entry is not started (Q1 has no attitude controller).
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from trajstab_ros.contract import topics
from trajstab_ros.contract.topics import Topic
from trajstab_ros.core import schema
from trajstab_ros.nodes.attitude_controller import AttitudeControllerNode
from trajstab_ros.nodes.collector import CollectorNode, RunData
from trajstab_ros.nodes.plant import PlantNode
from trajstab_ros.nodes.trajectory_manager import TrajectoryManagerNode
from trajstab_ros.nodes.translational_controller import TranslationalControllerNode

NODE_CLASSES = {
    schema.PLANT: PlantNode,
    schema.TRAJECTORY_MANAGER: TrajectoryManagerNode,
    schema.TRANSLATIONAL_CONTROLLER: TranslationalControllerNode,
    schema.ATTITUDE_CONTROLLER: AttitudeControllerNode,
}


def to_ros_parameters(values: Mapping[str, Any]) -> list[Parameter]:
    """Flat {name: value} -> rclpy Parameters (tuples become lists)."""
    return [Parameter(name, value=list(value) if isinstance(value, tuple) else value)
            for name, value in values.items()]


@dataclass
class Graph:
    """The nodes of one in-process graph (``attitude_controller`` None without one)."""

    plant: PlantNode
    trajectory_manager: TrajectoryManagerNode
    translational_controller: TranslationalControllerNode
    attitude_controller: AttitudeControllerNode | None
    collector: CollectorNode | None

    @property
    def step_topics(self) -> list[Topic]:
        """The chain topics that carry an answer to every state in this graph."""
        chain = [topics.PLANT_POSE, topics.PLANT_TWIST, topics.PATH_ERROR, topics.FORCE]
        return chain + ([topics.TORQUE] if self.attitude_controller is not None else [])

    @property
    def nodes(self) -> list[Node]:
        return [node for node in (self.collector, self.attitude_controller,
                                  self.translational_controller, self.trajectory_manager,
                                  self.plant) if node is not None]

    def destroy(self) -> None:
        for node in self.nodes:
            node.destroy_node()


def build_graph(context: Context, parameters: Mapping[str, Mapping[str, Any]],
                namespace: str = "", collect: bool = True) -> Graph:
    """Create the nodes with the given parameters on ``context`` (raises ConfigError).

    The plant's ``wait_for_subscribers`` is raised to the number of plant/pose listeners
    of this graph (trajectory manager, attitude controller, collector), so t_0 goes out
    only when every one of them is matched and none misses a state."""
    created: list[Node] = []

    def make(kind: str, overrides: Mapping[str, Any]) -> Node:
        node = NODE_CLASSES[kind](context=context, namespace=namespace,
                                  parameter_overrides=to_ros_parameters(overrides))
        created.append(node)
        return node

    try:
        collector = (CollectorNode(context=context, namespace=namespace)
                     if collect else None)
        if collector is not None:
            created.append(collector)
        attitude = (make(schema.ATTITUDE_CONTROLLER, parameters[schema.ATTITUDE_CONTROLLER])
                    if schema.ATTITUDE_CONTROLLER in parameters else None)
        translational = make(schema.TRANSLATIONAL_CONTROLLER,
                             parameters[schema.TRANSLATIONAL_CONTROLLER])
        trajectory = make(schema.TRAJECTORY_MANAGER, parameters[schema.TRAJECTORY_MANAGER])
        plant_parameters = dict(parameters[schema.PLANT])
        listeners = 1 + (attitude is not None) + (collector is not None)
        plant_parameters["wait_for_subscribers"] = max(
            listeners, int(plant_parameters.get("wait_for_subscribers", 1)))
        plant = make(schema.PLANT, plant_parameters)
    except BaseException:
        for node in created:
            node.destroy_node()
        raise
    return Graph(plant, trajectory, translational, attitude, collector)


class LockstepStalled(RuntimeError):
    """The lockstep graph did not start, or stopped stepping, within the stall timeout."""


class Sink(Protocol):
    """What the loop waits for after the plant's last state: messages received per topic."""

    def count(self, topic: Topic) -> int: ...


@dataclass
class LockstepRun:
    """One spin of a lockstep graph: the plant's ``steps`` at its end, ``stepping_time``
    (wall s from t_0 out, at step ``first_step``, to the plant's end), ``wall_time`` from
    the first spin (start-up included),
    ``stopped`` if ``should_stop`` ended it early, ``failure`` if the plant did (it
    diverged), ``missing`` the messages a sink still lacked when the drain gave up."""

    steps: int
    wall_time: float
    stepping_time: float
    first_step: int = 0
    stopped: bool = False
    failure: str | None = None
    missing: dict[str, int] = field(default_factory=dict)
    data: RunData | None = None  # the collector's data (``run_lockstep``)

    @property
    def steps_per_second(self) -> float:
        stepped = self.steps - self.first_step
        return stepped / self.stepping_time if self.stepping_time > 0 else float("nan")


def spin_lockstep(plant, executor, sinks: Sequence[Sink] = (),
                  chain: Sequence[Topic] = (), *, stall_timeout: float = 60.0,
                  should_stop: Callable[[], bool] | None = None,
                  on_tick: Callable[[], None] | None = None,
                  on_start: Callable[[], None] | None = None,
                  tick_period: float = 0.25, drain_timeout: float = 10.0) -> LockstepRun:
    """Spin ``executor`` (which holds the graph's nodes) until the plant finished, then
    until every sink holds the answers to its last state on every ``chain`` topic.

    The one lockstep loop of the package (``trajstab run``, the bench, the tests). ``plant``
    offers ``started``, ``done`` (a Future), ``step_count`` and optionally ``failure``.
    ``on_start`` runs once t_0 is out; ``on_tick`` and ``should_stop`` every
    ``tick_period`` wall s while it steps (from a steady timer: a busy lockstep graph keeps
    the executor's queue full, so spin_until_future_complete would not return at its
    timeout). Raises LockstepStalled when the graph does not start, or makes no step, for
    ``stall_timeout`` wall s.
    """
    begin = time.monotonic()
    stopped = False
    while not plant.started:
        if should_stop is not None and should_stop():
            return LockstepRun(0, time.monotonic() - begin, 0.0, stopped=True)
        if time.monotonic() - begin > stall_timeout:
            raise LockstepStalled(f"the graph did not start within {stall_timeout:g} s wall "
                                  f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}; "
                                  "is another graph on this domain?)")
        executor.spin_once(timeout_sec=0.01)
    if on_start is not None:
        on_start()
    first = plant.step_count
    stepping_start = time.perf_counter()
    stop = Future()  # the plant finished, a stop was asked for, or the graph stalled
    plant.done.add_done_callback(lambda _: stop.done() or stop.set_result(None))
    watch = {"step": first, "since": time.monotonic()}

    def tick() -> None:
        if stop.done():
            return
        now = time.monotonic()
        if should_stop is not None and should_stop():
            stop.set_result("stop")
        elif plant.step_count != watch["step"]:
            watch["step"], watch["since"] = plant.step_count, now
        elif now - watch["since"] > stall_timeout:
            stop.set_result(LockstepStalled(
                f"the graph stalled at step {plant.step_count} (no step for "
                f"{stall_timeout:g} s wall)"))
        if on_tick is not None:
            on_tick()

    timer = plant.create_timer(tick_period, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
    try:
        while not stop.done():  # (rclpy 7.1's EventsExecutor busy-waits without a timeout)
            executor.spin_until_future_complete(stop, timeout_sec=3600.0)
    finally:
        plant.destroy_timer(timer)
    stepping_time = time.perf_counter() - stepping_start
    if isinstance(stop.result(), LockstepStalled):
        raise stop.result()
    stopped = stop.result() == "stop"
    steps = plant.step_count
    failure = getattr(plant, "failure", None)
    samples = plant.step_count + 1
    deadline = time.monotonic() + drain_timeout

    def missing() -> dict[str, int]:
        return {topic.name: samples - sink.count(topic) for sink in sinks for topic in chain
                if sink.count(topic) < samples}

    # A plant that stopped early (divergence) did not publish its last state: one more look
    # lets the sinks take what it did publish.
    while not stopped and failure is None and missing() and time.monotonic() < deadline:
        if should_stop is not None and should_stop():
            stopped = True
        executor.spin_once(timeout_sec=0.05)
    if failure is not None:
        executor.spin_once(timeout_sec=0.1)
    return LockstepRun(steps, time.monotonic() - begin, stepping_time, first, stopped, failure,
                       {} if stopped or failure else missing())


def run_lockstep(graph: Graph, executor, timeout: float = 600.0) -> LockstepRun:
    """``spin_lockstep`` of an in-process graph with its collector as the sink (the tests'
    way), the collected data in ``data``. ``timeout`` (wall s) is a safety net on a stall."""
    for node in graph.nodes:
        if node not in executor.get_nodes():
            executor.add_node(node)
    chain = graph.step_topics
    run = spin_lockstep(graph.plant, executor, [graph.collector] if graph.collector else (),
                        chain, stall_timeout=timeout)
    if graph.collector is not None:
        run.data = graph.collector.data()
    return run
