"""The ``trajstab`` command: run a scenario and record it, report and plot a bag, benchmark.

    trajstab run q2 --out runs/q2          # the ROS graph in one process, lockstep, recorded
    trajstab run q1 --engine reference     # the core's discrete loop, same bag topics
    trajstab report runs/q2/bag [--json]   # per-segment tracking metrics of any bag
    trajstab plot runs/q2/bag --out figs   # the seed's figures from a bag
    trajstab bench                         # the benchmark (trajstab_ros.bench)

Exit codes (``app.errors``): 0 success; 1 a runtime failure (unwritable output, damaged bag
or a bag without our topics, the run diverged); 2 a usage error (unknown scenario, unknown
or invalid parameter, bad option, missing file); 130 interrupted (Ctrl-C), 143 terminated
(SIGTERM), the bag then finalised up to there. Errors are one line on stderr.

This module parses the command line and puts the parts together: ``overrides`` (what to
run), ``engines`` (how), ``rundir`` (where to), ``runbag``/``report``/``analysis`` (what the
bag says), ``plot`` (the figures).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from trajstab_ros.app.errors import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RUNTIME,
    EXIT_TERMINATED,
    EXIT_USAGE,
    CliError,
)

__all__ = ["EXIT_INTERRUPTED", "EXIT_OK", "EXIT_RUNTIME", "EXIT_TERMINATED", "EXIT_USAGE",
           "build_parser", "main"]

PROGRAM = "trajstab"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) instead of usage + error."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def _port(text: str) -> int:
    """A TCP port for --live (0 = any free one)."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} is not in 0..65535")
    return port


# ---------------------------------------------------------------- commands

def cmd_run(args: argparse.Namespace) -> int:
    from trajstab_ros.app.analysis import analyse, format_table
    from trajstab_ros.app.engines import ENGINES, Terminated, signals_as_interrupts
    from trajstab_ros.app.overrides import build_setup
    from trajstab_ros.app.plot import make_figures
    from trajstab_ros.app.progress import RunProgress
    from trajstab_ros.app.report import divergence, jsonable, read_bag, report_dict
    from trajstab_ros.app.runbag import RUN_INFO_KEY
    from trajstab_ros.app.rundir import BAG_DIR, prepare_output, write_summary

    if args.live is not None and args.engine != "ros":
        raise CliError("--live needs --engine ros (the reference engine has no topics to "
                       "serve while it runs)", EXIT_USAGE)
    setup = build_setup(args.scenario, args.params, args.parameter or (), args.duration,
                        args.rate)
    out = Path(args.out) if args.out else Path("runs") / setup.name
    bag = prepare_output(out)
    info = {"scenario": setup.name, "engine": args.engine,
            "parameters": jsonable(setup.parameters)}
    custom_data = {RUN_INFO_KEY: json.dumps(info, sort_keys=True)}
    plant = setup.loop.plant
    print(f"{PROGRAM} run {setup.name}: engine {args.engine}, {plant.duration:g} s simulated "
          f"at dt = {plant.dt:g} s ({plant.steps} steps) -> {out}", file=sys.stderr)
    progress = RunProgress(plant.duration)
    started = time.monotonic()
    try:
        with signals_as_interrupts():
            live = {} if args.live is None else {"live": args.live}
            result = ENGINES[args.engine](setup, bag, custom_data, progress, args.verbose,
                                          **live)
    except KeyboardInterrupt as interrupt:
        code = EXIT_TERMINATED if isinstance(interrupt, Terminated) else EXIT_INTERRUPTED
        kept = f"; {bag} holds the run up to there" if bag.exists() else ""
        raise CliError(f"{'terminated' if code == EXIT_TERMINATED else 'interrupted'} at "
                       f"t = {progress.sim_time:g} s{kept}", code) from None
    finally:
        progress.done()
    loop_wall = result.wall
    run_wall = time.monotonic() - started
    run_bag = read_bag(bag)
    failure = result.failure or divergence(run_bag.series, plant.envelope)
    report = analyse(run_bag.series)
    figures = make_figures(run_bag, out, f"{setup.name} ({args.engine})")
    total_wall = time.monotonic() - started
    simulated = float(run_bag.series.t[-1] - run_bag.series.t[0])
    rtf = simulated / loop_wall if loop_wall > 0 else None
    summary = write_summary(out, {
        "scenario": setup.name,
        "engine": args.engine,
        "duration": plant.duration,
        "simulated": simulated,
        "dt": plant.dt,
        "steps": plant.steps,
        "wall_time": {"loop": loop_wall, "run_and_record": run_wall, "total": total_wall},
        "real_time_factor": rtf,
        "failure": failure,
        "bag": BAG_DIR,
        "figures": [f.name for f in figures],
        "parameters": info["parameters"],
        "metrics": {**report_dict(run_bag, report), "bag": BAG_DIR},
    })
    print(format_table(report))
    print(f"\n{simulated:g} s simulated in {loop_wall:.2f} s wall (real-time factor "
          f"{rtf or math.inf:.2f}); {total_wall:.1f} s in all with recording, analysis and "
          "figures.")
    print(f"bag: {bag}\nfigures: {', '.join(str(out / f.name) for f in figures)}\n"
          f"summary: {summary}")
    if failure is not None:
        raise CliError(f"{failure}; the bag, figures and summary show the run up to there")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from trajstab_ros.app.analysis import analyse, format_table
    from trajstab_ros.app.report import bag_title, read_bag, report_dict

    run_bag = read_bag(Path(args.bag))
    report = analyse(run_bag.series)
    if args.json:
        print(json.dumps(report_dict(run_bag, report), indent=2))
    else:
        print(f"{bag_title(run_bag)}: {len(run_bag.series.t)} samples, "
              f"t = {run_bag.series.t[0]:g}..{run_bag.series.t[-1]:g} s")
        print(format_table(report))
    return EXIT_OK


