"""One benchmark: every selected case ``repeats`` times, round-robin (round r runs every
case once, so slow phases of a shared machine hit all cases alike), into a JSON document of
medians, per-executor medians, every sample and the settings."""
from __future__ import annotations

import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from trajstab_ros.app.processes import domain_after
from trajstab_ros.bench.baseline import (
    BASELINE_ABSENT,
    BASELINE_COMMIT,
    baseline_tree,
    measure_tree,
)
from trajstab_ros.bench.cases import (
    bench_bag_write,
    bench_floor,
    bench_inprocess,
    bench_monolithic,
)
from trajstab_ros.bench.harness import check_domain_free
from trajstab_ros.bench.metrics import (
    CASES,
    EVENTS,
    EXECUTORS,
    FULL,
    INFO_METRICS,
    METRIC_NAMES,
    PER_EXECUTOR,
    QUICK,
    REALTIME_RATE,
    SCENARIO,
    Samples,
    Sizes,
)
from trajstab_ros.bench.multiprocess import (
    bench_floor_multiprocess,
    bench_multiprocess,
    bench_realtime,
)
from trajstab_ros.core import build as core_build


@dataclass
class BenchOptions:
    """What to run: rounds, cases, executors, the first of the three ROS domains used, the
    JSON file, where the cases' temporary files go (None: the system's)."""

    repeats: int = 5
    quick: bool = False
    cases: tuple[str, ...] = CASES
    executors: tuple[str, ...] = EXECUTORS
    domain_id: int = 0
    out: Path = Path("runs/bench.json")
    work_dir: Path | None = None


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_benchmark(options: BenchOptions) -> dict[str, Any]:
    """Run every selected case ``options.repeats`` times, round-robin; the JSON document."""
    sizes = QUICK if options.quick else FULL
    samples = Samples()
    multiprocess_domain = domain_after(options.domain_id, 1)
    realtime_domain = domain_after(options.domain_id, 2)
    started = time.monotonic()
    load_before = os.getloadavg()
    in_process = {"floor", "inprocess", "recording", "live"} & set(options.cases)
    used = [domain for domain, needed in ((options.domain_id, in_process),
                                          (multiprocess_domain, "multiprocess" in options.cases),
                                          (realtime_domain, "realtime" in options.cases))
            if needed]
    for domain in dict.fromkeys(used):
        check_domain_free(domain)
    work_root = Path(tempfile.mkdtemp(prefix="trajstab_bench_", dir=options.work_dir))
    try:
        # The baseline commit's source, measured beside the monolithic loop in each round.
        baseline = baseline_tree(work_root) if "monolithic" in options.cases else None
        for round_index in range(options.repeats):
            work = work_root / f"round_{round_index}"
            work.mkdir()
            _run_round(options, sizes, samples, work, multiprocess_domain, realtime_domain,
                       round_index, baseline)
    finally:
        shutil.rmtree(work_root, ignore_errors=True)
    document = _document(options, sizes, samples, time.monotonic() - started,
                         None if baseline is not None else
                         BASELINE_ABSENT if "monolithic" in options.cases else
                         "not measured: the monolithic case did not run")
    # Other work on the machine shifts every figure: say how busy it was.
    document["settings"]["load_average_1min_before_after"] = [load_before[0],
                                                             os.getloadavg()[0]]
    return document


