"""What the benchmark measures: the figures (JSON field, unit, the issue's goal), how long
each case runs (``FULL``, ``QUICK``) and the per-round samples the medians come from."""
from __future__ import annotations

import math
import statistics
from collections.abc import Mapping
from dataclasses import dataclass, field

from trajstab_ros.app.processes import DomainRange

SCENARIO = "q2"
#: Where the benchmark takes its first ROS domain when neither --domain-id nor
#: $ROS_DOMAIN_ID is given (it uses that one and the next two).
BENCH_DOMAINS = DomainRange(201, 30)
REALTIME_RATE = 500.0  # Hz
EVENTS = "EventsExecutor"
SINGLE_THREADED = "SingleThreadedExecutor"
EXECUTORS = (EVENTS, SINGLE_THREADED)
CASES = ("monolithic", "floor", "inprocess", "recording", "live", "multiprocess", "realtime",
         "bag")


@dataclass(frozen=True)
class Metric:
    """One reported figure: JSON field name, unit, and the issue's goal (None: none)."""

    name: str
    unit: str
    goal: float | None = None
    higher_is_better: bool = True

    def meets(self, value: float) -> bool | None:
        if self.goal is None or not math.isfinite(value):
            return None
        return value >= self.goal if self.higher_is_better else value <= self.goal


METRICS: tuple[Metric, ...] = (
    Metric("monolithic_steps_per_s", "steps/s"),
    Metric("floor_steps_per_s", "steps/s"),
    Metric("lockstep_inprocess_steps_per_s", "steps/s", 3000.0),
    Metric("lockstep_multiprocess_steps_per_s", "steps/s", 1500.0),
    Metric("recording_overhead", "x", 1.15, higher_is_better=False),
    Metric("live_overhead", "x", 1.10, higher_is_better=False),
    Metric("realtime_latency_p99_ms", "ms", 2.0, higher_is_better=False),
    Metric("realtime_missed_deadline_ratio", "", 0.001, higher_is_better=False),
    Metric("bag_write_msgs_per_s", "msgs/s", 100_000.0),
    Metric("floor_over_inprocess", "x", 1.25, higher_is_better=False),
    Metric("monolithic_over_inprocess", "x"),
    # the nodes' own work no more than the middleware's, and the core loop's
    # speed-up against the baseline commit (bench.baseline; measured in the same round)
    Metric("inprocess_over_raw_floor", "x", 0.5),
    Metric("monolithic_speedup_vs_baseline", "x", 5.0),
)
METRIC_NAMES = tuple(metric.name for metric in METRICS)
#: Informational figures (EventsExecutor): the floor with serialized messages only (no
#: Python message objects: what a raw-CDR node design could approach), and the in-process
#: run with the recorder (tapped, and with DDS subscriptions only, as a recorder process).
INFO_METRICS: tuple[Metric, ...] = (
    Metric("floor_raw_steps_per_s", "steps/s"),
    Metric("monolithic_cpu_steps_per_s", "steps/s"),
    Metric("baseline_monolithic_cpu_steps_per_s", "steps/s"),
    Metric("floor_multiprocess_steps_per_s", "steps/s"),
    Metric("multiprocess_over_inprocess", "x"),
    Metric("recording_steps_per_s", "steps/s"),
    Metric("recording_dds_steps_per_s", "steps/s"),
    Metric("recording_dds_overhead", "x"),
    Metric("live_baseline_steps_per_s", "steps/s"),
    Metric("live_steps_per_s", "steps/s"),
    Metric("live_all_steps_per_s", "steps/s"),
    Metric("live_all_overhead", "x"),
    Metric("realtime_latency_median_ms", "ms"),
)
#: Figures measured per executor (in-process cases).
PER_EXECUTOR = ("floor_steps_per_s", "lockstep_inprocess_steps_per_s", "floor_over_inprocess")


@dataclass(frozen=True)
class Sizes:
    """How long each case runs. Step counts are lockstep steps (1 ms simulated each)."""

    monolithic_duration: float  # s simulated
    floor_steps: Mapping[str, int]  # per executor
    inprocess_steps: Mapping[str, int]  # per executor; recording uses the EventsExecutor's
    multiprocess_steps: int
    realtime_warmup: float  # s wall, before the measurement window
    realtime_window: float  # s wall
    bag_messages: int


FULL = Sizes(monolithic_duration=5.0,
             floor_steps={EVENTS: 6000, SINGLE_THREADED: 1500},
             inprocess_steps={EVENTS: 4000, SINGLE_THREADED: 1000},
             multiprocess_steps=4000, realtime_warmup=1.0, realtime_window=8.0,
             bag_messages=200_000)
QUICK = Sizes(monolithic_duration=0.2,
              floor_steps={EVENTS: 200, SINGLE_THREADED: 100},
              inprocess_steps={EVENTS: 200, SINGLE_THREADED: 100},
              multiprocess_steps=200, realtime_warmup=0.3, realtime_window=1.0,
              bag_messages=5_000)


@dataclass
class Samples:
    """Per-round values of every figure (key: metric name, or ``<executor>/<metric>``)."""

    values: dict[str, list[float]] = field(default_factory=dict)

    def add(self, key: str, value: float) -> None:
        self.values.setdefault(key, []).append(float(value))

    def last(self, key: str) -> float | None:
        series = self.values.get(key)
        return series[-1] if series else None

    def median(self, key: str) -> float:
        series = self.values.get(key)
        return statistics.median(series) if series else math.nan