def cmd_plot(args: argparse.Namespace) -> int:
    from trajstab_ros.app.plot import make_figures
    from trajstab_ros.app.report import bag_title, read_bag

    bag_path = Path(args.bag)
    run_bag = read_bag(bag_path)
    out = Path(args.out) if args.out else bag_path.parent
    for figure in make_figures(run_bag, out, bag_title(run_bag)):
        print(figure)
    return EXIT_OK


def cmd_bench(bench_args: Sequence[str]) -> int:
    """``trajstab bench ARGS``: ``trajstab_ros.bench.main(ARGS)`` (the benchmark owns its
    options, --help included)."""
    import importlib

    try:
        # import_module looks in sys.modules first (`import a.b as c` takes the package
        # attribute instead, which a test's stand-in module would not replace)
        bench = importlib.import_module("trajstab_ros.bench")
    except ModuleNotFoundError as error:
        if error.name not in ("trajstab_ros.bench",):
            raise
        raise CliError("the benchmark is not installed (no module trajstab_ros.bench)",
                       EXIT_USAGE) from None
    return int(bench.main(list(bench_args)) or 0)


# ---------------------------------------------------------------- parser and main

def build_parser() -> argparse.ArgumentParser:
    from trajstab_ros.app.engines import ENGINES
    from trajstab_ros.core.scenarios import SCENARIOS

    parser = _Parser(prog=PROGRAM, description=(
        "Run the seed's trajectory-stabilisation scenarios through the ROS 2 graph, record "
        "them as rosbag2 MCAP bags, report how well they tracked and draw the figures."),
        epilog="Exit codes: 0 ok, 1 runtime failure, 2 usage error, 130 interrupted, "
               "143 terminated.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    run = sub.add_parser("run", help="run a scenario, record it, report and plot it",
                         description=(
        "Run SCENARIO (a preset or a ROS parameter file) in lockstep and write into DIR: "
        "the bag (DIR/bag), the figures (DIR/*.png) and DIR/summary.json."),
        epilog="Examples: trajstab run q2 --out runs/q2 | trajstab run q1 --duration 100 "
               "-p speed:=5 | trajstab run q3 --engine reference -p attitude_controller."
               "k_w:=5")
    run.add_argument("scenario", metavar="SCENARIO",
                     help=f"one of {', '.join(SCENARIOS)} or a parameter file (.yaml)")
    run.add_argument("--out", metavar="DIR", help="output directory (default runs/SCENARIO)")
    run.add_argument("--duration", type=float, metavar="S",
                     help="simulated seconds (default: the scenario's)")
    run.add_argument("--rate", type=float, metavar="HZ",
                     help="control/plant rate: the plant's dt = 1/HZ (default: scenario's)")
    run.add_argument("--engine", choices=tuple(ENGINES), default="ros",
                     help="ros: the four nodes + recorder in one process (default); "
                          "reference: the core's discrete loop, same bag topics")
    run.add_argument("--params", metavar="FILE",
                     help="a ROS parameter file merged over the scenario")
    run.add_argument("-p", dest="parameter", action="append", metavar="[NODE.]NAME:=VALUE",
                     help="override a parameter (repeatable); without NODE every node that "
                          "declares NAME gets it (e.g. mass)")
    run.add_argument("-v", "--verbose", action="store_true",
                     help="show the nodes' log output (engine ros)")
    run.add_argument("--live", type=_port, nargs="?", const=8765, metavar="PORT",
                     help="serve every topic over the Foxglove WebSocket protocol on "
                          "localhost:PORT while it runs (default 8765; 0 = any free port; "
                          "engine ros)")
    run.set_defaults(func=cmd_run)

    report = sub.add_parser("report", help="tracking metrics of a bag",
                            description="Per-segment tracking metrics of a bag with our "
                                        "topics (plant/pose, plant/twist, trajectory/error).")
    report.add_argument("bag", metavar="BAG", help="rosbag2 directory or .mcap file")
    report.add_argument("--json", action="store_true", help="print JSON instead of a table")
    report.set_defaults(func=cmd_report)

    plot = sub.add_parser("plot", help="figures from a bag",
                          description="Draw the seed's figures from a bag; reference curves "
                                      "come from trajectory/markers when present.")
    plot.add_argument("bag", metavar="BAG", help="rosbag2 directory or .mcap file")
    plot.add_argument("--out", metavar="DIR",
                      help="directory for the PNGs (default: the directory holding BAG)")
    plot.set_defaults(func=cmd_plot)

    # Listed for the overview only: main() hands everything after 'bench' to the benchmark.
    sub.add_parser("bench", help="benchmarks (trajstab_ros.bench; its own --help)",
                   add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``trajstab`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["bench"]:
        args = argparse.Namespace(command="bench", func=lambda _: cmd_bench(argv[1:]))
    else:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exit_:
            return int(exit_.code or 0)
    try:
        return args.func(args)
    except CliError as error:
        print(f"{PROGRAM} {args.command}: error: {error}", file=sys.stderr)
        return error.code
    except KeyboardInterrupt:
        print(f"\n{PROGRAM} {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `trajstab report BAG | head`: the reader left, not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout
        return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
