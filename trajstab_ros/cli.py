"""The ``trajstab`` command: run a scenario and record it, report and plot a bag, benchmark.

    trajstab run q2 --out runs/q2          # the ROS graph in one process, lockstep, recorded
    trajstab run q1 --engine reference     # the core's discrete loop, same bag topics
    trajstab report runs/q2/bag [--json]   # per-segment tracking metrics of any bag
    trajstab plot runs/q2/bag --out figs   # the seed's figures from a bag
    trajstab bench                         # the benchmark (trajstab_ros.bench)

Exit codes: 0 success; 1 a runtime failure (unwritable output, damaged bag or a bag without
our topics, the run diverged); 2 a usage error (unknown scenario, unknown or invalid
parameter, bad option, missing file); 130 interrupted (Ctrl-C), 143 terminated (SIGTERM),
the bag then finalised up to there. Errors are one line on stderr.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn, TextIO

import numpy as np
import yaml

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # SIGINT (Ctrl-C)
EXIT_TERMINATED = 143  # SIGTERM

PROGRAM = "trajstab"
PRESETS = ("q1", "q1_fast", "q2", "q3")
ENGINES = ("ros", "reference")
BAG_DIR = "bag"
SUMMARY_FILE = "summary.json"


class CliError(Exception):
    """A user-facing failure: ``str(self)`` is the one line printed, ``code`` the exit code."""

    def __init__(self, message: str, code: int = EXIT_RUNTIME) -> None:
        super().__init__(message)
        self.code = code


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that the same clean-up (bag finalised) runs."""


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


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) instead of usage + error."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


# ---------------------------------------------------------------- scenario and parameters

@dataclass
class RunSetup:
    """What ``run`` executes: a name, {node: {flat parameter: value}} and the loop config."""

    name: str
    parameters: dict[str, dict[str, Any]]
    loop: Any  # core.config.LoopConfig


def load_scenario(scenario: str) -> tuple[str, dict[str, dict[str, Any]]]:
    """(name, parameters) of a preset or of a ROS parameter file. Usage error if neither."""
    from trajstab_ros.core import scenarios

    if scenario in scenarios.SCENARIOS:
        preset = scenarios.get_scenario(scenario)
        return preset.name, {node: dict(values) for node, values in preset.parameters.items()}
    path = Path(scenario)
    if path.is_file():
        return path.stem, _load_params_file(path)
    known = ", ".join(scenarios.SCENARIOS)
    hint = " (no such file)" if any(c in scenario for c in "/.") else ""
    raise CliError(f"unknown scenario '{scenario}'{hint}: expected one of {known} or a ROS "
                   "parameter file", EXIT_USAGE)


def _load_params_file(path: Path) -> dict[str, dict[str, Any]]:
    from trajstab_ros.core.scenarios import ScenarioError, load_params_file

    try:
        return load_params_file(path)
    except ScenarioError as error:
        raise CliError(str(error), EXIT_USAGE) from None


def merge_parameters(base: dict[str, dict[str, Any]],
                     extra: Mapping[str, Mapping[str, Any]]) -> None:
    """Merge ``extra`` into ``base`` in place, node by node (later values win)."""
    for node, values in extra.items():
        base.setdefault(node, {}).update(values)


