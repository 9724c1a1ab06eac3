"""Segment schedule: which path is active, switched by simulated time or by event."""
from __future__ import annotations

from dataclasses import dataclass

from trajstab_ros.core.paths import Path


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


class Schedule:
    """Stateful: ``update(t, position)`` returns the index of the active segment at time t
    (s) and position (m, world), switching forward only."""

    def __init__(self, segments: list[Segment]) -> None:
        raise NotImplementedError

    def update(self, t: float, position) -> int:
        raise NotImplementedError
