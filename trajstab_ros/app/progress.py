"""The status line of ``trajstab run`` (rich): simulated time of the duration, real-time
factor, path error."""
from __future__ import annotations

import math
import time

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn

from trajstab_ros.app.console import status_console


class RunProgress:
    """Progress of one run on stderr.

    On a terminal: a rich progress bar, redrawn in place at most every ``period`` wall s.
    In a pipe or a log (rich draws a live bar only on a terminal): the same columns as one
    plain line every ``log_period`` wall s, so logs stay short. A forced update (start,
    end) is always shown, unless it repeats the line before."""

    def __init__(self, duration: float, console: Console | None = None,
                 period: float = 0.25, log_period: float = 5.0) -> None:
        self.duration = duration  # s simulated
        self.console = console if console is not None else status_console()
        self.live = self.console.is_terminal
        self.period = period if self.live else log_period  # wall s between lines
        self.sim_time = 0.0  # the latest simulated time reported (s)
        self._start = time.monotonic()
        self._last = -math.inf
        self._last_shown: tuple[float, float | None] | None = None
        self._bar = Progress(
            TextColumn("[{task.percentage:>3.0f}%]", markup=False),
            BarColumn(bar_width=20),
            TextColumn("t = {task.completed:7.2f} / {task.total:g} s", markup=False),
            TextColumn("RTF {task.fields[rtf]:5.2f}", markup=False),
            TextColumn("path error {task.fields[error]}", markup=False),
            console=self.console, auto_refresh=False)
        self._task = self._bar.add_task("run", total=duration or None, rtf=0.0, error="—")

    def update(self, sim_time: float, path_error: float | None, force: bool = False) -> None:
        """Report simulated time (s) and path error ‖(φ1, φ2)‖ (None: none yet); shown if
        ``period`` passed since the last line, or ``force``."""
        self.sim_time = sim_time
        now = time.monotonic()
        if not force and now - self._last < self.period:
            return
        if force and (sim_time, path_error) == self._last_shown:
            return
        self._last, self._last_shown = now, (sim_time, path_error)
        wall = now - self._start
        error = "—" if path_error is None or not math.isfinite(path_error) else \
            f"{path_error:.3g}"
        self._bar.update(self._task, completed=min(sim_time, self.duration or sim_time),
                         rtf=sim_time / wall if wall > 0 else 0.0, error=error)
        if self.live:
            self._bar.start()  # (no-op once started)
            self._bar.refresh()
        else:
            self.console.print(self._bar.make_tasks_table(self._bar.tasks), soft_wrap=True)

    def done(self) -> None:
        """End the live bar, leaving its last state on screen (idempotent)."""
        if self.live:
            self._bar.stop()
