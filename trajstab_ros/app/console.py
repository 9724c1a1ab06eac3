"""Text output of the application with ``rich``: plain-text tables for reports and the
console that status lines go to (stderr, so that stdout stays the report)."""
from __future__ import annotations

import io
from collections.abc import Iterable, Sequence

from rich import box
from rich.console import Console
from rich.table import Table
from rich.text import Text


def status_console() -> Console:
    """A rich Console on stderr; rich finds out whether stderr is a terminal (styles and
    in-place updates) or a pipe or file (plain text)."""
    return Console(stderr=True, highlight=False)


def text_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """``rows`` under ``header`` as plain text: each column as wide as its widest cell, two
    spaces apart, a rule under the header. Rendered without colour or markup (cells are
    taken literally, ``[m/s]`` included), so it reads the same in a terminal, a pipe or a
    log."""
    table = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, padding=(0, 1, 0, 0))
    for title in header:
        table.add_column(Text(title), no_wrap=True)
    for row in rows:
        table.add_row(*(Text(cell) for cell in row))
    # Wide enough never to wrap: the table is as wide as its columns, not the console.
    console = Console(file=io.StringIO(), width=10_000, color_system=None,
                      force_terminal=False, legacy_windows=False)
    console.print(table)
    return "\n".join(line.rstrip() for line in console.file.getvalue().splitlines())