def parse_value(text: str) -> Any:
    """A ``-p`` value as ROS reads it: yaml (numbers, true/false, [lists], strings);
    ``1e-3`` (yaml 1.1 reads it as text) is taken as a number too."""
    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        return text
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    if isinstance(value, list):
        return [float(v) if isinstance(v, str) and _is_float(v) else v for v in value]
    return value


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def apply_override(parameters: dict[str, dict[str, Any]], text: str) -> list[str]:
    """Apply one ``[node.]name:=value``; returns the nodes it went to.

    Without a node prefix the value goes to every node of the run that declares the
    parameter (``mass`` -> plant and translational_controller)."""
    from trajstab_ros.core import schema

    if ":=" not in text:
        raise CliError(f"-p '{text}': expected [node.]name:=value", EXIT_USAGE)
    name, raw = text.split(":=", 1)
    name = name.strip()
    if not name:
        raise CliError(f"-p '{text}': the parameter name is empty", EXIT_USAGE)
    value = parse_value(raw)
    node, _, rest = name.partition(".")
    if node in schema.NODE_NAMES and rest:
        if node not in parameters:
            raise CliError(f"-p {name}: this run has no node '{node}' (nodes: "
                           f"{', '.join(parameters)})", EXIT_USAGE)
        targets, parameter = [node], rest
    else:
        parameter = name
        targets = [n for n in parameters
                   if parameter in schema.node_specs(n) or parameter in parameters[n]]
        if not targets:
            raise CliError(f"-p {name}: unknown parameter: no node of this run declares it "
                           f"(nodes: {', '.join(parameters)}; prefix a node name to add a "
                           "new segment parameter)", EXIT_USAGE)
    for target in targets:
        parameters[target][parameter] = value
    return targets


def build_setup(args: argparse.Namespace) -> RunSetup:
    """Scenario + --params + -p + --duration/--rate, validated into a loop config."""
    from trajstab_ros.core import schema
    from trajstab_ros.core.config import ConfigError, loop_config_from_parameters

    name, parameters = load_scenario(args.scenario)
    if args.params:
        path = Path(args.params)
        if not path.is_file():
            raise CliError(f"--params {args.params}: no such file", EXIT_USAGE)
        merge_parameters(parameters, _load_params_file(path))
    for text in args.parameter or []:
        apply_override(parameters, text)
    plant = parameters.setdefault(schema.PLANT, {})
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > 0.0):
            raise CliError(f"--duration {args.duration:g}: must be a number of seconds > 0",
                           EXIT_USAGE)
        plant["duration"] = args.duration
    if args.rate is not None:
        if not (math.isfinite(args.rate) and args.rate > 0.0):
            raise CliError(f"--rate {args.rate:g}: must be a frequency in Hz > 0", EXIT_USAGE)
        plant["dt"] = 1.0 / args.rate
        plant["rate"] = float(args.rate)
    try:
        loop = loop_config_from_parameters(parameters)
    except ConfigError as error:
        raise CliError(str(error), EXIT_USAGE) from None
    if loop.plant.duration <= 0.0:
        raise CliError("plant: parameter 'duration': a recorded run needs a finite duration "
                       "(> 0 s); give --duration", EXIT_USAGE)
    return RunSetup(name, parameters, loop)


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ---------------------------------------------------------------- output directory

def prepare_output(out: Path) -> Path:
    """Create ``out`` and make room for ``out/bag``; a bag from an earlier ``trajstab run``
    there is replaced, anything else in the way is an error."""
    from trajstab_ros.runbag import RUN_INFO_KEY

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CliError(f"cannot create output directory {out}: {error.strerror}") from None
    if not out.is_dir():
        raise CliError(f"output {out} is not a directory")
    probe = out / f".trajstab-write-test-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise CliError(f"output directory {out} is not writable: {error.strerror}") from None
    bag = out / BAG_DIR
    if bag.exists() or bag.is_symlink():
        metadata = bag / "metadata.yaml"
        ours = False
        try:
            ours = RUN_INFO_KEY in metadata.read_text()
        except OSError:
            pass
        if not ours:
            raise CliError(f"{bag} exists and is not a bag of an earlier 'trajstab run'; "
                           "choose another --out")
        try:
            shutil.rmtree(bag)
        except OSError as error:
            raise CliError(f"cannot replace the earlier bag {bag}: {error.strerror}") from None
    return bag


# ---------------------------------------------------------------- progress

