"""The two engines of ``trajstab run``; both write the same bag topics.

- ``run_ros``: the four nodes and the recorder in one process, lockstep
  (``nodes.graph.spin_lockstep``), on an rclpy Context and ROS domain of their own; with
  ``live=PORT`` also the live view (``nodes.live_view``: the Foxglove WebSocket server).
- ``run_reference``: ``core.reference.run_discrete`` (no middleware), its samples then
  written as the graph's topics (``app.runbag.write_run_bag``).

Both write the run record (``app.provenance``, ``contract.run_record``) they are given
into the bag, the ros engine with the parameters as its live nodes hold them.

SIGINT and SIGTERM (``signals_as_interrupts``) stop either engine with KeyboardInterrupt
(``Terminated`` for SIGTERM); the bag is then finalised up to there.
"""
from __future__ import annotations

import signal
import time
from collections.abc import Callable, Iterator, MutableMapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from trajstab_ros.app.errors import EXIT_INTERRUPTED, EXIT_TERMINATED, EXIT_USAGE, CliError
from trajstab_ros.app.overrides import RunSetup
from trajstab_ros.app.processes import DomainError, DomainRange, keep_discovery_local, pick_domain
from trajstab_ros.app.progress import RunProgress

#: Where ``run_ros`` takes its ROS domain when $ROS_DOMAIN_ID is not set.
RUN_DOMAINS = DomainRange(60, 40)

T = TypeVar("T")


@dataclass
class EngineResult:
    """Wall time (s) of the closed loop itself, why it stopped early (None: it ran the
    whole duration), how many force/torque commands the plant's gates rejected (each
    replaced by its ``invalid_command`` policy) and the plant's reason for the first one
    (with its time; None when the engine does not keep it)."""

    wall: float
    failure: str | None = None
    rejected: int = 0
    first_rejection: str | None = None

    def rejection(self, policy: str) -> str | None:
        """One line saying that the plant did not integrate what the controllers
        commanded (None: it rejected nothing)."""
        if self.rejected == 0:
            return None
        first = f" (first at {self.first_rejection})" if self.first_rejection else ""
        replacement = "the last valid one" if policy == "hold" else "zero"
        return (f"the plant rejected {self.rejected} commands{first} and integrated "
                f"{replacement} instead (invalid_command {policy})")


#: (set-up, bag directory, run record (the engine may complete it), progress, verbose).
Engine = Callable[[RunSetup, Path, MutableMapping[str, Any], RunProgress, bool], EngineResult]


# ---------------------------------------------------------------- signals

class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that the same clean-up (bag finalised) runs."""


def interruption(interrupt: KeyboardInterrupt, detail: str) -> CliError:
    """The command's error for a Ctrl-C (exit 130, "interrupted") or a SIGTERM (143,
    "terminated") that stopped it: the word, then ``detail`` (what was kept)."""
    if isinstance(interrupt, Terminated):
        return CliError(f"terminated{detail}", EXIT_TERMINATED)
    return CliError(f"interrupted{detail}", EXIT_INTERRUPTED)


class _SignalState:
    """While a ROS graph spins, SIGINT/SIGTERM are only noted: raising from a Python handler
    inside rclpy's C++ spin surfaces as pybind's "Unable to convert call argument"
    RuntimeError instead. The run's steady timer turns the note into the interrupt outside
    the executor."""

    defer = False
    requested: type[KeyboardInterrupt] | None = None


def _on_signal(signum, frame) -> None:
    interrupt = Terminated if signum == signal.SIGTERM else KeyboardInterrupt
    if _SignalState.defer:
        _SignalState.requested = _SignalState.requested or interrupt
        return
    raise interrupt


@contextmanager
def signals_as_interrupts() -> Iterator[None]:
    """SIGINT raises KeyboardInterrupt and SIGTERM Terminated inside the block (deferred to
    the next tick while a graph spins); the previous handlers come back after it. Set here,
    not left to Python's default: a process started with SIGINT ignored (a background job
    of a script) gets no KeyboardInterrupt handler from Python."""
    previous_sigterm = signal.signal(signal.SIGTERM, _on_signal)
    previous_sigint = signal.signal(signal.SIGINT, _on_signal)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous_sigterm)
        signal.signal(signal.SIGINT, previous_sigint)


# ---------------------------------------------------------------- engines

def target_quaternion(setup: RunSetup) -> np.ndarray | None:
    """The attitude controller's default target (x, y, z, w, body→world), or None."""
    from trajstab_ros.core.attitude import rotvec_to_quat

    if setup.loop.attitude is None:
        return None
    return np.asarray(rotvec_to_quat(np.asarray(setup.loop.attitude.target_rotvec)),
                      dtype=float)


