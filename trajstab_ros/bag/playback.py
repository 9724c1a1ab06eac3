"""Playback timing of a bag, as ``ros2 bag play`` does it (pure, no clock, no ROS).

Bag time runs from ``start_ns`` = the bag's first log time + the start offset. A message
logged at ``t`` (ns) is due ``(t - start_ns) / rate`` seconds after playback starts;
messages logged before ``start_ns`` are skipped. With ``/clock`` publishing at ``clock_hz``
(wall), tick ``k`` is due ``k / clock_hz`` seconds after the start and carries bag time
``start_ns + k * rate / clock_hz`` seconds. A loop starts over from ``start_ns``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PlaybackSchedule:
    """Maps bag log times (ns) to wall offsets (s) from the start of one playback pass."""

    first_log_time_ns: int
    last_log_time_ns: int
    rate: float = 1.0
    start_offset_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0.0):
            raise ValueError(f"rate must be a positive number, not {self.rate}")
        if not (math.isfinite(self.start_offset_s) and self.start_offset_s >= 0.0):
            raise ValueError(f"start offset must be >= 0 s, not {self.start_offset_s}")
        if self.last_log_time_ns < self.first_log_time_ns:
            raise ValueError("last log time is before the first")

    @property
    def start_ns(self) -> int:
        """Bag time at which playback starts (ns)."""
        return self.first_log_time_ns + round(self.start_offset_s * 1e9)

    def includes(self, log_time_ns: int) -> bool:
        """Whether a message logged at this time is played (not before the start offset)."""
        return log_time_ns >= self.start_ns

    def due_offset(self, log_time_ns: int) -> float:
        """Wall seconds after the start of a pass at which this message is published."""
        return (log_time_ns - self.start_ns) / 1e9 / self.rate

    @property
    def pass_duration(self) -> float:
        """Wall seconds of one pass (the last message is due then)."""
        return max(0.0, self.due_offset(self.last_log_time_ns))

    def clock_tick(self, index: int, clock_hz: float) -> tuple[float, int]:
        """(wall offset s, bag time ns) of the ``index``-th /clock tick of a pass."""
        if not (math.isfinite(clock_hz) and clock_hz > 0.0):
            raise ValueError(f"clock rate must be a positive number of Hz, not {clock_hz}")
        offset = index / clock_hz
        return offset, self.start_ns + round(offset * self.rate * 1e9)