class Progress:
    """One status line on stderr: simulated time / duration, real-time factor, path error.

    On a terminal the line is rewritten in place a few times per second; otherwise a line
    is printed every ``log_period`` seconds so logs stay short."""

    def __init__(self, duration: float, stream: TextIO | None = None,
                 period: float = 0.25, log_period: float = 5.0) -> None:
        self.duration = duration
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period = period if self.tty else log_period
        self.start = time.monotonic()
        self._last = -math.inf
        self._last_shown: tuple[float, float | None] | None = None
        self._shown = False
        self.sim_time = 0.0  # the latest simulated time reported (s)

    def update(self, sim_time: float, path_error: float | None, force: bool = False) -> None:
        """Report progress; shown if ``period`` passed since the last line (or ``force``)."""
        self.sim_time = sim_time
        now = time.monotonic()
        if not force and now - self._last < self.period:
            return
        if force and (sim_time, path_error) == self._last_shown:
            return
        self._last = now
        self._last_shown = (sim_time, path_error)
        wall = now - self.start
        rtf = sim_time / wall if wall > 0 else 0.0
        fraction = min(max(sim_time / self.duration, 0.0), 1.0) if self.duration else 0.0
        bar = "#" * int(round(20 * fraction))
        error = "—" if path_error is None or not math.isfinite(path_error) else \
            f"{path_error:.3g}"
        text = (f"[{bar:<20}] t = {sim_time:7.2f} / {self.duration:g} s  RTF {rtf:5.2f}  "
                f"path error {error}")
        if self.tty:
            self.stream.write("\r" + text + "\033[K")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self._shown = True

    def done(self) -> None:
        """End the status line (idempotent)."""
        if self._shown and self.tty:
            self.stream.write("\n")
            self.stream.flush()
        self._shown = False


# ---------------------------------------------------------------- engines

def _target_quaternion(loop) -> np.ndarray | None:
    from trajstab_ros.core.attitude import rotvec_to_quat

    if loop.attitude is None:
        return None
    return np.asarray(rotvec_to_quat(np.asarray(loop.attitude.target_rotvec)), dtype=float)


@dataclass
class EngineResult:
    """Wall time (s) of the closed loop itself, and why it stopped early (None: it ran the
    whole duration)."""

    wall: float
    failure: str | None = None


def run_reference(setup: RunSetup, bag: Path, custom_data: Mapping[str, str],
                  progress: Progress, verbose: bool = False) -> EngineResult:
    """core.reference.run_discrete, then its samples as bag topics (the samples before a
    divergence if it diverged). The wall time excludes writing the bag."""
    from trajstab_ros.core.reference import LoopDiverged, run_discrete
    from trajstab_ros.runbag import write_run_bag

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
    progress.update(float(run.t[-1]), float(np.hypot(run.phi1[-1], run.phi2[-1])),
                    force=True)
    _write_bag(lambda: write_run_bag(bag, run, setup.loop, custom_data,
                                     _target_quaternion(setup.loop)))
    return EngineResult(wall, failure)


def _write_bag(action):
    from trajstab_ros.bag import BagError

    try:
        return action()
    except BagError as error:
        raise CliError(str(error)) from None


