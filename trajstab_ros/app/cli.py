"""The ``trajstab`` command: run a scenario and record it, report and plot a bag, benchmark.

    trajstab run q2 --out runs/q2          # the ROS graph in one process, lockstep, recorded
    trajstab run q1 --engine reference     # the core's discrete loop, same bag topics
    trajstab report runs/q2/bag [--json]   # per-segment tracking metrics of any bag
    trajstab plot runs/q2/bag --out figs   # the seed's figures from a bag
    trajstab analyze q1 [--json] [--out D] # predicted stability, rates, steady state
    trajstab run --from runs/q2/bag [-p trajectory_manager.k_s:=20] [--engine E] [--out DIR]
                                           # run a bag's run record again (same numbers)
    trajstab compare runs/q2/bag runs/q2_ks20/bag [--out DIR] [--json]
                                           # two runs side by side, figures overlaid
    trajstab bench                         # the benchmark (trajstab_ros.bench)

Every subcommand is a ``Command`` registered in setup.py's ``trajstab.commands`` entry
points (``app.command``); this module declares run, analyze, report, plot and compare.
    trajstab sweep q1 -p trajectory_manager.speed:=1,2,5   # many runs on Dask (app.sweep)
    trajstab tune q3 --param attitude_controller.k_w:=0.5:20 --objective curve.attitude_error_final
                                           # Optuna TPE on Dask -> a params file (app.tune)

Exit codes (``app.errors``): 0 success; 1 a runtime failure (unwritable output, damaged bag
or a bag without our topics, the run diverged); 2 a usage error (unknown scenario, unknown
or invalid parameter, bad option, missing file); 130 interrupted (Ctrl-C), 143 terminated
(SIGTERM), the bag then finalised up to there. Errors are one line on stderr.

Every bag ``trajstab run`` writes carries a run record (``contract.run_record``: every
node's resolved parameters, dt, engine, package version, git commit and dirty flag) in its
metadata.yaml ``custom_data`` and an MCAP metadata record; ``run --from BAG`` runs it again,
bit-identical without overrides, with ``-p``/``--params``/``--duration``/``--rate``/
``--engine`` applied over it as over a scenario. A bag without a record is refused with one
line (exit 1).

This module parses the command line and puts the parts together: ``overrides`` (what to
run), ``provenance`` (the run record, ``--from``), ``engines`` (how), ``rundir`` (where
to), ``runbag``/``report``/``analysis`` (what the bag says), ``plot`` (the figures),
``compare`` (two runs), ``analyze`` (what the laws predict before a run; ``run`` checks it
first and warns, ``--strict`` makes a predicted instability an error).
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

from trajstab_ros.app.command import Command, commands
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
    from trajstab_ros.app.engines import ENGINES, interruption, signals_as_interrupts
    from trajstab_ros.app.overrides import build_setup
    from trajstab_ros.app.plot import make_figures
    from trajstab_ros.app.progress import RunProgress
    from trajstab_ros.app.provenance import read_record, record_for, setup_from_record
    from trajstab_ros.app.report import divergence, read_bag, report_dict
    from trajstab_ros.app.rundir import BAG_DIR, prepare_output, write_summary

    overrides = list(args.parameter or ())
    source = Path(args.from_bag) if args.from_bag else None
    if (source is None) == (args.scenario is None):
        raise CliError("give either SCENARIO or --from BAG", EXIT_USAGE)
    if source is not None:
        recorded = read_record(source)
        setup = setup_from_record(recorded, str(source), args.params, overrides,
                                  args.duration, args.rate)
        engine = args.engine or str(recorded.get("engine") or "ros")
        if engine not in ENGINES:
            raise CliError(f"--from {source}: the recorded engine '{engine}' is not one of "
                           f"{', '.join(ENGINES)}; choose one with --engine", EXIT_USAGE)
        out = Path(args.out) if args.out else Path("runs") / f"{setup.name}-rerun"
        if (out / BAG_DIR).resolve() == source.resolve() or \
                source.resolve().is_relative_to((out / BAG_DIR).resolve()):
            raise CliError(f"--out {out}: would replace the bag it runs again ({source}); "
                           "choose another --out", EXIT_USAGE)
    else:
        setup = build_setup(args.scenario, args.params, overrides, args.duration, args.rate)
        engine = args.engine or "ros"
        out = Path(args.out) if args.out else Path("runs") / setup.name
    if args.live is not None and engine != "ros":
        raise CliError("--live needs --engine ros (the reference engine has no topics to "
                       "serve while it runs)", EXIT_USAGE)
    _preflight(setup, args.strict)
    bag = prepare_output(out)
    record = record_for(setup, engine, "in_process", overrides=overrides,
                        reproduced_from=None if source is None else str(source))
    plant = setup.loop.plant
    print(f"{PROGRAM} run {setup.name}: engine {engine}, {plant.duration:g} s simulated "
          f"at dt = {plant.dt:g} s ({plant.steps} steps) -> {out}"
          + (f" (again, from {source})" if source is not None else ""), file=sys.stderr)
    progress = RunProgress(plant.duration)
    started = time.monotonic()
    try:
        with signals_as_interrupts():
            live = {} if args.live is None else {"live": args.live}
            result = ENGINES[engine](setup, bag, record, progress, args.verbose, **live)
    except KeyboardInterrupt as interrupt:
        kept = f"; {bag} holds the run up to there" if bag.exists() else ""
        raise interruption(interrupt, f" at t = {progress.sim_time:g} s{kept}") from None
    finally:
        progress.done()
    loop_wall = result.wall
    run_wall = time.monotonic() - started
    run_bag = read_bag(bag)
    failure = result.failure or divergence(run_bag.series, plant.envelope)
    report = analyse(run_bag.series)
    figures = make_figures(run_bag, out, f"{setup.name} ({engine})")
    total_wall = time.monotonic() - started
    simulated = float(run_bag.series.t[-1] - run_bag.series.t[0])
    rtf = simulated / loop_wall if loop_wall > 0 else None
    summary = write_summary(out, {
        "scenario": setup.name,
        "engine": engine,
        "duration": plant.duration,
        "simulated": simulated,
        "dt": plant.dt,
        "steps": plant.steps,
        "wall_time": {"loop": loop_wall, "run_and_record": run_wall, "total": total_wall},
        "real_time_factor": rtf,
        "failure": failure,
        "bag": BAG_DIR,
        "figures": [f.name for f in figures],
        "parameters": record["parameters"],
        "source": record["source"],
        **({"reproduced_from": str(source)} if source is not None else {}),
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


def _preflight(setup, strict: bool) -> None:
    """``trajstab analyze``'s on-path check before a run: a warning line per loop predicted
    unstable at the configured dt; with ``strict`` a usage error instead."""
    from trajstab_ros.app.analyze import ANALYSIS_ERRORS, preflight_warnings

    try:
        warnings = preflight_warnings(setup)
    except ANALYSIS_ERRORS as error:  # a geometry the analysis cannot handle: run anyway
        print(f"{PROGRAM} run {setup.name}: warning: no stability pre-flight: {error}",
              file=sys.stderr)
        return
    for line in warnings:
        print(f"{PROGRAM} run {setup.name}: warning: {line}", file=sys.stderr)
    if warnings and strict:
        raise CliError(f"{len(warnings)} loop(s) predicted unstable at dt = "
                       f"{setup.loop.plant.dt:g} s (--strict); see `trajstab analyze`",
                       EXIT_USAGE)


def cmd_analyze(args: argparse.Namespace) -> int:
    from trajstab_ros.app.analyze import (
        ANALYSIS_ERRORS,
        FIGURE_NAME,
        JSON_NAME,
        analysis_dict,
        format_report,
        stability_map,
    )
    from trajstab_ros.app.overrides import build_setup

    setup = build_setup(args.scenario, args.params, args.parameter or ())
    try:
        result = analysis_dict(setup)
        if args.out:
            out = Path(args.out)
            try:
                out.mkdir(parents=True, exist_ok=True)
                (out / JSON_NAME).write_text(json.dumps(result, indent=2) + "\n")
                stability_map(setup, result, out / FIGURE_NAME)
            except OSError as error:
                raise CliError(f"--out {out}: cannot write: {error.strerror}") from None
    except ANALYSIS_ERRORS as error:
        raise CliError(f"cannot analyse {setup.name}: {error}") from None
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_report(result))
        if args.out:
            print(f"\n{Path(args.out) / JSON_NAME}, {Path(args.out) / FIGURE_NAME}")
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


def cmd_compare(args: argparse.Namespace) -> int:
    from trajstab_ros.app.compare import (
        compare,
        comparison_dict,
        comparison_figures,
        format_comparison,
        run_label,
    )

    path_a, path_b = Path(args.bag_a), Path(args.bag_b)
    comparison = compare(path_a, path_b)
    out = (Path(args.out) if args.out else
           Path("runs") / f"compare_{run_label(path_a)}_vs_{run_label(path_b)}")
    figures = comparison_figures(comparison, out)
    if args.json:
        print(json.dumps({**comparison_dict(comparison),
                          "figures": [str(f) for f in figures]}, indent=2))
    else:
        print(format_comparison(comparison))
        print(f"\nfigures: {', '.join(str(f) for f in figures)}")
    return EXIT_OK


# ---------------------------------------------------------------- parser and main

def add_run_arguments(run: argparse.ArgumentParser) -> None:
    from trajstab_ros.app.engines import ENGINES
    from trajstab_ros.core.scenarios import SCENARIOS

    run.add_argument("scenario", metavar="SCENARIO", nargs="?",
                     help=f"one of {', '.join(SCENARIOS)} or a parameter file (.yaml); "
                          "not with --from")
    run.add_argument("--from", dest="from_bag", metavar="BAG",
                     help="run again what BAG's run record says (parameters, engine); the "
                          "other options change it (default --out runs/NAME-rerun)")
    run.add_argument("--out", metavar="DIR", help="output directory (default runs/SCENARIO)")
    run.add_argument("--duration", type=float, metavar="S",
                     help="simulated seconds (default: the scenario's)")
    run.add_argument("--rate", type=float, metavar="HZ",
                     help="control/plant rate: the plant's dt = 1/HZ (default: scenario's)")
    run.add_argument("--engine", choices=tuple(ENGINES), default=None,
                     help="ros: the four nodes + recorder in one process (default; with "
                          "--from: the recorded one); reference: the core's discrete loop, "
                          "same bag topics")
    run.add_argument("--params", metavar="FILE",
                     help="a ROS parameter file merged over the scenario")
    run.add_argument("-p", dest="parameter", action="append", metavar="[NODE.]NAME:=VALUE",
                     help="override a parameter (repeatable); without NODE every node that "
                          "declares NAME gets it (e.g. mass)")
    run.add_argument("-v", "--verbose", action="store_true",
                     help="show the nodes' log output (engine ros)")
    run.add_argument("--strict", action="store_true",
                     help="refuse to run (exit 2) when `trajstab analyze` predicts a loop "
                          "unstable at the configured dt (default: a warning)")
    run.add_argument("--live", type=_port, nargs="?", const=8765, metavar="PORT",
                     help="serve every topic over the Foxglove WebSocket protocol on "
                          "localhost:PORT while it runs (default 8765; 0 = any free port; "
                          "engine ros)")


def add_analyze_arguments(analyze: argparse.ArgumentParser) -> None:
    from trajstab_ros.app.overrides import add_scenario_argument

    add_scenario_argument(analyze)
    analyze.add_argument("--params", metavar="FILE",
                         help="a ROS parameter file merged over the scenario")
    analyze.add_argument("-p", dest="parameter", action="append",
                         metavar="[NODE.]NAME:=VALUE",
                         help="override a parameter (repeatable), as for `trajstab run`")
    analyze.add_argument("--json", action="store_true", help="print JSON instead of the report")
    analyze.add_argument("--out", metavar="DIR",
                         help="also write DIR/stability.json and DIR/stability_map.png")


def add_report_arguments(report: argparse.ArgumentParser) -> None:
    report.add_argument("bag", metavar="BAG", help="rosbag2 directory or .mcap file")
    report.add_argument("--json", action="store_true", help="print JSON instead of a table")


def add_plot_arguments(plot: argparse.ArgumentParser) -> None:
    plot.add_argument("bag", metavar="BAG", help="rosbag2 directory or .mcap file")
    plot.add_argument("--out", metavar="DIR",
                      help="directory for the PNGs (default: the directory holding BAG)")


def add_compare_arguments(compare: argparse.ArgumentParser) -> None:
    compare.add_argument("bag_a", metavar="BAG_A", help="rosbag2 directory or .mcap file")
    compare.add_argument("bag_b", metavar="BAG_B", help="rosbag2 directory or .mcap file")
    compare.add_argument("--out", metavar="DIR", help="directory for the overlaid figures "
                         "(default runs/compare_A_vs_B)")
    compare.add_argument("--json", action="store_true", help="print JSON instead of tables")


RUN = Command(
    "run", "run a scenario, record it, report and plot it", add_run_arguments, cmd_run,
    description="Run SCENARIO (a preset or a ROS parameter file) in lockstep and write into "
                "DIR: the bag (DIR/bag), the figures (DIR/*.png) and DIR/summary.json.",
    epilog="Examples: trajstab run q2 --out runs/q2 | trajstab run q1 --duration 100 "
           "-p speed:=5 | trajstab run q3 --engine reference -p attitude_controller.k_w:=5")
ANALYZE = Command(
    "analyze", "predict stability, rates and steady state of the sampled loop",
    add_analyze_arguments, cmd_analyze,
    description="Linearise the sampled closed loop (one lockstep step at the configured dt) "
                "about the steady motion on each segment's path: eigenvalues, spectral "
                "radius, the largest stable dt, the predicted steady offset, speed and settle "
                "time; and whether the start and every switch lie inside the stable region.",
    epilog="Examples: trajstab analyze q1 | trajstab analyze q1 -p plant.dt:=0.002 | "
           "trajstab analyze q2 --json --out runs/q2_analysis")
REPORT = Command(
    "report", "tracking metrics of a bag", add_report_arguments, cmd_report,
    description="Per-segment tracking metrics of a bag with our topics (plant/pose, "
                "plant/twist, trajectory/error).")
PLOT = Command(
    "plot", "figures from a bag", add_plot_arguments, cmd_plot,
    description="Draw the seed's figures from a bag; reference curves come from "
                "trajectory/markers when present.")
COMPARE = Command(
    "compare", "two runs side by side: metrics, parameters, topics, figures",
    add_compare_arguments, cmd_compare,
    description="Compare two bags: per-segment metrics of both with B − A, the parameters "
                "that differ (from the run records), the largest difference per chain "
                "topic at common stamps, and the seed's figures with both runs overlaid.")


def build_parser() -> argparse.ArgumentParser:
    """The ``trajstab`` parser: one subparser per registered command (``app.command``)."""
    parser = _Parser(prog=PROGRAM, description=(
        "Run the seed's trajectory-stabilisation scenarios through the ROS 2 graph, record "
        "them as rosbag2 MCAP bags, report how well they tracked and draw the figures."),
        epilog="Exit codes: 0 ok, 1 runtime failure, 2 usage error, 130 interrupted, "
               "143 terminated.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for command in commands():
        subparser = sub.add_parser(command.name, help=command.help,
                                   description=command.description or None,
                                   epilog=command.epilog or None)
        command.add_arguments(subparser)
        subparser.set_defaults(func=command.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``trajstab`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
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
