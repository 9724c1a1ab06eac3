"""``trajstab compare BAG_A BAG_B``: two runs side by side.

- the per-segment metrics of both (``analysis.analyse``), with B − A;
- the parameters whose values differ, from the bags' run records;
- per chain topic (``contract.topics.STEP_TOPICS``), the largest absolute difference of
  the decoded data (``contract.codec``: every float the message carries, position and
  quaternion, force and torque ...) at the stamps both bags hold, and where it occurs;
- the seed's figures with both runs overlaid (``plot.make_figures`` with two runs).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trajstab_ros.app.analysis import Report, SegmentMetrics, analyse
from trajstab_ros.app.console import text_table
from trajstab_ros.app.errors import CliError
from trajstab_ros.app.report import jsonable, read_bag
from trajstab_ros.app.runbag import RunBag

#: The metrics compared, in table order: (field of SegmentMetrics, label).
METRICS = (
    ("settling_time", "settle [s]"),
    ("path_error_mean", "mean e"),
    ("path_error_max", "max e"),
    ("distance_mean", "mean d [m]"),
    ("distance_max", "max d [m]"),
    ("speed_mean", "mean |v| [m/s]"),
    ("speed_error_mean", "mean ṡ_des-ṡ"),
    ("final_path_error", "final e"),
    ("attitude_error_final", "att. final [rad]"),
    ("attitude_settling_time", "att. settle [s]"),
)


#: Metrics whose None means "never" (shown), not "not measured" (left out).
_NEVER = frozenset({"settling_time"})


@dataclass(frozen=True)
class TopicDifference:
    """A chain topic in both bags: ``common`` stamps, the largest |A − B| over them and
    over every value the message carries (None without a common stamp), the time (s) of
    the first stamp where it occurs, and the stamps only one bag has."""

    topic: str
    common: int
    max_abs: float | None
    at: float | None
    only_a: int
    only_b: int


@dataclass(frozen=True)
class Comparison:
    """Everything ``trajstab compare`` shows."""

    labels: tuple[str, str]
    bags: tuple[RunBag, RunBag]
    reports: tuple[Report, Report]
    parameters: list[tuple[str, Any, Any]]  # (node.name, A, B) where they differ
    topics: list[TopicDifference]


def run_label(path: Path) -> str:
    """A run's name: its output directory for ``DIR/bag``, else the bag's name."""
    path = Path(path)
    if path.name == "metadata.yaml":
        path = path.parent
    return path.parent.name if path.name == "bag" and path.parent.name else path.stem


def parameter_differences(a: RunBag, b: RunBag) -> list[tuple[str, Any, Any]]:
    """(node.parameter, A's value, B's value) wherever the records differ (None: absent)."""
    pa, pb = a.parameters or {}, b.parameters or {}
    out = []
    for node in sorted(set(pa) | set(pb)):
        va, vb = pa.get(node) or {}, pb.get(node) or {}
        for name in sorted(set(va) | set(vb)):
            if va.get(name) != vb.get(name):
                out.append((f"{node}.{name}", va.get(name), vb.get(name)))
    return out


def topic_differences(a: RunBag, b: RunBag) -> list[TopicDifference]:
    """Per chain topic in both bags, the largest data difference at common stamps."""
    from trajstab_ros.bag import BagReader
    from trajstab_ros.contract import codec
    from trajstab_ros.contract.topics import STEP_TOPICS

    def decoded(bag: RunBag) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        reader = BagReader(bag.path)
        names = {topic.resolved(bag.namespace or "/"): topic for topic in STEP_TOPICS}
        raw: dict[str, list[bytes]] = {topic.name: [] for topic in STEP_TOPICS}
        for message in reader.messages([n for n in names if n in reader.topics]):
            raw[names[message.topic].name].append(message.data)
        result = {}
        for topic in STEP_TOPICS:
            if raw[topic.name]:
                stamps, values = codec.decode_many(topic, raw[topic.name])
                stamps, first = np.unique(stamps, return_index=True)
                result[topic.name] = (stamps, np.asarray(values, dtype=float)[first])
        return result

    da, db = decoded(a), decoded(b)
    out = []
    for topic in STEP_TOPICS:
        if topic.name not in da or topic.name not in db:
            continue
        (ta, va), (tb, vb) = da[topic.name], db[topic.name]
        common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
        max_abs = at = None
        if len(common):
            with np.errstate(invalid="ignore"):
                per_stamp = np.max(np.abs(va[ia] - vb[ib]), axis=1)
            k = int(np.nanargmax(per_stamp)) if np.any(np.isfinite(per_stamp)) else 0
            max_abs, at = float(per_stamp[k]), float(common[k]) * 1e-9
        out.append(TopicDifference(topic.name, len(common), max_abs, at,
                                   len(ta) - len(common), len(tb) - len(common)))
    return out


def compare(path_a: Path, path_b: Path) -> Comparison:
    """Read, analyse and compare the two bags (CliError with one line if one is not a
    run)."""
    bags = (read_bag(Path(path_a)), read_bag(Path(path_b)))
    labels = [run_label(path_a), run_label(path_b)]
    if labels[0] == labels[1]:
        labels = [f"{labels[0]} (A)", f"{labels[1]} (B)"]
    return Comparison(tuple(labels), bags, (analyse(bags[0].series), analyse(bags[1].series)),
                      parameter_differences(*bags), topic_differences(*bags))


# ---------------------------------------------------------------- output

def _cell(value: Any, metric: str = "") -> str:
    if value is None:
        return "never" if metric in _NEVER or metric == "attitude_settling_time" else "—"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return str(value)


def _segments(comparison: Comparison) -> list[tuple[str, SegmentMetrics | None,
                                                    SegmentMetrics | None]]:
    """(name, A's metrics, B's) per segment, in A's order, then those only B has."""
    a = {s.name: s for s in comparison.reports[0].segments}
    b = {s.name: s for s in comparison.reports[1].segments}
    names = [*a, *(n for n in b if n not in a)]
    return [(name, a.get(name), b.get(name)) for name in names]


