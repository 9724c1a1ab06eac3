"""The cases with node processes (``app.processes``): the four console scripts in lockstep,
and the plant in realtime mode against the three controller processes."""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from trajstab_ros.app.processes import NodeProcesses
from trajstab_ros.bench.harness import (
    CROSS_TALK_HINT,
    BenchError,
    params_file,
    scenario_parameters,
    session,
    stall_timeout,
)
from trajstab_ros.bench.metrics import REALTIME_RATE

CONTROLLERS = ("attitude_controller", "translational_controller", "trajectory_manager")
PLANT = "plant"


def _check_running(processes: NodeProcesses) -> None:
    """BenchError (with the log's tail) if a node exited early; a plant may end with 0."""
    for process in processes.exited():
        code = process.popen.returncode
        if process.name != PLANT or code != 0:
            raise BenchError(f"{process.name} exited with code {code}:\n{process.log_tail()}")


def _spin_until(ready: Callable[[], bool], ros, processes: NodeProcesses, deadline: float,
                late: Callable[[], str]) -> None:
    """Spin until ``ready()``, the node processes checked on every turn; BenchError with
    ``late()`` past ``deadline`` (monotonic s)."""
    while not ready():
        _check_running(processes)
        if time.monotonic() > deadline:
            raise BenchError(late())
        ros.executor.spin_once(timeout_sec=0.05)


