"""What every benchmark case stands on: an rclpy Context and executor on the case's ROS
domain (torn down whatever happens), the lockstep rate measured with the package's one
lockstep loop, the Q2 preset's parameters and parameter file, the check that a domain is
free."""
from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from trajstab_ros.app.processes import keep_discovery_local
from trajstab_ros.bench.metrics import EVENTS, SCENARIO

CROSS_TALK_HINT = ("; is another ROS graph on this domain? (set ROS_DOMAIN_ID or "
                   "--domain-id to a free one)")


class BenchError(RuntimeError):
    """A benchmark case could not run (the message says which and why)."""


class Session:
    """An initialised rclpy ``context`` and an ``executor`` on it, with the nodes added."""

    def __init__(self, context, executor) -> None:
        self.context = context
        self.executor = executor
        self.nodes: list[Any] = []

    def add(self, node):
        """Spin ``node`` with the executor; destroyed when the session ends."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node) -> None:
        """Stop spinning ``node`` and destroy it now."""
        self.nodes.remove(node)
        self.executor.remove_node(node)
        node.destroy_node()


def make_executor(name: str, context):
    """An EventsExecutor (``EVENTS``, what the node executables use) or a
    SingleThreadedExecutor on ``context``."""
    if name == EVENTS:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


@contextmanager
def session(domain_id: int, executor_name: str = EVENTS) -> Iterator[Session]:
    """A fresh Context on ``domain_id`` (discovery on this host) and an executor; when the
    block ends the nodes are removed and destroyed, the executor and Context shut down."""
    import rclpy

    keep_discovery_local()  # before rclpy (Fast DDS) initialises
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    ros = None
    try:
        ros = Session(context, make_executor(executor_name, context))
        yield ros
    finally:
        if ros is not None:
            for node in ros.nodes:
                try:
                    ros.executor.remove_node(node)
                except Exception:  # noqa: BLE001 - teardown goes on
                    pass
            ros.executor.shutdown()
            for node in ros.nodes:
                node.destroy_node()
        context.try_shutdown()


def stall_timeout(steps: int) -> float:
    """Safety net (wall s) for a lockstep run: generous, never a measurement."""
    return 60.0 + steps / 20.0


def lockstep_rate(executor, plant, steps: int, on_start: Callable[[], None] | None = None
                  ) -> float:
    """Steps/s of a lockstep run from t_0 out to the plant's end (start-up excluded), with
    the package's one lockstep loop. A real plant that steps on a command timeout makes no
    lockstep measurement: BenchError."""
    from trajstab_ros.nodes.graph import LockstepStalled, spin_lockstep

    try:
        run = spin_lockstep(plant, executor, stall_timeout=stall_timeout(steps),
                            on_start=on_start)
    except LockstepStalled as error:
        raise BenchError(f"{error}{CROSS_TALK_HINT}") from None
    stats = getattr(plant, "stats", None)  # the floor plant has no timeouts
    if stats is not None and stats.timeouts:
        raise BenchError(f"{stats.timeouts} command timeouts in the in-process lockstep "
                         f"run{CROSS_TALK_HINT}")
    return run.steps_per_second


def check_domain_free(domain_id: int, settle: float = 1.0) -> None:
    """BenchError if nodes other than ours are on ``domain_id`` (their topics would mix
    with the benchmark's), after ``settle`` s of discovery."""
    from rclpy.node import Node
    from rclpy.task import Future

    with session(domain_id) as ros:
        probe = ros.add(Node("trajstab_bench_probe", context=ros.context))
        ros.executor.spin_until_future_complete(Future(), timeout_sec=settle)
        others = sorted(f"{namespace.rstrip('/')}/{name}" for name, namespace in
                        probe.get_node_names_and_namespaces()
                        if name != "trajstab_bench_probe")
    if others:
        raise BenchError(f"ROS domain {domain_id} is in use by {', '.join(others[:5])}"
                         f"{' ...' if len(others) > 5 else ''}: set ROS_DOMAIN_ID or "
                         f"--domain-id to a free domain (the benchmark uses it and the "
                         f"next two)")


def params_file(directory: Path) -> Path:
    """config/q2.yaml of this checkout (or of an installed share dir); else the preset
    written to ``directory`` (the committed file is generated from the same preset)."""
    from trajstab_ros.core import scenarios

    checkout = Path(__file__).resolve().parents[2]  # trajstab_ros/bench/harness.py
    for candidate in (checkout / "config" / f"{SCENARIO}.yaml",
                      Path(sys.prefix) / "share" / "trajstab_ros" / "config"
                      / f"{SCENARIO}.yaml"):
        if candidate.is_file():
            return candidate
    return scenarios.write_params_file(scenarios.get_scenario(SCENARIO), directory)


def scenario_parameters(steps: int, **plant_overrides: Any) -> dict[str, dict[str, Any]]:
    """The Q2 preset's parameters with the plant running ``steps`` steps."""
    from trajstab_ros.bench.node_work import preset_parameters

    return preset_parameters(steps, SCENARIO, **plant_overrides)