def _metric_rows(comparison: Comparison) -> list[dict[str, Any]]:
    rows = []
    for name, sa, sb in _segments(comparison):
        for field, label in METRICS:
            va = None if sa is None else getattr(sa, field)
            vb = None if sb is None else getattr(sb, field)
            if va is None and vb is None and field not in _NEVER:
                continue  # not measured in either run (no path geometry, no attitude)
            delta = (vb - va) if isinstance(va, float) and isinstance(vb, float) else None
            rows.append({"segment": name, "metric": field, "label": label, "a": va, "b": vb,
                         "b_minus_a": delta})
    return rows


def format_comparison(comparison: Comparison) -> str:
    """The three tables (metrics, parameters, topics) as text."""
    la, lb = comparison.labels
    lines = [f"A = {la}: {comparison.bags[0].path}", f"B = {lb}: {comparison.bags[1].path}",
             ""]
    lines.append(text_table(
        ["segment", "metric", f"A {la}", f"B {lb}", "B − A"],
        [[row["segment"], row["label"], _cell(row["a"], row["metric"]),
          _cell(row["b"], row["metric"]), _cell(row["b_minus_a"])]
         for row in _metric_rows(comparison)]))
    lines.append("")
    if comparison.parameters:
        lines.append(text_table(["parameter", f"A {la}", f"B {lb}"],
                                [[name, _cell(va), _cell(vb)]
                                 for name, va, vb in comparison.parameters]))
    else:
        lines.append("parameters: the same (or not recorded)")
    lines.append("")
    lines.append(text_table(
        ["topic", "common stamps", "max |A − B|", "at t [s]", "only A", "only B"],
        [[t.topic, str(t.common), _cell(t.max_abs), _cell(t.at), str(t.only_a),
          str(t.only_b)] for t in comparison.topics]))
    lines.append("")
    lines.append("max |A − B|: the largest absolute difference of any value the message "
                 "carries (SI units of the topic), over the stamps both bags hold")
    return "\n".join(lines)


def comparison_dict(comparison: Comparison) -> dict[str, Any]:
    """The JSON of ``trajstab compare --json``."""
    runs = []
    for label, bag in zip(comparison.labels, comparison.bags, strict=True):
        info = bag.info or {}
        runs.append({"label": label, "bag": str(bag.path), "scenario": info.get("scenario"),
                     "engine": info.get("engine"), "source": info.get("source")})
    return jsonable({
        "a": runs[0], "b": runs[1],
        "metrics": _metric_rows(comparison),
        "parameters": [{"name": n, "a": va, "b": vb} for n, va, vb in comparison.parameters],
        "topics": [asdict(t) for t in comparison.topics],
    })


def comparison_figures(comparison: Comparison, out: Path) -> list[Path]:
    """The seed's figures with both runs overlaid, into ``out``."""
    from trajstab_ros.app.plot import make_figures

    la, lb = comparison.labels
    try:
        return make_figures(list(zip(comparison.labels, comparison.bags, strict=True)), out,
                            f"{la} vs {lb}")
    except OSError as error:
        raise CliError(f"cannot write figures to {out}: {error.strerror}") from None