def _run_round(options: BenchOptions, sizes: Sizes, samples: Samples, work: Path,
               multiprocess_domain: int, realtime_domain: int, round_index: int,
               baseline: Path | None) -> None:
    cases = options.cases
    label = f"[round {round_index + 1}/{options.repeats}]"

    def measure(key: str, what: Callable[[], float], unit: str) -> float:
        value = what()
        samples.add(key, value)
        _progress(f"{label} {key}: {value:,.4g} {unit}")
        return value

    if "monolithic" in cases:
        wall_rate, cpu_rate = bench_monolithic(sizes.monolithic_duration)
        measure("monolithic_steps_per_s", lambda: wall_rate, "steps/s")
        measure("monolithic_cpu_steps_per_s", lambda: cpu_rate, "steps/s (CPU time)")
        if baseline is not None:
            measure("baseline_monolithic_cpu_steps_per_s",
                    lambda: measure_tree(baseline, sizes.monolithic_duration),
                    f"steps/s (CPU time, {BASELINE_COMMIT})")
    for executor in options.executors:
        prefix = f"{executor}/"
        if "floor" in cases:
            measure(prefix + "floor_steps_per_s", lambda e=executor: bench_floor(
                e, sizes.floor_steps[e], options.domain_id), "steps/s")
            if executor == EVENTS:
                measure("floor_raw_steps_per_s", lambda: bench_floor(
                    EVENTS, sizes.floor_steps[EVENTS], options.domain_id, raw=True),
                    "steps/s")
        if "inprocess" in cases or ("recording" in cases and executor == EVENTS):
            measure(prefix + "lockstep_inprocess_steps_per_s",
                    lambda e=executor: bench_inprocess(e, sizes.inprocess_steps[e],
                                                       options.domain_id), "steps/s")
        if "recording" in cases and executor == EVENTS:
            with_recorder = measure(
                "recording_steps_per_s", lambda: bench_inprocess(
                    EVENTS, sizes.inprocess_steps[EVENTS], options.domain_id,
                    bag_directory=work / "recording"), "steps/s")
            without = samples.last(prefix + "lockstep_inprocess_steps_per_s")
            samples.add("recording_overhead", without / with_recorder)
            with_subscriptions = measure(
                "recording_dds_steps_per_s", lambda: bench_inprocess(
                    EVENTS, sizes.inprocess_steps[EVENTS], options.domain_id,
                    bag_directory=work / "recording_dds", tap=False), "steps/s")
            samples.add("recording_dds_overhead", without / with_subscriptions)
        if "live" in cases and executor == EVENTS:
            from trajstab_ros.bench.live import ALL, bench_live

            plain = measure("live_baseline_steps_per_s", lambda: bench_live(
                EVENTS, sizes.inprocess_steps[EVENTS], options.domain_id, live=False),
                "steps/s")
            with_live = measure("live_steps_per_s", lambda: bench_live(
                EVENTS, sizes.inprocess_steps[EVENTS], options.domain_id), "steps/s")
            samples.add("live_overhead", plain / with_live)
            with_all = measure("live_all_steps_per_s", lambda: bench_live(
                EVENTS, sizes.inprocess_steps[EVENTS], options.domain_id, viewed=ALL),
                "steps/s")
            samples.add("live_all_overhead", plain / with_all)
        floor = samples.last(prefix + "floor_steps_per_s")
        inprocess = samples.last(prefix + "lockstep_inprocess_steps_per_s")
        if "floor" in cases and "inprocess" in cases:
            samples.add(prefix + "floor_over_inprocess", floor / inprocess)
    monolithic = samples.last("monolithic_steps_per_s")
    events_inprocess = samples.last(f"{EVENTS}/lockstep_inprocess_steps_per_s")
    if "monolithic" in cases and baseline is not None:
        # CPU time, both sides measured in this round; without the baseline commit's source
        # there is no speed-up (a figure of another machine is no denominator)
        samples.add("monolithic_speedup_vs_baseline",
                    samples.last("monolithic_cpu_steps_per_s")
                    / samples.last("baseline_monolithic_cpu_steps_per_s"))
    if "monolithic" in cases and "inprocess" in cases and EVENTS in options.executors:
        samples.add("monolithic_over_inprocess", monolithic / events_inprocess)
    if "floor" in cases and "inprocess" in cases and EVENTS in options.executors:
        samples.add("inprocess_over_raw_floor",
                    events_inprocess / samples.last("floor_raw_steps_per_s"))
    if "multiprocess" in cases:
        multiprocess = measure("lockstep_multiprocess_steps_per_s", lambda: bench_multiprocess(
            sizes.multiprocess_steps, multiprocess_domain, work), "steps/s")
        measure("floor_multiprocess_steps_per_s", lambda: bench_floor_multiprocess(
            sizes.multiprocess_steps, multiprocess_domain, work), "steps/s")
        if "inprocess" in cases and EVENTS in options.executors:
            samples.add("multiprocess_over_inprocess", multiprocess / events_inprocess)
    if "realtime" in cases:
        result = bench_realtime(sizes.realtime_warmup, sizes.realtime_window,
                                realtime_domain, work)
        samples.add("realtime_latency_p99_ms", result.latency_p99_ms)
        samples.add("realtime_latency_median_ms", result.latency_median_ms)
        samples.add("realtime_missed_deadline_ratio", result.missed_ratio)
        _progress(f"{label} realtime: latency median {result.latency_median_ms:.3f} ms, "
                  f"p99 {result.latency_p99_ms:.3f} ms, missed "
                  f"{result.missed_ratio:.4%} of {result.ticks} ticks")
    if "bag" in cases:
        measure("bag_write_msgs_per_s", lambda: bench_bag_write(sizes.bag_messages, work),
                "msgs/s")


def _document(options: BenchOptions, sizes: Sizes, samples: Samples,
              wall: float, baseline_absent: str | None) -> dict[str, Any]:
    """Medians at the top level (EventsExecutor for the in-process figures), per-executor
    medians, every sample, and the settings."""
    document: dict[str, Any] = {}
    for name in METRIC_NAMES:
        key = f"{EVENTS}/{name}" if name in PER_EXECUTOR else name
        value = samples.median(key)
        if math.isfinite(value):
            document[name] = value
    for metric in INFO_METRICS:
        value = samples.median(metric.name)
        if math.isfinite(value):
            document[metric.name] = value
    document["executor"] = EVENTS
    per_executor = {
        executor: {name: samples.median(f"{executor}/{name}") for name in PER_EXECUTOR
                   if math.isfinite(samples.median(f"{executor}/{name}"))}
        for executor in options.executors}
    document["executors"] = {executor: figures for executor, figures in per_executor.items()
                             if figures}
    document["samples"] = samples.values
    document["settings"] = {
        "scenario": SCENARIO, "dt_s": 0.001, "realtime_rate_hz": REALTIME_RATE,
        "repeats": options.repeats, "quick": options.quick, "cases": list(options.cases),
        "sizes": asdict(sizes), "domain_id": options.domain_id,
        "cpu_count": os.cpu_count(), "python": sys.version.split()[0],
        # which build of the per-step core ran (core.build: "compiled" or "python") and why
        "core_build": {"active": core_build.ACTIVE, "reason": core_build.REASON},
        "rmw_implementation": os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp"),
        "wall_s": wall,
        # source "this_run": the speed-up's baseline is this run's own measurement of the
        # commit (baseline_monolithic_cpu_steps_per_s); "absent": no speed-up, ``why`` says
        "baseline": ({"commit": BASELINE_COMMIT, "source": "this_run"}
                     if baseline_absent is None else
                     {"commit": BASELINE_COMMIT, "source": "absent", "why": baseline_absent}),
    }
    return document