def bench_multiprocess(steps: int, domain_id: int, work_dir: Path) -> float:
    """Steps/s of the four node processes in lockstep, from the plant/pose stamps received
    here: (k_last - k_first) / (wall time between their arrivals)."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.node import Node

    from trajstab_ros.contract import codec, ports, topics

    params = params_file(work_dir)
    arrivals: list[tuple[float, bytes]] = []  # [(first), (latest)]
    faults: list[str] = []  # non-OK diagnostics: a run with held commands is no lockstep run

    def on_pose(data: bytes) -> None:
        entry = (time.perf_counter(), data)
        if arrivals:
            arrivals[1:] = [entry]
        else:
            arrivals.append(entry)

    def on_diagnostics(msg) -> None:
        faults.extend(f"{status.name}: {status.message}" for status in msg.status
                      if status.level not in (DiagnosticStatus.OK, DiagnosticStatus.WARN))

    with session(domain_id) as ros:
        processes = NodeProcesses(work_dir, domain_id)
        try:
            listener = ros.add(Node("bench_listener", context=ros.context))
            ports.subscription(listener, topics.PLANT_POSE, on_pose)  # raw: bytes
            ports.subscription(listener, topics.DIAGNOSTICS_TOPIC, on_diagnostics)
            for name in CONTROLLERS:
                processes.start(name, ["--ros-args", "--params-file", str(params)])
            deadline = time.monotonic() + stall_timeout(steps)
            _spin_until(lambda: ports.count_publishers(listener, topics.TORQUE) >= 1
                        and ports.count_publishers(listener, topics.FORCE) >= 1,
                        ros, processes, deadline,
                        lambda: "the controller processes did not come up")
            plant = processes.start(PLANT, [
                "--ros-args", "--params-file", str(params),
                "-p", f"duration:={steps * 0.001:.6f}",
                # pose listeners: trajectory manager, attitude controller and this one
                "-p", "wait_for_subscribers:=3"])
            _spin_until(lambda: not plant.running(), ros, processes, deadline,
                        lambda: f"the multi-process run did not finish in time"
                                f"{CROSS_TALK_HINT}:\n{plant.log_tail()}")
            _check_running(processes)
            if len(arrivals) < 2:
                raise BenchError("no plant/pose received from the plant process:\n"
                                 + plant.log_tail())
            (t_first, first), (t_last, last) = arrivals[0], arrivals[-1]
            k_first, k_last = (_step_of(codec.decode_stamp(data)) for data in (first, last))
            ros.executor.spin_once(timeout_sec=0.05)  # the last diagnostics, if any
            if faults:
                raise BenchError("the multi-process run reported faults: "
                                 + "; ".join(faults[:3]) + CROSS_TALK_HINT)
            return (k_last - k_first) / (t_last - t_first)
        finally:
            processes.stop()


def bench_floor_multiprocess(steps: int, domain_id: int, work_dir: Path) -> float:
    """Steps/s of the bare multi-process floor: the floor plant (raw CDR, nothing computed)
    in this process and the three floor controllers in processes of their own, the message
    pattern of the four-process lockstep run with no computation: what the process hops
    alone cost."""
    import sys

    from trajstab_ros.bench.floor import CONTROLLERS as FLOOR_CONTROLLERS
    from trajstab_ros.bench.floor import FloorPlant, _Wire
    from trajstab_ros.bench.harness import lockstep_rate
    from trajstab_ros.core.plant import dt_ns

    with session(domain_id) as ros:
        processes = NodeProcesses(work_dir, domain_id)
        try:
            for name in FLOOR_CONTROLLERS:
                processes.start(name, [name, "--raw"],
                                command=[sys.executable, "-m", "trajstab_ros.bench.floor"])
            plant = ros.add(FloorPlant(ros.context, _Wire(True), steps, dt_ns(0.001)))
            return lockstep_rate(ros.executor, plant, steps)
        finally:
            processes.stop()


def _step_of(stamp_ns: int) -> int:
    """k of a state stamped t_k = k · 1 ms."""
    return round(stamp_ns / 1e6)


@dataclass
class RealtimeResult:
    """Over the window: command latency (ms) median and 99th percentile, share of ticks
    stepped with a stale force, ticks."""

    latency_median_ms: float
    latency_p99_ms: float
    missed_ratio: float
    ticks: int


def bench_realtime(warmup: float, window: float, domain_id: int,
                   work_dir: Path) -> RealtimeResult:
    """The plant (here, EventsExecutor as its executable uses) in realtime mode at 500 Hz,
    dt = 2 ms, with the three controllers as processes. Measured over ``window`` wall s
    after ``warmup`` s of running with every controller matched."""
    import numpy as np
    from rclpy.node import Node
    from rclpy.task import Future

    from trajstab_ros.core.schema import PLANT as PLANT_NODE
    from trajstab_ros.nodes.graph import to_ros_parameters
    from trajstab_ros.nodes.plant import PlantNode

    params = params_file(work_dir)
    with session(domain_id) as ros:
        processes = NodeProcesses(work_dir, domain_id)
        try:
            for name in CONTROLLERS:
                processes.start(name, ["--ros-args", "--params-file", str(params)])
            plant_parameters = scenario_parameters(0, mode="realtime", rate=REALTIME_RATE,
                                                   dt=1.0 / REALTIME_RATE)[PLANT_NODE]
            plant_parameters["duration"] = 0.0  # until stopped
            # Wait with a probe node until every controller is on the graph, so the plant's
            # timer does not tick into a half-built graph.
            probe = ros.add(Node("bench_probe", context=ros.context))
            _spin_until(lambda: _controllers_matched(probe), ros, processes,
                        time.monotonic() + 120.0,
                        lambda: "the controller processes did not come up")
            ros.remove(probe)
            plant = ros.add(PlantNode(context=ros.context,
                                      parameter_overrides=to_ros_parameters(plant_parameters)))
            ros.executor.spin_until_future_complete(Future(), timeout_sec=warmup)
            # per tick, not per step: a tick held back by a lagging reader takes no step
            ticks0, missed0 = plant.stats.ticks, plant.stats.missed
            count0 = plant.stats.latency_count
            ros.executor.spin_until_future_complete(Future(), timeout_sec=window)
            _check_running(processes)
            ticks = plant.stats.ticks - ticks0
            missed = plant.stats.missed - missed0
            fresh = plant.stats.latency_count - count0
            latencies = list(plant.stats.latencies)[-fresh:] if fresh else []
            if ticks <= 0 or not latencies:
                raise BenchError(f"realtime run: {ticks} ticks, {len(latencies)} commands "
                                 "received in the window")
            median, p99 = np.percentile(np.asarray(latencies), [50.0, 99.0]) * 1e3
            return RealtimeResult(float(median), float(p99), missed / ticks, ticks)
        finally:
            processes.stop()


def _controllers_matched(probe) -> bool:
    """Every controller's endpoints are on the graph (as the plant would see them)."""
    from trajstab_ros.contract.ports import count_publishers, count_subscribers
    from trajstab_ros.contract.topics import ACCEL_SETPOINT, FORCE, PLANT_POSE, PLANT_TWIST, TORQUE

    return (count_publishers(probe, FORCE) >= 1
            and count_publishers(probe, TORQUE) >= 1
            and count_subscribers(probe, PLANT_POSE) >= 2
            and count_subscribers(probe, PLANT_TWIST) >= 3
            and count_publishers(probe, ACCEL_SETPOINT) >= 1)