def _bag_errors_as_cli_errors(action: Callable[[], T]) -> T:
    from trajstab_ros.bag import BagError

    try:
        return action()
    except BagError as error:
        raise CliError(str(error)) from None


def run_reference(setup: RunSetup, bag: Path, record: MutableMapping[str, Any],
                  progress: RunProgress, verbose: bool = False) -> EngineResult:
    """core.reference.run_discrete, then its samples as bag topics (the samples before a
    divergence if it diverged). The wall time excludes writing the bag."""
    from trajstab_ros.app.runbag import write_run_bag
    from trajstab_ros.contract import run_record
    from trajstab_ros.core.reference import LoopDiverged, run_discrete

    progress.update(0.0, None, force=True)
    start = time.monotonic()
    failure = None
    try:
        run = run_discrete(setup.loop)
    except LoopDiverged as diverged:
        run, failure = diverged.run, str(diverged)
    wall = time.monotonic() - start
    if len(run) == 0:
        raise CliError(failure or "the loop produced no samples")
    rejected, first_rejection = _rejections(run, setup.loop.plant)
    progress.update(float(run.t[-1]), float(np.hypot(run.phi1[-1], run.phi2[-1])),
                    force=True)
    record["graph"] = "none"
    _bag_errors_as_cli_errors(lambda: write_run_bag(
        bag, run, setup.loop, run_record.to_custom_data(record), target_quaternion(setup),
        {run_record.RUN_INFO_KEY: run_record.to_mcap_metadata(record)}))
    return EngineResult(wall, failure, rejected, first_rejection)


def _rejections(run, plant) -> tuple[int, str | None]:
    """(commands the gates of ``run_discrete`` rejected, the first one's reason with its
    time): the samples it marked rejected, each command re-checked with the plant's own
    ``validation.command_problem``."""
    from trajstab_ros.core.validation import FORCE, TORQUE, command_problem

    count, first = 0, None
    for k in np.flatnonzero(run.command_rejected):
        for kind, values, limit in ((FORCE, run.force[k], plant.max_force),
                                    (TORQUE, run.torque[k], plant.max_torque)):
            problem = command_problem(kind, values, limit)
            if problem is not None:
                count += 1
                first = first or f"t = {float(run.t[k]):g} s: {problem}"
    return count, first


def run_ros(setup: RunSetup, bag: Path, record: MutableMapping[str, Any],
            progress: RunProgress, verbose: bool = False, live: int | None = None
            ) -> EngineResult:
    """The four nodes and the recorder in one process, lockstep, on a Context of their own.
    The wall time runs from the first spin to the last answer recorded. The record's
    parameters are replaced by those the nodes hold once they are built. ``live``: serve the
    topics on this port over the Foxglove WebSocket protocol (0 = any free port)."""
    keep_discovery_local()  # before rclpy initialises
    try:
        domain = pick_domain(RUN_DOMAINS)
    except DomainError as error:
        raise CliError(str(error), EXIT_USAGE) from None
    import rclpy
    from rclpy.experimental import EventsExecutor

    from trajstab_ros.bag import BagError
    from trajstab_ros.core import schema
    from trajstab_ros.core.config import ConfigError
    from trajstab_ros.nodes.graph import build_graph
    from trajstab_ros.nodes.recorder import Recorder
    from trajstab_ros.nodes.run_info import node_parameters
    from trajstab_ros.nodes.run_monitor import RunMonitorNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    if not verbose:  # node start-up chatter would break the progress line
        for name in ("recorder", "trajstab_run", "live_view", *schema.NODE_NAMES):
            rclpy.logging.set_logger_level(name, rclpy.logging.LoggingSeverity.WARN)
    nodes: list = []
    executor = None
    recorder = None
    live_view = None
    try:
        recorder = _bag_errors_as_cli_errors(
            lambda: Recorder(bag, context=context, use_sim_time=True))
        nodes.append(recorder)
        monitor = RunMonitorNode(target_quaternion(setup), context=context,
                                 frame_id=setup.loop.plant.frame_id)
        nodes.append(monitor)
        if live is not None:  # its own thread and executor: never the lockstep thread's
            live_view = _live_view(context, live)
            live_view.spin_in_background()
        parameters = {node: dict(values) for node, values in setup.parameters.items()}
        # The plant starts when every plant/pose listener is matched: the graph's own (the
        # recorder taps the chain from the publishers, it does not subscribe to it).
        listeners = 1 + (schema.ATTITUDE_CONTROLLER in parameters)
        plant = parameters[schema.PLANT]
        plant["wait_for_subscribers"] = max(listeners,
                                            int(plant.get("wait_for_subscribers", 1)))
        try:
            graph = build_graph(context, parameters, collect=False)
        except (ConfigError, ValueError) as error:
            raise CliError(str(error), EXIT_USAGE) from None
        nodes.extend(graph.nodes)
        # The per-step topics go from the graph's publishers straight into the bag: no
        # second DDS reader per topic (the recorder's cost halves; tested to record the same).
        recorder.tap(graph.nodes)
        record["graph"] = "in_process"
        record["parameters"] = {node.get_name(): node_parameters(node) for node in graph.nodes
                                if node.get_name() in schema.NODE_NAMES}
        recorder.set_run_record(record)  # custom_data from the first flush, MCAP at close
        executor = EventsExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        result = _spin(graph, recorder, monitor, executor, progress)
        if recorder.error is not None:
            raise CliError(f"recording failed: {recorder.error}")
        recorder.close()
        return result
    finally:
        if live_view is not None:
            live_view.destroy_node()
        if recorder is not None:
            try:
                recorder.close()
            except BagError:
                pass
        if executor is not None:
            executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        context.try_shutdown()


