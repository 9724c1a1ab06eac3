"""One run of a sweep, the worker's side: a ``RunSpec`` (the resolved parameters, so a
remote worker needs the package but not the scenario file) in, a table row out
(``execute``), with the row's statuses. ``trajstab sweep`` (``app.sweep``) plans the runs;
``app.sweep_child`` runs each in a child process of its own."""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from trajstab_ros.app.errors import EXIT_USAGE, CliError
from trajstab_ros.app.overrides import Parameters, RunSetup

#: Statuses of a row; a row with one of DONE is not run again. REJECTED: the run went the
#: whole duration but the plant rejected commands (beyond max_force/max_torque), so its
#: metrics are not those of the controllers' law.
OK, DIVERGED, REJECTED, ERROR = "ok", "diverged", "rejected", "error"
DONE = (OK, DIVERGED, REJECTED)
#: Per-segment fields of analysis.SegmentMetrics that are not metrics of the run.
NOT_METRICS = ("name", "start", "end", "samples")


# ---------------------------------------------------------------- one run (worker side)

@dataclass(frozen=True)
class RunSpec:
    """What a worker needs for one run: the scenario's name, the engine, the resolved
    parameters ({node: {name: value}}) and where to keep the bag (None: a temporary
    directory, deleted after the run)."""

    key: str
    scenario: str
    engine: str
    parameters: Parameters
    keep_bag: str | None = None


def run_key(scenario: str, engine: str, parameters: Parameters) -> str:
    """16 hex digits of the SHA-256 of the run's scenario, engine and full parameter set
    (JSON, sorted keys): equal for equal runs, whatever order the overrides came in."""
    from trajstab_ros.app.report import jsonable

    text = json.dumps({"scenario": scenario, "engine": engine,
                       "parameters": jsonable(parameters)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def metric_fields() -> tuple[str, ...]:
    """The per-segment metric names (``analysis.SegmentMetrics`` fields, NOT_METRICS out)."""
    from trajstab_ros.app.analysis import SegmentMetrics

    return tuple(f.name for f in fields(SegmentMetrics) if f.name not in NOT_METRICS)


def flatten_metrics(segments: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """``<segment>.<field>`` -> value for every field of every segment (None -> NaN)."""
    row: dict[str, Any] = {}
    for segment in segments:
        for name, value in segment.items():
            if name != "name":
                row[f"{segment['name']}.{name}"] = math.nan if value is None else value
    return row


def _quiet_progress(duration: float):
    from rich.console import Console

    from trajstab_ros.app.progress import RunProgress

    return RunProgress(duration, console=Console(file=open(os.devnull, "w"), quiet=True))


def _run(spec: RunSpec, out: Path) -> tuple[dict[str, Any], float]:
    """``trajstab run`` in ``out`` without the figures: (the row's metrics, rejected
    commands and, unless ok, status and reason; the loop's wall s)."""
    from trajstab_ros.app.analysis import analyse
    from trajstab_ros.app.engines import ENGINES
    from trajstab_ros.app.provenance import record_for
    from trajstab_ros.app.report import divergence, jsonable, read_bag
    from trajstab_ros.app.rundir import prepare_output
    from trajstab_ros.core.config import ConfigError, loop_config_from_parameters

    try:
        loop = loop_config_from_parameters(spec.parameters)
    except ConfigError as error:
        raise CliError(str(error), EXIT_USAGE) from None
    setup = RunSetup(spec.scenario, {n: dict(v) for n, v in spec.parameters.items()}, loop)
    bag = prepare_output(out)
    record = record_for(setup, spec.engine, "in_process")  # as trajstab run's
    progress = _quiet_progress(loop.plant.duration)
    result = ENGINES[spec.engine](setup, bag, record, progress, False)
    run_bag = read_bag(bag)
    failure = result.failure or divergence(run_bag.series, loop.plant.envelope)
    report = analyse(run_bag.series)
    segments = jsonable(report.to_dict())["segments"]
    row = {**flatten_metrics(segments), "rejected_commands": result.rejected}
    if failure is not None:  # a diverged run's reason is its divergence
        row.update(status=DIVERGED, reason=failure)
    elif result.rejected:
        row.update(status=REJECTED, reason=result.rejection(loop.plant.invalid_command))
    return row, result.wall


def execute(spec: RunSpec) -> dict[str, Any]:
    """One run as a row; never raises for a failed run (status error and its reason).
    Status diverged: it left the envelope; rejected: the plant rejected commands."""
    started, cpu = time.perf_counter(), time.thread_time()
    row: dict[str, Any] = {"key": spec.key, "status": OK, "reason": None}
    loop_wall = math.nan
    try:
        if spec.keep_bag is not None:
            outcome, loop_wall = _run(spec, Path(spec.keep_bag))
        else:
            with tempfile.TemporaryDirectory(prefix="trajstab-sweep-") as scratch:
                outcome, loop_wall = _run(spec, Path(scratch))
        row.update(outcome)
    except CliError as error:
        row.update(status=ERROR, reason=str(error))
    except Exception as error:  # a run's bug is a row, not a crashed sweep
        row.update(status=ERROR, reason=f"{type(error).__name__}: {error}")
    row["wall_time"] = time.perf_counter() - started
    row["cpu_time"] = time.thread_time() - cpu  # this thread's: a busy machine's wait not in it
    row["loop_wall_time"] = loop_wall
    return row
