"""How well a run tracked its path: per-segment metrics from time series (ROS-free).

Input is a ``Series``: one row per plant step t_k, as the topics carry it (plant/pose,
plant/twist, trajectory/error with x = φ1, y = φ2, z = ṡ_des − ṡ, the active segment from
trajectory/segment, the attitude target from attitude/setpoint), read from a bag by
``app.runbag``. Every metric is defined below and in ``Tolerances``; ``format_table`` prints
the definitions with the numbers.

Definitions (per segment, over the samples whose stamp lies in that segment):
- path error e = ‖(φ1, φ2)‖ (planar paths: |φ|), the seed's e, in the unit of φ;
- distance d ≈ √(φᵀ (G Gᵀ)⁻¹ φ), G = [∇φ1; ∇φ2] (planar: |φ|/‖∇φ‖), the distance in m
  to the path linearised at the sample (``linearized_distance``), when the path is known;
- settling time: the first time (from the segment start) after which the settling signal
  (d when known, else e) stays below its tolerance until the segment ends; ``None`` = never;
- "after settling" means from the settling time to the segment end, or the whole segment
  if it never settled (``settled`` says which);
- speed: mean ‖v‖ (m/s, world) after settling, and the mean speed error ṡ_des − ṡ;
- attitude error: the geodesic angle between the plant orientation and the target on
  attitude/setpoint (rad); the time it fell below ``attitude`` rad for good, or never.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from trajstab_ros.app.console import text_table


@dataclass(frozen=True)
class Tolerances:
    """Thresholds of the settling definitions.

    ``distance`` (m) applies when the distance to the path is known; ``path_error`` (unit
    of φ: m² on circles and cylinders, m on lines and planes) when it is not; ``attitude``
    (rad) for the attitude error."""

    distance: float = 0.01
    path_error: float = 0.01
    attitude: float = 1e-3


@dataclass(frozen=True)
class Series:
    """A run as time series, one row per plant step (all arrays share the first axis N).

    ``t`` (s); ``position`` (m, world) and ``velocity`` (m/s, world), shape (N, 3);
    ``error`` (N, 3): φ1, φ2, ṡ_des − ṡ as on trajectory/error; ``segment`` (N,) int
    indices into ``segment_names``; ``quaternion`` (N, 4) x, y, z, w body→world or None;
    ``target_quaternion`` (N, 4) the attitude target in force at each step, or None;
    ``distance`` (N,) m, distance to the active path linearised there, or None;
    ``angular_velocity`` (N, 3) rad/s, world, as on plant/twist, or None.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    error: np.ndarray
    segment: np.ndarray
    segment_names: tuple[str, ...]
    quaternion: np.ndarray | None = None
    target_quaternion: np.ndarray | None = None
    distance: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in ("position", "velocity", "error", "segment", "quaternion",
                     "target_quaternion", "distance", "angular_velocity"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ValueError(f"Series.{name} has {len(value)} rows, t has {n}")

    @property
    def path_error(self) -> np.ndarray:
        """e = ‖(φ1, φ2)‖ per sample."""
        return np.hypot(self.error[:, 0], self.error[:, 1])

    @property
    def speed(self) -> np.ndarray:
        """‖v‖ (m/s) per sample."""
        return np.linalg.norm(self.velocity, axis=1)

    @property
    def attitude_error(self) -> np.ndarray | None:
        """Geodesic angle (rad) between orientation and target per sample, or None."""
        if self.quaternion is None or self.target_quaternion is None:
            return None
        return quaternion_angle(self.quaternion, self.target_quaternion)


@dataclass(frozen=True)
class ReferenceCurve:
    """A reference path as a polyline: its segment's ``name`` and ``points`` (M, 3), m,
    world (from trajectory/markers; drawn dashed in the figures)."""

    name: str
    points: np.ndarray


@dataclass(frozen=True)
class SegmentMetrics:
    """Metrics of one segment (see the module docstring for the definitions)."""

    name: str
    start: float
    end: float
    samples: int
    settled: bool
    settling_time: float | None
    path_error_mean: float
    path_error_max: float
    distance_mean: float | None
    distance_max: float | None
    speed_mean: float
    speed_error_mean: float
    final_path_error: float
    attitude_error_final: float | None = None
    attitude_error_max: float | None = None
    attitude_settling_time: float | None = None


@dataclass(frozen=True)
class Report:
    """All segments of a run plus the tolerances used."""

    segments: tuple[SegmentMetrics, ...]
    tolerances: Tolerances
    settle_on: str  # "distance" or "path_error"
    duration: float
    samples: int

    def to_dict(self) -> dict:
        """JSON-ready (None for unavailable or never)."""
        return {
            "duration": self.duration,
            "samples": self.samples,
            "settle_on": self.settle_on,
            "tolerances": asdict(self.tolerances),
            "segments": [asdict(segment) for segment in self.segments],
        }


# ---------------------------------------------------------------- geometry helpers

def quaternion_angle(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad, in [0, π]) between rotations given as quaternions x, y, z, w.

    Vectorised over rows; computed as 2·atan2(‖vec(q_a⁻¹ q_b)‖, |w|), accurate near 0."""
    a = np.atleast_2d(np.asarray(q_a, dtype=float))
    b = np.atleast_2d(np.asarray(q_b, dtype=float))
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    av, aw = -a[:, :3], a[:, 3:4]  # conjugate of a
    bv, bw = b[:, :3], b[:, 3:4]
    w = aw[:, 0] * bw[:, 0] - np.sum(av * bv, axis=1)
    v = aw * bv + bw * av + np.cross(av, bv)
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=1), np.abs(w))


def linearized_distance(phi: np.ndarray, gradients: np.ndarray) -> np.ndarray:
    """Distance (m) to the path linearised at each sample: the length of the smallest step
    that zeroes every φ to first order.

    ``phi`` (N, k) field values and ``gradients`` (N, k, dim) their gradients, k = 1 for a
    planar path (|φ|/‖∇φ‖) and 2 for a space curve (√(φᵀ (G Gᵀ)⁻¹ φ): the distance to the
    line where the two tangent planes meet). Where G Gᵀ is singular the distance is inf
    (the linearised path does not exist there). Not ``core.schedule.path_distance``, which
    takes the larger of the two surfaces' own distances (a lower bound of this one) to
    decide an event switch."""
    phi = np.asarray(phi, dtype=float)
    gradients = np.asarray(gradients, dtype=float)
    gram = np.einsum("nid,njd->nij", gradients, gradients)
    out = np.full(len(phi), np.inf)
    det = np.linalg.det(gram)
    scale = np.einsum("nii->n", gram) ** gram.shape[1]
    ok = det > 1e-12 * np.maximum(scale, 1e-300)
    if np.any(ok):
        solved = np.linalg.solve(gram[ok], phi[ok][..., None])[..., 0]
        out[ok] = np.sqrt(np.maximum(np.sum(phi[ok] * solved, axis=1), 0.0))
    return out


# ---------------------------------------------------------------- metrics

def settling_index(signal: np.ndarray, tolerance: float) -> int | None:
    """Index of the first sample after which ``signal`` stays < ``tolerance`` to the end;
    None if the last sample is not below it (never settled)."""
    above = np.flatnonzero(~(np.asarray(signal) < tolerance))
    if len(above) == 0:
        return 0
    last = int(above[-1])
    return None if last == len(signal) - 1 else last + 1


def _settling_time(t: np.ndarray, signal: np.ndarray, tolerance: float) -> float | None:
    index = settling_index(signal, tolerance)
    return None if index is None else float(t[index] - t[0])


def analyse(series: Series, tolerances: Tolerances | None = None) -> Report:
    """Per-segment metrics of ``series``, in the order the segments became active."""
    tolerances = tolerances or Tolerances()
    if len(series.t) == 0:
        raise ValueError("no samples to analyse")
    settle_on = "distance" if series.distance is not None else "path_error"
    path_error = series.path_error
    speed = series.speed
    attitude = series.attitude_error
    segments: list[SegmentMetrics] = []
    for index in _segment_order(series.segment):
        rows = np.flatnonzero(series.segment == index)
        t = series.t[rows]
        e = path_error[rows]
        d = None if series.distance is None else series.distance[rows]
        if d is not None:
            settle = settling_index(d, tolerances.distance)
        else:
            settle = settling_index(e, tolerances.path_error)
        window = slice(settle if settle is not None else 0, None)
        attitude_fields = {}
        if attitude is not None:
            a = attitude[rows]
            attitude_fields = dict(
                attitude_error_final=float(a[-1]),
                attitude_error_max=float(np.max(a)),
                attitude_settling_time=_settling_time(t, a, tolerances.attitude),
            )
        segments.append(SegmentMetrics(
            name=series.segment_names[index],
            start=float(t[0]),
            end=float(t[-1]),
            samples=len(rows),
            settled=settle is not None,
            settling_time=None if settle is None else float(t[settle] - t[0]),
            path_error_mean=float(np.mean(e[window])),
            path_error_max=float(np.max(e[window])),
            distance_mean=None if d is None else float(np.mean(d[window])),
            distance_max=None if d is None else float(np.max(d[window])),
            speed_mean=float(np.mean(speed[rows][window])),
            speed_error_mean=float(np.mean(series.error[rows, 2][window])),
            final_path_error=float(e[-1]),
            **attitude_fields,
        ))
    return Report(segments=tuple(segments), tolerances=tolerances, settle_on=settle_on,
                  duration=float(series.t[-1] - series.t[0]), samples=len(series.t))


def _segment_order(segment: np.ndarray) -> list[int]:
    """Segment indices in order of first appearance."""
    _, first = np.unique(segment, return_index=True)
    return [int(segment[i]) for i in sorted(first)]


# ---------------------------------------------------------------- table

def _fmt(value: float | None, spec: str = ".3g", never: str = "—") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return never
    return format(value, spec)


def format_table(report: Report) -> str:
    """The report as a text table (one row per segment), followed by the definitions
    used."""
    has_distance = report.settle_on == "distance"
    has_attitude = any(s.attitude_error_final is not None for s in report.segments)
    columns: list[tuple[str, Sequence[str]]] = [
        ("segment", [s.name for s in report.segments]),
        ("t [s]", [f"{s.start:.3g}–{s.end:.4g}" for s in report.segments]),
        ("settle [s]", [_fmt(s.settling_time, ".3f", "never") for s in report.segments]),
        ("mean e", [_fmt(s.path_error_mean) for s in report.segments]),
        ("max e", [_fmt(s.path_error_max) for s in report.segments]),
    ]
    if has_distance:
        columns += [
            ("mean d [m]", [_fmt(s.distance_mean) for s in report.segments]),
            ("max d [m]", [_fmt(s.distance_max) for s in report.segments]),
        ]
    columns += [
        ("mean |v| [m/s]", [_fmt(s.speed_mean, ".4g") for s in report.segments]),
        ("mean ṡ_des-ṡ", [_fmt(s.speed_error_mean) for s in report.segments]),
    ]
    if has_attitude:
        columns += [
            ("att. final [rad]", [_fmt(s.attitude_error_final) for s in report.segments]),
            (f"att.<{report.tolerances.attitude:g} at [s]",
             [_fmt(s.attitude_settling_time, ".3f", "never") for s in report.segments]),
        ]
    rows = zip(*(cells for _, cells in columns), strict=True)
    lines = [text_table([title for title, _ in columns], rows)]
    tol = report.tolerances
    if has_distance:
        settle = f"distance to the path d < {tol.distance:g} m"
    else:
        settle = f"path error e < {tol.path_error:g} (unit of φ; path geometry unknown)"
    lines += [
        "",
        "e = |(φ1, φ2)| (the seed's e, unit of φ)"
        + ("; d = first-order distance to the path" if has_distance else ""),
        f"settle: first time (from segment start) after which {settle} for the rest of the "
        "segment; mean/max/speed are taken after settling (whole segment if never settled)",
    ]
    if has_attitude:
        lines.append(f"att.: geodesic angle to attitude/setpoint; '<{tol.attitude:g} at' = first "
                     "time after which it stays below that")
    return "\n".join(lines)
