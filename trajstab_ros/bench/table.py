"""The printed result of ``trajstab bench``: one row per figure with the median, the range
over the rounds and the issue's goal (rich, plain text)."""
from __future__ import annotations

import statistics
from collections.abc import Mapping
from typing import Any

from trajstab_ros.app.console import text_table
from trajstab_ros.bench.metrics import EVENTS, INFO_METRICS, METRICS, PER_EXECUTOR, Metric

HEADER = ("figure", "median", "min .. max", "n", "goal", "met")


def format_table(document: Mapping[str, Any]) -> str:
    """Medians, min..max over the rounds, and the issue's goals, of a benchmark document."""
    samples = document.get("samples", {})
    rows: list[tuple[str, ...]] = []

    def row(label: str, metric: Metric, key: str) -> None:
        series = samples.get(key, [])
        if not series:
            return
        median = statistics.median(series)
        met = metric.meets(median)
        goal = "" if metric.goal is None else \
            f"{'>=' if metric.higher_is_better else '<='} {_fmt(metric.goal)}"
        rows.append((label, f"{_fmt(median)} {metric.unit}".strip(),
                     f"{_fmt(min(series))} .. {_fmt(max(series))}", str(len(series)), goal,
                     "" if met is None else ("yes" if met else "NO")))

    for metric in METRICS:
        key = f"{EVENTS}/{metric.name}" if metric.name in PER_EXECUTOR else metric.name
        row(metric.name, metric, key)
    for metric in INFO_METRICS:
        row(f"({metric.name})", metric, metric.name)
    for executor in document.get("executors", {}):
        for metric in METRICS:
            if metric.name in PER_EXECUTOR:
                row(f"  {executor}: {metric.name}", metric, f"{executor}/{metric.name}")
    table = text_table(HEADER, rows)
    baseline = document.get("settings", {}).get("baseline", {})
    if baseline.get("source") == "absent":
        table += f"\nmonolithic_speedup_vs_baseline: {baseline['why']}"
    return table


def unmet_goals(document: Mapping[str, Any]) -> list[str]:
    """One line per goal this run did not meet (``trajstab bench --check``): a ratio with a
    goal below it, or a goal figure that ran without its denominator (the speed-up with no
    baseline measured in this run)."""
    unmet = []
    for metric in METRICS:
        value = document.get(metric.name)
        if value is not None and metric.meets(value) is False:
            unit = f" {metric.unit}" if metric.unit else ""
            unmet.append(f"{metric.name} = {_fmt(value)}{unit}, goal "
                         f"{'>=' if metric.higher_is_better else '<='} {_fmt(metric.goal)}")
    settings = document.get("settings", {})
    if "monolithic" in settings.get("cases", ()) and \
            settings.get("baseline", {}).get("source") == "absent":
        unmet.append(f"monolithic_speedup_vs_baseline {settings['baseline']['why']}")
    return unmet


def _fmt(value: float) -> str:
    if abs(value) >= 1000:
        return f"{value:,.0f}"
    if value == 0 or abs(value) >= 1e-3:
        return f"{value:.4g}"
    return f"{value:.3g}"
