"""The four nodes in one process: build them for a scenario's parameters, run lockstep.

Used by the tests, the ``trajstab`` CLI and the benchmarks::

    graph = build_graph(context, scenario.parameters)
    result = run_lockstep(graph, executor)      # until the plant's duration
    result.data.position, result.steps_per_second

``parameters`` is {node_name: {flat parameter name: value}} (``core.scenarios``); a node
without an entry is not started (Q1 has no attitude controller).
"""
from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from trajstab_ros.core import parameters as schema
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
    def nodes(self) -> list[Node]:
        return [node for node in (self.collector, self.attitude_controller,
                                  self.translational_controller, self.trajectory_manager,
                                  self.plant) if node is not None]

    def destroy(self) -> None:
        for node in self.nodes:
            node.destroy_node()


@dataclass
class RunResult:
    """Collected data (None without a collector), steps done and wall time (s);
    ``failure`` says why the plant ended the run early (it diverged), else None."""

    data: RunData | None
    steps: int
    wall_time: float
    failure: str | None = None

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.wall_time if self.wall_time > 0 else float("nan")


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


def run_lockstep(graph: Graph, executor, timeout: float = 600.0) -> RunResult:
    """Spin ``executor`` (the graph's nodes are added to it) until the plant finishes, then
    until the collector holds the answers to the last state. ``timeout`` (wall s) is a
    safety net: TimeoutError if the run did not finish in time. A run the plant ended early
    (divergence) returns normally with ``failure`` set and the data up to its last state."""
    for node in graph.nodes:
        if node not in executor.get_nodes():
            executor.add_node(node)
    start = time.monotonic()
    deadline = start + timeout
    # In slices, so a signal (Ctrl-C) that shuts the context down ends the wait.
    while (not graph.plant.done.done() and graph.plant.context.ok()
           and time.monotonic() < deadline):
        executor.spin_until_future_complete(graph.plant.done, timeout_sec=0.1)
    wall = time.monotonic() - start
    if not graph.plant.finished:
        raise TimeoutError(f"lockstep run did not finish within {timeout:g} s wall "
                           f"(at step {graph.plant.step_count})")
    collector = graph.collector
    failure = graph.plant.failure
    if collector is None:
        return RunResult(None, graph.plant.stats.steps, wall, failure)
    samples = graph.plant.step_count + 1
    topics = ["pose", "twist", "error", "force"]
    if graph.attitude_controller is not None:
        topics.append("torque")
    deadline = time.monotonic() + 10.0
    while (any(collector.count(topic) < samples for topic in topics)
           and time.monotonic() < deadline):
        executor.spin_once(timeout_sec=0.05)
    return RunResult(collector.data(), graph.plant.stats.steps, wall, failure)
