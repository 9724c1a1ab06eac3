"""Segment schedule: which path is active, switched by simulated time or by event.

Time switching as in the seed: with durations 60 and 20, φ1 is active for t < 60, φ2 for
t < 80, φ3 from t = 80 on. A segment's scheduled end is its entry time plus its duration, so
sampling does not shift the switch times (a time switch entered at 60 ends at exactly 80).
Event switching: leave when the position is within ``tolerance`` of the next segment's path,
distance ≈ |φ|/‖∇φ‖ (the larger of the two surfaces' distances for a space curve); the entry
time of the next segment is then the time of the sample that saw the event. Forward only.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trajstab_ros.core.paths import Path, PlanarPath


@dataclass(frozen=True)
class Segment:
    """One path of the sequence and when to leave it.

    ``switch`` is ``"time"`` (leave after ``duration`` s of simulated time on this segment;
    the seed: 60, 20, then the last segment forever) or ``"event"`` (leave when the state is
    within ``tolerance`` m of the next segment's path, distance ≈ |φ|/‖∇φ‖). The last
    segment is never left.
    """

    name: str
    path: Path
    switch: str = "time"
    duration: float = float("inf")
    tolerance: float = 0.05

    def __post_init__(self) -> None:
        if self.switch not in ("time", "event"):
            raise ValueError(f"segment '{self.name}': switch must be 'time' or 'event', "
                             f"got {self.switch!r}")
        if not self.duration >= 0.0 or not self.tolerance >= 0.0:
            raise ValueError(f"segment '{self.name}': duration and tolerance must be >= 0")


def _field_distance(phi, q: np.ndarray) -> float:
    value = float(phi.value(q))
    norm = float(np.linalg.norm(phi.gradient(q)))
    if value == 0.0:
        return 0.0
    if not (math.isfinite(value) and math.isfinite(norm)) or norm == 0.0:
        return math.inf  # no usable first-order distance here: never triggers a switch
    return abs(value) / norm


def path_distance(path: Path, position: Sequence[float] | np.ndarray) -> float:
    """First-order distance (m) from a position (world, m) to a path: |φ|/‖∇φ‖ for a planar
    curve (x, y only), the larger of the two surfaces' distances for a space curve."""
    q = np.asarray(position, dtype=float)
    if isinstance(path, PlanarPath):
        return _field_distance(path.phi, q[:2])
    return max(_field_distance(path.phi1, q[:3]), _field_distance(path.phi2, q[:3]))


class Schedule:
    """Stateful: ``update(t, position)`` returns the index of the active segment at time t
    (s) and position (m, world), switching forward only."""

    def __init__(self, segments: Sequence[Segment], start_time: float = 0.0) -> None:
        if not segments:
            raise ValueError("a schedule needs at least one segment")
        self._segments = tuple(segments)
        self._index = 0
        self._entry_time = float(start_time)

    @property
    def segments(self) -> tuple[Segment, ...]:
        return self._segments

    @property
    def index(self) -> int:
        """Index of the active segment."""
        return self._index

    @property
    def active(self) -> Segment:
        return self._segments[self._index]

    @property
    def entry_time(self) -> float:
        """Time (s) the active segment was entered (scheduled time for time switches)."""
        return self._entry_time

    def with_segments(self, segments: Sequence[Segment]) -> Schedule:
        """A schedule over new segments (same count, e.g. changed geometry or durations)
        in the same state: active index and entry time kept."""
        if len(segments) != len(self._segments):
            raise ValueError("with_segments needs the same number of segments")
        other = Schedule(segments, self._entry_time)
        other._index = self._index
        return other

    def update(self, t: float, position) -> int:
        """Advance as far as the switching rules allow at time t (s) and position (m)."""
        last = len(self._segments) - 1
        while self._index < last:
            segment = self._segments[self._index]
            if segment.switch == "time":
                end = self._entry_time + segment.duration
                if t < end:
                    break
                self._entry_time = end
            else:
                following = self._segments[self._index + 1]
                if path_distance(following.path, position) > segment.tolerance:
                    break
                self._entry_time = t
            self._index += 1
        return self._index