def _live_view(context, port: int):
    """The live view node on ``port``, its address on stderr; CliError if it cannot start."""
    import sys

    try:
        from trajstab_ros.nodes.live_view import LiveViewNode
    except ImportError as error:
        raise CliError(f"--live needs foxglove-sdk (pip install 'trajstab_ros[live]'): "
                       f"{error}", EXIT_USAGE) from None
    try:
        node = LiveViewNode(context=context, port=port)
    except RuntimeError as error:  # the SDK's error when the port cannot be bound
        raise CliError(f"--live: {error}") from None
    print(f"live view: ws://{node.get_parameter('host').value}:{node.port} (Foxglove: Open "
          "connection, Foxglove WebSocket; layout foxglove/trajstab.json)", file=sys.stderr)
    return node


def _spin(graph, recorder, monitor, executor, progress: RunProgress,
          stall_timeout: float = 60.0) -> EngineResult:
    """``spin_lockstep`` until the plant finished and the recorder holds the answers to its
    last state, with the progress line and the deferred signals. The wall time (s) runs from
    the first spin (start-up handshake included)."""
    from rclpy.executors import ExternalShutdownException

    from trajstab_ros.core.plant import seconds
    from trajstab_ros.nodes.graph import LockstepStalled, spin_lockstep

    plant = graph.plant
    _SignalState.defer, _SignalState.requested = True, None
    try:
        run = spin_lockstep(
            plant, executor, [recorder], graph.step_topics, stall_timeout=stall_timeout,
            should_stop=lambda: _SignalState.requested is not None,
            on_tick=lambda: progress.update(seconds(plant.stamp_ns), monitor.path_error),
            tick_period=min(progress.period, 0.25))
    except LockstepStalled as error:
        raise CliError(str(error)) from None
    except ExternalShutdownException:  # someone shut the context down
        raise (_SignalState.requested or KeyboardInterrupt) from None
    finally:
        _SignalState.defer = False
    if run.stopped:
        raise _SignalState.requested or KeyboardInterrupt
    progress.update(seconds(plant.stamp_ns), monitor.path_error, force=True)
    if run.failure is not None or plant.exit_code != 0:  # the plant left its envelope
        failure = run.failure or f"the plant stopped at t = {seconds(plant.stamp_ns):.6g} s"
        return EngineResult(run.wall_time, failure, plant.stats.invalid)
    if run.missing:
        raise CliError("the recording is incomplete: "
                       + ", ".join(f"{topic} lacks {n}" for topic, n in run.missing.items()))
    return EngineResult(run.wall_time, rejected=plant.stats.invalid)


#: By the name of ``trajstab run --engine``.
ENGINES: dict[str, Engine] = {"ros": run_ros, "reference": run_reference}
