"""The ``trajstab`` subcommands, one registry: the ``trajstab.commands`` entry-point group.

Each command is a ``Command`` declared beside the code that runs it and listed once, in
setup.py's ``trajstab.commands`` group (``name = module:ATTRIBUTE``). ``app.cli`` builds
its parser from the group, so a package layer above ``app`` (``bench``) adds its command
without ``app`` importing it. Example::

    REPORT = Command("report", "tracking metrics of a bag", add_report_arguments, cmd_report)
"""
from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["GROUP", "Command", "CommandError", "commands"]

#: The entry-point group that lists every subcommand.
GROUP = "trajstab.commands"


@dataclass(frozen=True)
class Command:
    """One subcommand: its ``name``, the one-line ``help`` of ``trajstab --help``, the
    ``description`` and ``epilog`` of its own ``--help``, ``add_arguments(parser)`` and
    ``run(args)``, which returns the exit code (or raises ``app.errors.CliError``)."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    description: str = ""
    epilog: str = ""


class CommandError(RuntimeError):
    """The installed package lists no commands, or an entry is not a ``Command``."""


def commands() -> list[Command]:
    """Every registered command, by name."""
    from importlib.metadata import entry_points

    found: list[Command] = []
    seen: set[str] = set()
    for entry in entry_points(group=GROUP):
        if entry.name in seen:  # the same package on the path twice (a colcon overlay)
            continue
        seen.add(entry.name)
        command = entry.load()
        if not isinstance(command, Command) or command.name != entry.name:
            raise CommandError(f"entry point {entry.name} = {entry.value} is not the "
                               f"Command {entry.name!r}")
        found.append(command)
    found.sort(key=lambda command: command.name)
    if not found:
        raise CommandError(f"no {GROUP} entry points: is trajstab_ros installed "
                           "(pip install -e ., or colcon build)?")
    return found
