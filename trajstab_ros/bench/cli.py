"""``trajstab bench`` (and ``python -m trajstab_ros.bench``): options, the run, the table
on stdout and the JSON file. Exit 0, 1 if a case could not run (or, with ``--check``, a
figure missed its goal), 2 for bad options."""
from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from trajstab_ros.app.command import Command
from trajstab_ros.app.processes import DomainError, check_domain, pick_domain
from trajstab_ros.bench.harness import BenchError
from trajstab_ros.bench.metrics import BENCH_DOMAINS, CASES, EXECUTORS
from trajstab_ros.bench.run import BenchOptions, run_benchmark
from trajstab_ros.bench.table import format_table, unmet_goals

DESCRIPTION = ("Benchmarks of the trajstab_ros graph: monolithic loop, middleware floor, "
               "in-process and multi-process lockstep, recording, realtime latency, bag "
               "writing. Prints a table of medians, writes JSON.")
EPILOG = f"cases: {', '.join(CASES)}; executors: {', '.join(EXECUTORS)}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The benchmark's options (``trajstab bench`` and ``python -m trajstab_ros.bench``)."""
    parser.add_argument("--repeats", type=_positive_int, default=None,
                        help="rounds; every case runs once per round (default 5, --quick 1)")
    parser.add_argument("--quick", action="store_true",
                        help="every case briefly, one round unless --repeats is given "
                             "(a smoke test, not a measurement)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench.json"),
                        help="JSON output file (default runs/bench.json)")
    parser.add_argument("--cases", type=_choices(CASES), default=CASES,
                        help="comma-separated subset of the cases (default: all)")
    parser.add_argument("--executors", type=_choices(EXECUTORS), default=EXECUTORS,
                        help="comma-separated executors for the in-process cases")
    parser.add_argument("--check", action="store_true",
                        help="exit 1, naming each, when a figure misses its goal")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS domain of the in-process cases (default $ROS_DOMAIN_ID or "
                             "one of 201..230); multi-process cases use the next two")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _choices(known: Sequence[str]) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        chosen = tuple(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
        unknown = [name for name in chosen if name not in known]
        if unknown or not chosen:
            raise argparse.ArgumentTypeError(
                f"unknown {', '.join(unknown) or '(empty)'}; choose from {', '.join(known)}")
        return chosen
    return parse


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m trajstab_ros.bench``: the options of ``trajstab bench``, then ``run``."""
    parser = argparse.ArgumentParser(prog="trajstab bench", description=DESCRIPTION,
                                     epilog=EPILOG)
    add_arguments(parser)
    return run(parser.parse_args(list(sys.argv[1:] if argv is None else argv)))


def run(args: argparse.Namespace) -> int:
    """The benchmark for parsed options; the exit code."""
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 5)
    try:
        try:
            domain_id = (pick_domain(BENCH_DOMAINS) if args.domain_id is None
                         else check_domain(args.domain_id))
        except DomainError as error:
            raise BenchError(str(error)) from None
        options = BenchOptions(repeats=repeats, quick=args.quick, cases=args.cases,
                               executors=args.executors, domain_id=domain_id, out=args.out)
        _check_writable(options.out)
        document = run_benchmark(options)
        options.out.write_text(json.dumps(document, indent=2) + "\n")
    except BenchError as error:
        print(f"trajstab bench: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("trajstab bench: interrupted", file=sys.stderr)
        return 130
    print(format_table(document))
    settings = document["settings"]
    before, after = settings["load_average_1min_before_after"]
    print(f"\n{settings['repeats']} round(s) in {settings['wall_s']:.0f} s on "
          f"{settings['cpu_count']} CPUs (load average {before:.1f} before, {after:.1f} "
          f"after); JSON: {options.out}")
    if args.check:
        unmet = unmet_goals(document)
        for line in unmet:
            print(f"trajstab bench: goal not met: {line}", file=sys.stderr)
        if unmet:
            return 1
    return 0


def _check_writable(path: Path) -> None:
    """Before the (minutes long) run: the JSON file can be written."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise BenchError(f"cannot write {path}: {error.strerror}") from None
    if path.is_dir() or not os.access(path.parent, os.W_OK) or \
            (path.exists() and not os.access(path, os.W_OK)):
        raise BenchError(f"cannot write {path}: not a writable file")


COMMAND = Command("bench", "benchmarks of the graph: rates and the ratios with goals",
                  add_arguments, run, description=DESCRIPTION, epilog=EPILOG)