def _domain_id() -> int:
    """The environment's ROS_DOMAIN_ID, else one derived from the pid (60..99)."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if text:
        try:
            return int(text)
        except ValueError:
            raise CliError(f"ROS_DOMAIN_ID={text!r} is not an integer", EXIT_USAGE) from None
    return 60 + os.getpid() % 40


def run_ros(setup: RunSetup, bag: Path, custom_data: Mapping[str, str],
            progress: Progress, verbose: bool = False) -> EngineResult:
    """The four nodes and the recorder in one process, lockstep, on a Context of their own.
    The wall time runs from the first spin to the last answer recorded."""
    # DDS hygiene: discovery stays on this host; must be set before rclpy initialises.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    domain = _domain_id()
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    from trajstab_ros.bag import BagError
    from trajstab_ros.core import schema
    from trajstab_ros.core.config import ConfigError
    from trajstab_ros.nodes.graph import build_graph
    from trajstab_ros.nodes.run_monitor import RunMonitorNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    if not verbose:  # node start-up chatter would break the progress line
        for name in ("recorder", "trajstab_run", *schema.NODE_NAMES):
            rclpy.logging.set_logger_level(name, rclpy.logging.LoggingSeverity.WARN)
    nodes: list = []
    executor = None
    recorder = None
    try:
        from trajstab_ros.nodes.recorder import Recorder

        try:
            recorder = Recorder(bag, context=context, use_sim_time=True)
        except BagError as error:
            raise CliError(str(error)) from None
        recorder.set_custom_data(custom_data)  # the run record, in metadata.yaml
        nodes.append(recorder)
        monitor = RunMonitorNode(_target_quaternion(setup.loop), context=context,
                                 frame_id=setup.loop.plant.frame_id)
        nodes.append(monitor)
        parameters = {node: dict(values) for node, values in setup.parameters.items()}
        # The plant starts when every plant/pose listener is matched: the graph's own and
        # the recorder.
        listeners = 2 + (schema.ATTITUDE_CONTROLLER in parameters)
        plant = parameters[schema.PLANT]
        plant["wait_for_subscribers"] = max(listeners,
                                            int(plant.get("wait_for_subscribers", 1)))
        try:
            graph = build_graph(context, parameters, collect=False)
        except (ConfigError, ValueError) as error:
            raise CliError(str(error), EXIT_USAGE) from None
        nodes.extend(graph.nodes)
        executor = EventsExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        result = _spin_lockstep(graph, recorder, monitor, executor, progress,
                                ExternalShutdownException)
        if recorder.error is not None:
            raise CliError(f"recording failed: {recorder.error}")
        recorder.close()
        return result
    finally:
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


def _spin_lockstep(graph, recorder, monitor, executor, progress: Progress,
                   shutdown_error: type[BaseException], stall_timeout: float = 60.0
                   ) -> EngineResult:
    """Spin until the plant finished and the recorder holds the answers to its last state.
    Returns the wall time (s) from the first spin (start-up handshake included)."""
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
    except shutdown_error:  # someone shut the context down
        raise (_SignalState.requested or KeyboardInterrupt) from None
    finally:
        _SignalState.defer = False
    if run.stopped:
        raise _SignalState.requested or KeyboardInterrupt
    progress.update(seconds(plant.stamp_ns), monitor.path_error, force=True)
    if run.failure is not None or plant.exit_code != 0:  # the plant left its envelope
        failure = run.failure or f"the plant stopped at t = {seconds(plant.stamp_ns):.6g} s"
        return EngineResult(run.wall_time, failure)
    if run.missing:
        raise CliError("the recording is incomplete: "
                       + ", ".join(f"{topic} lacks {n}" for topic, n in run.missing.items()))
    return EngineResult(run.wall_time)


# ---------------------------------------------------------------- analysis and figures

def _read_bag(path: Path):
    """runbag.read_run_bag with the bag errors turned into one-line CLI errors."""
    from trajstab_ros.bag import BagError, BagNotFoundError
    from trajstab_ros.runbag import RunBagError, read_run_bag

    if not path.exists():
        raise CliError(f"{path}: no such bag (a rosbag2 directory or .mcap file)", EXIT_USAGE)
    try:
        return read_run_bag(path)
    except BagNotFoundError as error:
        raise CliError(str(error), EXIT_USAGE) from None
    except (BagError, RunBagError) as error:
        raise CliError(f"{path}: {error}" if str(path) not in str(error) else str(error)) \
            from None


def _surfaces(run_bag) -> list:
    from trajstab_ros.plotting import surface_mesh
    from trajstab_ros.runbag import surface_specs

    specs = surface_specs(run_bag.parameters)
    if not specs:
        return []
    points = [run_bag.series.position] + [c.points for c in run_bag.curves]
    points = np.vstack([p for p in points if len(p)])
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.15 * max(float(np.max(hi - lo)), 1.0)
    extent = np.array([lo - pad, hi + pad])
    meshes = []
    for _, spec in specs:
        mesh = surface_mesh(surface_label(spec), spec, extent)
        if mesh is not None:
            meshes.append(mesh)
    return meshes


def _number(x: float) -> str:
    return f"{x:g}"


def surface_label(spec: Mapping[str, Any]) -> str:
    """A legend label for a surface spec, e.g. 'x² + y² = 400', 'y + z = 10'."""
    shape = spec.get("shape")
    if shape in ("cylinder", "sphere"):
        center = list(spec.get("center", ()))
        axes = "xy" if shape == "cylinder" else "xyz"
        terms = []
        for axis, c in zip(axes, center, strict=False):
            terms.append(f"{axis}²" if c == 0 else f"({axis} {'-' if c > 0 else '+'} "
                         f"{_number(abs(c))})²")
        return f"{' + '.join(terms)} = {_number(float(spec['radius']) ** 2)}"
    if shape == "plane":
        terms = []
        for axis, c in zip("xyz", spec["normal"], strict=True):
            if c == 0:
                continue
            coefficient = "" if abs(c) == 1 else _number(abs(c))
            sign = "-" if c < 0 else "+"
            terms.append((sign, f"{coefficient}{axis}"))
        text = ("-" if terms[0][0] == "-" else "") + terms[0][1]
        text += "".join(f" {sign} {term}" for sign, term in terms[1:])
        return f"{text} = {_number(-float(spec.get('offset', 0.0)))}"
    if shape == "expression":
        return f"{spec.get('expression')} = 0"
    return str(shape)


def make_figures(run_bag, out: Path, title: str) -> list[Path]:
    """Every figure of ``run_bag`` into ``out``."""
    from trajstab_ros.plotting import ReferenceCurve, plot_all

    curves = [ReferenceCurve(c.name, c.points) for c in run_bag.curves]
    values = (run_bag.parameters or {}).get("trajectory_manager", {})
    speed = values.get("speed", 2.0 if values else None)
    try:
        out.mkdir(parents=True, exist_ok=True)
        return plot_all(run_bag.series, out, curves, _surfaces(run_bag),
                        speed_setpoint=speed, title=title)
    except OSError as error:
        raise CliError(f"cannot write figures to {out}: {error.strerror}") from None


def divergence(series, envelope) -> str | None:
    """The first recorded state outside the plant's envelope (``core.validation``, the
    criterion of the reference loop), as the reference loop words it; None if inside."""
    from trajstab_ros.core.validation import first_outside_envelope

    angular = (series.angular_velocity if series.angular_velocity is not None
               else np.zeros_like(series.position))
    outside = first_outside_envelope(series.position, series.velocity, angular, envelope)
    if outside is None:
        return None
    k, reason = outside
    return (f"closed loop diverged at t = {series.t[k]:.6g} s: {reason}; a faster rate "
            "(smaller dt) or a speed limit may help")


def _bag_title(run_bag) -> str:
    info = run_bag.info or {}
    if "scenario" in info:
        return f"{info['scenario']} ({info.get('engine', '?')})"
    return run_bag.path.name


def report_dict(run_bag, report) -> dict[str, Any]:
    """The JSON of ``trajstab report --json`` (also the 'metrics' of summary.json)."""
    return _jsonable({
        "bag": str(run_bag.path),
        "scenario": (run_bag.info or {}).get("scenario"),
        "engine": (run_bag.info or {}).get("engine"),
        "message_counts": run_bag.message_counts,
        **report.to_dict(),
    })


# ---------------------------------------------------------------- commands

def cmd_run(args: argparse.Namespace) -> int:
    from trajstab_ros.analysis import analyse, format_table

    setup = build_setup(args)
    out = Path(args.out) if args.out else Path("runs") / setup.name
    bag = prepare_output(out)
    info = {"scenario": setup.name, "engine": args.engine,
            "parameters": _jsonable(setup.parameters)}
    from trajstab_ros.runbag import RUN_INFO_KEY

    custom_data = {RUN_INFO_KEY: json.dumps(info, sort_keys=True)}
    duration = setup.loop.plant.duration
    print(f"{PROGRAM} run {setup.name}: engine {args.engine}, {duration:g} s simulated at "
          f"dt = {setup.loop.plant.dt:g} s ({setup.loop.plant.steps} steps) -> {out}",
          file=sys.stderr)
    progress = Progress(duration)
    started = time.monotonic()
    previous_sigterm = signal.signal(signal.SIGTERM, _on_signal)
    previous_sigint = signal.signal(signal.SIGINT, _on_signal)
    try:
        engine = run_reference if args.engine == "reference" else run_ros
        result = engine(setup, bag, custom_data, progress, args.verbose)
    except KeyboardInterrupt as interrupt:
        code = EXIT_TERMINATED if isinstance(interrupt, Terminated) else EXIT_INTERRUPTED
        kept = f"; {bag} holds the run up to there" if bag.exists() else ""
        raise CliError(f"{'terminated' if code == EXIT_TERMINATED else 'interrupted'} at "
                       f"t = {progress.sim_time:g} s{kept}", code) from None
    finally:
        signal.signal(signal.SIGTERM, previous_sigterm)
        signal.signal(signal.SIGINT, previous_sigint)
        progress.done()
    loop_wall = result.wall
    run_wall = time.monotonic() - started
    run_bag = _read_bag(bag)
    failure = result.failure or divergence(run_bag.series, setup.loop.plant.envelope)
    report = analyse(run_bag.series)
    figures = make_figures(run_bag, out, f"{setup.name} ({args.engine})")
    total_wall = time.monotonic() - started
    simulated = float(run_bag.series.t[-1] - run_bag.series.t[0])
    summary = {
        "scenario": setup.name,
        "engine": args.engine,
        "duration": duration,
        "simulated": simulated,
        "dt": setup.loop.plant.dt,
        "steps": setup.loop.plant.steps,
        "wall_time": {"loop": loop_wall, "run_and_record": run_wall, "total": total_wall},
        "real_time_factor": simulated / loop_wall if loop_wall > 0 else None,
        "failure": failure,
        "bag": BAG_DIR,
        "figures": [f.name for f in figures],
        "parameters": info["parameters"],
        "metrics": report_dict(run_bag, report),
    }
    summary["metrics"]["bag"] = BAG_DIR
    try:
        (out / SUMMARY_FILE).write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    except OSError as error:
        raise CliError(f"cannot write {out / SUMMARY_FILE}: {error.strerror}") from None
    print(format_table(report))
    rtf = summary["real_time_factor"] or math.inf
    print(f"\n{simulated:g} s simulated in {loop_wall:.2f} s wall (real-time factor "
          f"{rtf:.2f}); {total_wall:.1f} s in all with recording, analysis and figures.")
    print(f"bag: {bag}\nfigures: {', '.join(str(out / f.name) for f in figures)}\n"
          f"summary: {out / SUMMARY_FILE}")
    if failure is not None:
        raise CliError(f"{failure}; the bag, figures and summary show the run up to there")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from trajstab_ros.analysis import analyse, format_table

    run_bag = _read_bag(Path(args.bag))
    report = analyse(run_bag.series)
    if args.json:
        print(json.dumps(report_dict(run_bag, report), indent=2))
    else:
        print(f"{_bag_title(run_bag)}: {len(run_bag.series.t)} samples, "
              f"t = {run_bag.series.t[0]:g}..{run_bag.series.t[-1]:g} s")
        print(format_table(report))
    return EXIT_OK


def cmd_plot(args: argparse.Namespace) -> int:
    bag_path = Path(args.bag)
    run_bag = _read_bag(bag_path)
    out = Path(args.out) if args.out else (bag_path.parent if bag_path.is_dir()
                                           else bag_path.parent)
    figures = make_figures(run_bag, out, _bag_title(run_bag))
    for figure in figures:
        print(figure)
    return EXIT_OK


def cmd_bench(bench_args: Sequence[str]) -> int:
    """``trajstab bench ARGS``: ``trajstab_ros.bench.main(ARGS)`` (the benchmark owns its
    options, --help included)."""
    import importlib

    try:
        # import_module looks in sys.modules first (`import a.b as c` takes the package
        # attribute instead, which a test's stand-in module would not replace)
        bench = importlib.import_module("trajstab_ros.bench")
    except ModuleNotFoundError as error:
        if error.name not in ("trajstab_ros.bench",):
            raise
        raise CliError("the benchmark is not installed (no module trajstab_ros.bench)",
                       EXIT_USAGE) from None
    return int(bench.main(list(bench_args)) or 0)


# ---------------------------------------------------------------- parser and main

def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROGRAM, description=(
        "Run the seed's trajectory-stabilisation scenarios through the ROS 2 graph, record "
        "them as rosbag2 MCAP bags, report how well they tracked and draw the figures."),
        epilog="Exit codes: 0 ok, 1 runtime failure, 2 usage error, 130 interrupted, "
               "143 terminated.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    run = sub.add_parser("run", help="run a scenario, record it, report and plot it",
                         description=(
        "Run SCENARIO (a preset or a ROS parameter file) in lockstep and write into DIR: "
        "the bag (DIR/bag), the figures (DIR/*.png) and DIR/summary.json."),
        epilog="Examples: trajstab run q2 --out runs/q2 | trajstab run q1 --duration 100 "
               "-p speed:=5 | trajstab run q3 --engine reference -p attitude_controller."
               "k_w:=5")
    run.add_argument("scenario", metavar="SCENARIO",
                     help=f"one of {', '.join(PRESETS)} or a parameter file (.yaml)")
    run.add_argument("--out", metavar="DIR", help="output directory (default runs/SCENARIO)")
    run.add_argument("--duration", type=float, metavar="S",
                     help="simulated seconds (default: the scenario's)")
    run.add_argument("--rate", type=float, metavar="HZ",
                     help="control/plant rate: the plant's dt = 1/HZ (default: scenario's)")
    run.add_argument("--engine", choices=ENGINES, default="ros",
                     help="ros: the four nodes + recorder in one process (default); "
                          "reference: the core's discrete loop, same bag topics")
    run.add_argument("--params", metavar="FILE",
                     help="a ROS parameter file merged over the scenario")
    run.add_argument("-p", dest="parameter", action="append", metavar="[NODE.]NAME:=VALUE",
                     help="override a parameter (repeatable); without NODE every node that "
                          "declares NAME gets it (e.g. mass)")
    run.add_argument("-v", "--verbose", action="store_true",
                     help="show the nodes' log output (engine ros)")
    run.set_defaults(func=cmd_run)

    report = sub.add_parser("report", help="tracking metrics of a bag",
                            description="Per-segment tracking metrics of a bag with our "
                                        "topics (plant/pose, plant/twist, trajectory/error).")
    report.add_argument("bag", metavar="BAG", help="rosbag2 directory or .mcap file")
    report.add_argument("--json", action="store_true", help="print JSON instead of a table")
    report.set_defaults(func=cmd_report)

    plot = sub.add_parser("plot", help="figures from a bag",
                          description="Draw the seed's figures from a bag; reference curves "
                                      "come from trajectory/markers when present.")
    plot.add_argument("bag", metavar="BAG", help="rosbag2 directory or .mcap file")
    plot.add_argument("--out", metavar="DIR",
                      help="directory for the PNGs (default: the directory holding BAG)")
    plot.set_defaults(func=cmd_plot)

    # Listed for the overview only: main() hands everything after 'bench' to the benchmark.
    sub.add_parser("bench", help="benchmarks (trajstab_ros.bench; its own --help)",
                   add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``trajstab`` console script; returns the exit code."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["bench"]:
        args = argparse.Namespace(command="bench", func=lambda _: cmd_bench(argv[1:]))
    else:
        try:
            args = parser.parse_args(argv)
        except SystemExit as exit_:
            return int(exit_.code or 0)
    try:
        return args.func(args)
    except CliError as error:
        print(f"{PROGRAM} {args.command}: error: {error}", file=sys.stderr)
        return error.code
    except KeyboardInterrupt:
        print(f"\n{PROGRAM} {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `trajstab report BAG | head`: the reader left, not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout
        return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
