"""Lockstep pairing: join messages from several topics that answer the same state stamp.

Every controller answers each plant stamp t_k exactly once. Its inputs arrive on separate
topics in any order; ``StampPairer`` completes a set when every input slot holds a message
with the identical stamp (integer nanoseconds), and never completes the same or an older
stamp again (a redelivered latched sample is a duplicate, not a new step).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


@dataclass
class PairingStats:
    """Counters for diagnostics: completed sets, ignored stale/duplicate inputs, and
    incomplete sets given up because a newer stamp completed first or the buffer was full."""

    completed: int = 0
    stale: int = 0
    duplicate: int = 0
    abandoned: int = 0


class StampPairer:
    """Pairs inputs by identical stamp.

    ``slots`` name the inputs (e.g. ``("pose", "twist")``). ``add(slot, stamp_ns, msg)``
    returns ``{slot: msg}`` when that call completes the set for ``stamp_ns``, else None.
    At most ``max_pending`` incomplete stamps are buffered (oldest given up first).
    """

    def __init__(self, slots: Sequence[str], max_pending: int = 100) -> None:
        if not slots:
            raise ValueError("StampPairer needs at least one slot")
        self.slots: tuple[str, ...] = tuple(slots)
        self.max_pending = max_pending
        self.last_completed: int | None = None
        self.stats = PairingStats()
        self._pending: dict[int, dict[str, Any]] = {}

    def add(self, slot: str, stamp_ns: int, msg: Any) -> dict[str, Any] | None:
        """Store ``msg`` for ``slot`` at ``stamp_ns``; the complete set if this finishes it."""
        if slot not in self.slots:
            raise KeyError(f"unknown slot {slot!r}; expected one of {self.slots}")
        if self.last_completed is not None and stamp_ns <= self.last_completed:
            self.stats.stale += 1
            return None
        entry = self._pending.get(stamp_ns)
        if entry is None:
            if len(self._pending) >= self.max_pending:
                del self._pending[min(self._pending)]
                self.stats.abandoned += 1
            entry = self._pending[stamp_ns] = {}
        elif slot in entry:
            self.stats.duplicate += 1
            return None
        entry[slot] = msg
        if len(entry) < len(self.slots):
            return None
        # Complete: this stamp is answered; anything older can no longer be.
        del self._pending[stamp_ns]
        older = [stamp for stamp in self._pending if stamp < stamp_ns]
        for stamp in older:
            del self._pending[stamp]
        self.stats.abandoned += len(older)
        self.stats.completed += 1
        self.last_completed = stamp_ns
        return entry

    @property
    def pending(self) -> int:
        """Number of stamps with some but not all inputs."""
        return len(self._pending)

    def reset(self) -> None:
        """Forget all history (e.g. after the plant restarted at t = 0)."""
        self._pending.clear()
        self.last_completed = None
