"""``trajstab sweep``: many ``trajstab run``s of one scenario over a grid or a random design
of parameters, on a Dask cluster (a ``LocalCluster`` by default), into one table.

    trajstab sweep q1 -p trajectory_manager.speed:=linspace(0.5,5,10) --duration 100
    trajstab sweep q2 -p plant.initial_position[0]:=uniform(15,25) --samples 50 --seed 1

Each run is ``trajstab run`` with the design point's ``-p`` overrides: ``build_setup``
(validation: every design point is built before anything runs, so a bad SPEC or parameter
is one line and exit 2), an engine of ``app.engines`` writing its bag, the bag read back
and ``app.analysis.analyse``d — the same calls ``cli.cmd_run`` makes, minus the figures.
The run is reduced to a row: the swept values, every per-segment metric
(``<segment>.<metric>``, the fields of ``analysis.SegmentMetrics``), ``status`` (ok,
diverged, rejected: the plant rejected commands, error), ``reason``,
``rejected_commands``, wall times, ``cpu_time`` (the run's thread) and ``key``, a hash
of the run's full resolved parameter set (scenario, engine, every parameter of every
node): a run already in the table (ok, diverged or rejected) is not run again when the
sweep is re-run into the same directory.

Output directory: ``sweep.parquet`` (or ``sweep.csv`` with ``--csv``), ``figures/*.png``
(each metric against each swept parameter), ``bags/<key>/bag`` with ``--keep-bags``.

The worker side (``sweep_run.execute``) takes a ``RunSpec`` that carries the resolved
parameters, so a remote worker needs the package but not the scenario file. A worker runs
it in a child process of its own (``sweep_child.run_in_child``), away from its event loop.
"""
from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trajstab_ros.app.command import Command
from trajstab_ros.app.errors import EXIT_USAGE, CliError
from trajstab_ros.app.overrides import (
    add_scenario_argument,
    build_setup,
)
from trajstab_ros.app.sweep_run import (  # the one-run (worker) side, and its statuses
    DONE,
    ERROR,
    OK,
    RunSpec,
    metric_fields,
    run_key,
)
from trajstab_ros.app.sweep_spec import Axis, design, overrides_for, parse_axis

if TYPE_CHECKING:
    import pandas as pd
    from distributed import Client

TABLE_STEM = "sweep"
FIGURES_DIR = "figures"
BAGS_DIR = "bags"
# ---------------------------------------------------------------- the cluster

def default_domains() -> tuple[int, int]:
    """(first, count) of the workers' ROS domains: the 20 after $ROS_DOMAIN_ID (or after
    the run engine's first domain), so that they never take the caller's own."""
    from trajstab_ros.app.engines import RUN_DOMAINS
    from trajstab_ros.app.processes import domain_after, domain_from_environment

    base = domain_from_environment()
    first = domain_after(RUN_DOMAINS.first if base is None else base, 1)
    return first, min(20, 232 - first + 1)


#: Dask settings of the workers of the LocalCluster ``dask_client`` starts (docs/sweeps.md
#: gives them for a ``--scheduler`` cluster). The nanny's default
#: MALLOC_TRIM_THRESHOLD_=65536 makes glibc hand freed memory back to the OS at once and
#: fault it in again: a run in a worker took twice the page faults of a bare process and
#: ~4 % more CPU (interleaved runs, docs/sweeps.md); unset, the worker's glibc keeps its default.
WORKER_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


@contextmanager
def dask_client(workers: int | None, scheduler: str | None,
                domains: tuple[int, int] | None = None) -> Iterator[Client]:
    """A Dask client: on ``scheduler`` (an existing cluster) or on a new LocalCluster of
    ``workers`` processes (default: the core count), one thread each. With ``domains``
    (first, count) every worker takes a ROS domain of its own (``sweep_worker.RosDomainPlugin``)."""
    import dask
    from distributed import Client, LocalCluster

    with ExitStack() as stack:
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as error:
                reason = (str(error).splitlines() or [type(error).__name__])[0]
                raise CliError(f"--scheduler {scheduler}: cannot connect: {reason}") from None
        else:
            if workers is not None and workers < 1:
                raise CliError(f"--workers {workers}: must be >= 1", EXIT_USAGE)
            n = workers or os.cpu_count() or 1
            # Held until the cluster is closed (the scheduler reads the config as it runs).
            stack.enter_context(dask.config.set(WORKER_CONFIG))
            cluster = stack.enter_context(LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                silence_logs=logging.ERROR))
            client = Client(cluster)
        stack.callback(client.close)
        if domains is not None:
            from trajstab_ros.app.sweep_worker import RosDomainPlugin

            client.register_plugin(RosDomainPlugin(*domains))
        yield client


def slots(client: Client) -> int:
    """Threads on the cluster: how many runs go at once."""
    return max(1, sum(client.nthreads().values()))


# ---------------------------------------------------------------- progress

class SweepProgress:
    """Runs done / total with elapsed time and ETA (rich), on stderr; in a pipe or a log a
    plain line every ``log_period`` wall s and at the end."""

    def __init__(self, total: int, label: str = "runs", log_period: float = 10.0) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        from trajstab_ros.app.console import status_console

        self.console = status_console()
        self.live = self.console.is_terminal
        self.log_period = log_period
        self._last = time.monotonic()
        self._bar = Progress(
            TextColumn(label, markup=False), BarColumn(bar_width=30), MofNCompleteColumn(),
            TextColumn("elapsed", markup=False), TimeElapsedColumn(),
            TextColumn("ETA", markup=False), TimeRemainingColumn(),
            TextColumn("{task.fields[failed]}", markup=False),
            console=self.console, auto_refresh=self.live)
        self._task = self._bar.add_task(label, total=total, failed="")
        self.counts: dict[str, int] = {}
        if self.live:
            self._bar.start()

    def set_total(self, total: int) -> None:
        """Fewer to do than announced (done by an earlier run)."""
        self._bar.update(self._task, total=total)

    def advance(self, status: str) -> None:
        self.counts[status] = self.counts.get(status, 0) + 1
        failed = ", ".join(f"{n} {s}" for s, n in self.counts.items() if s != OK)
        self._bar.update(self._task, advance=1, failed=failed)
        if not self.live and time.monotonic() - self._last >= self.log_period:
            self._print()

    def _print(self) -> None:
        self._last = time.monotonic()
        self.console.print(self._bar.make_tasks_table(self._bar.tasks), soft_wrap=True)

    def done(self) -> None:
        if self.live:
            self._bar.stop()
        else:
            self._print()


# ---------------------------------------------------------------- the table

def table_path(out: Path, csv: bool) -> Path:
    return out / f"{TABLE_STEM}.{'csv' if csv else 'parquet'}"


def read_table(path: Path) -> pd.DataFrame | None:
    """The table of an earlier sweep in the same directory, or None."""
    import pandas as pd

    if not path.exists():
        return None
    try:
        return pd.read_csv(path) if path.suffix == ".csv" else pd.read_parquet(path)
    except Exception as error:  # noqa: BLE001 - any damage: one line, exit 1
        raise CliError(f"{path}: cannot read the earlier sweep's table: {error}") from None


def write_table(frame: pd.DataFrame, path: Path) -> None:
    """Write atomically (a half-written table would lose the runs done)."""
    partial = path.with_name(f".{path.name}.partial")
    try:
        if path.suffix == ".csv":
            frame.to_csv(partial, index=False)
        else:
            frame.to_parquet(partial, index=False)
        partial.replace(path)
    except OSError as error:
        raise CliError(f"cannot write {path}: {error.strerror}") from None


def _frame(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
           order: Mapping[str, int] | None = None) -> pd.DataFrame:
    """The rows as a table, ``columns`` first; rows of earlier sweeps first, then in the
    design order ``order`` (key -> index) when given."""
    import pandas as pd

    if order is not None:
        rows = sorted(rows, key=lambda row: order.get(row["key"], -1))
    frame = pd.DataFrame(list(rows))
    first = [c for c in columns if c in frame.columns]
    return frame[first + [c for c in frame.columns if c not in first]]


# ---------------------------------------------------------------- running many

def run_all(client: Client, specs: Sequence[RunSpec],
            on_row: Callable[[dict[str, Any]], None]) -> None:
    """Every spec on the cluster, each in its worker's child process
    (``sweep_child.run_in_child``), ``on_row`` called with each row as it completes (a lost
    worker, a dead child or any other failure of the task itself is an error row too)."""
    from distributed import as_completed

    from trajstab_ros.app.sweep_child import run_in_child

    futures = {client.submit(run_in_child, spec, key=f"trajstab-run-{spec.key}-{i}",
                             pure=False): spec for i, spec in enumerate(specs)}
    for future in as_completed(futures):
        spec = futures[future]
        if future.status == "finished":
            row = future.result()
        else:
            error = future.exception()
            row = {"key": spec.key, "status": ERROR,
                   "reason": f"{type(error).__name__}: {error}"}
        future.release()
        on_row(row)


@dataclass
class Sweep:
    """A validated sweep: the axes, one (point, setup, spec) per run, and the scenario."""

    scenario: str
    engine: str
    axes: list[Axis]
    points: list[dict[str, Any]]
    specs: list[RunSpec]


def plan(scenario: str, parameters: Sequence[str], engine: str, samples: int | None,
         seed: int | None, params_file: str | None = None,
         fixed: Sequence[str] = (), duration: float | None = None,
         rate: float | None = None, keep_bags: Path | None = None) -> Sweep:
    """Parse and validate everything before anything runs: each design point is built
    with ``build_setup`` (usage error naming the option and parameter)."""
    if not parameters:
        raise CliError("-p: give at least one node.param:=SPEC to sweep", EXIT_USAGE)
    axes = [parse_axis(text) for text in parameters]
    points = design(axes, samples, seed)
    base = build_setup(scenario, params_file, fixed, duration, rate)
    specs = []
    for point in points:
        texts = overrides_for(point, axes, base.parameters)
        setup = build_setup(scenario, params_file, [*fixed, *texts], duration, rate)
        key = run_key(setup.name, engine, setup.parameters)
        keep = None if keep_bags is None else str(keep_bags / key)
        specs.append(RunSpec(key, setup.name, engine, setup.parameters, keep))
    return Sweep(base.name, engine, axes, points, specs)


def sweep(plan_: Sweep, client: Client, out: Path, csv: bool = False,
          show_progress: bool = False, save_period: float = 2.0
          ) -> tuple[pd.DataFrame, int]:
    """Run the plan's runs not already in ``out``'s table; returns (the rows of this plan,
    in design order, and how many ran now). The table is saved as rows arrive (at most
    every ``save_period`` s) and at the end, also when interrupted. ``show_progress``: a
    ``SweepProgress`` of the runs to do on stderr."""
    import pandas as pd

    prepare_directory(out)
    path = table_path(out, csv)
    earlier = read_table(path)
    rows: dict[str, dict[str, Any]] = {}
    if earlier is not None and "key" in earlier.columns:
        rows = {str(r["key"]): r for r in earlier.to_dict("records")}
    todo: dict[str, RunSpec] = {}
    for spec in plan_.specs:
        if rows.get(spec.key, {}).get("status") not in DONE:
            todo.setdefault(spec.key, spec)  # a design point twice: one run
    values = {spec.key: point for spec, point in zip(plan_.specs, plan_.points, strict=True)}
    columns = ["key", "status", "reason", *(a.name for a in plan_.axes), "wall_time",
               "cpu_time", "loop_wall_time"]
    progress = SweepProgress(len(todo)) if show_progress else None
    order = {spec.key: i for i, spec in reversed(list(enumerate(plan_.specs)))}
    last_save = time.monotonic()

    def on_row(row: dict[str, Any]) -> None:
        nonlocal last_save
        rows[row["key"]] = {**values[row["key"]], "scenario": plan_.scenario,
                            "engine": plan_.engine, **row}
        if progress is not None:
            progress.advance(row["status"])
        if time.monotonic() - last_save >= save_period:
            write_table(_frame(list(rows.values()), columns, order), path)
            last_save = time.monotonic()

    try:
        run_all(client, list(todo.values()), on_row)
    except KeyboardInterrupt as interrupt:  # Ctrl-C, or SIGTERM under signals_as_interrupts
        from trajstab_ros.app.engines import interruption

        write_table(_frame(list(rows.values()), columns, order), path)
        raise interruption(interrupt, f"; {path} holds the runs done (re-run to go on)"
                           ) from None
    finally:
        if progress is not None:
            progress.done()
    table = _frame(list(rows.values()), columns, order)
    write_table(table, path)
    mine = [rows[spec.key] for spec in plan_.specs]
    return pd.DataFrame(mine).reindex(columns=table.columns), len(todo)


# ---------------------------------------------------------------- figures

def metric_columns(frame: pd.DataFrame) -> list[str]:
    """The metric columns holding at least one finite number that varies or not."""
    import numpy as np

    names = set(metric_fields())
    out = []
    for column in frame.columns:
        segment, _, name = column.rpartition(".")
        if not segment or name not in names:
            continue
        values = frame[column].to_numpy(dtype=float, na_value=np.nan)
        if np.isfinite(values).any():
            out.append(column)
    return out


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in name)


def _log_scale(values) -> bool:
    import numpy as np

    finite = values[np.isfinite(values)]
    return len(finite) > 1 and bool(np.all(finite > 0)) and finite.max() > 100 * finite.min()


def save_figure(fig, path: Path, written: list[Path]) -> None:
    """Lay out, write ``path`` (PNG, 90 dpi), close ``fig`` and add ``path`` to
    ``written`` (the figures of sweep and tune)."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path)


def make_figures(plan_: Sweep, frame: pd.DataFrame, directory: Path) -> list[Path]:
    """Each metric against each swept parameter (PNG): a line per value of a second grid
    parameter (other grid parameters averaged), points for a random design, plus a heat
    map per metric when the grid has exactly two parameters. Runs not ok are left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    directory.mkdir(parents=True, exist_ok=True)
    ok = frame[frame["status"] == OK]
    grid = [a for a in plan_.axes if not a.random]
    random_design = any(a.random for a in plan_.axes)
    numeric_axes = [a for a in plan_.axes
                    if all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           for v in frame[a.name])]
    written = []
    for metric in metric_columns(ok):
        y_all = ok[metric].to_numpy(dtype=float, na_value=np.nan)
        fig, axes = plt.subplots(1, max(1, len(plan_.axes)), squeeze=False,
                                 figsize=(5.0 * max(1, len(plan_.axes)), 4.0))
        for ax, axis in zip(axes[0], plan_.axes, strict=True):
            if random_design:
                ax.plot(ok[axis.name], y_all, ".", alpha=0.6)
            else:
                others = [a for a in grid if a.name != axis.name]
                if others:
                    second = others[0]
                    for value, group in ok.groupby(second.name, sort=True):
                        mean = group.groupby(axis.name, sort=True)[metric].mean()
                        ax.plot(mean.index, mean.to_numpy(dtype=float), "o-",
                                label=f"{second.name} = {value:g}"
                                if isinstance(value, float) else f"{second.name} = {value}")
                    ax.legend(fontsize="small")
                else:
                    order = ok.sort_values(axis.name)
                    ax.plot(order[axis.name], order[metric].to_numpy(dtype=float), "o-")
            if axis in numeric_axes and _log_scale(ok[axis.name].to_numpy(dtype=float)):
                ax.set_xscale("log")
            if _log_scale(y_all):
                ax.set_yscale("log")
            ax.set_xlabel(axis.name)
            ax.set_ylabel(metric)
            ax.grid(True, alpha=0.3)
        fig.suptitle(f"{plan_.scenario} ({plan_.engine}): {metric}, {len(ok)} runs ok")
        save_figure(fig, directory / f"{_safe(metric)}.png", written)
        if len(grid) == 2 and not random_design:
            pivot = ok.pivot_table(index=grid[1].name, columns=grid[0].name, values=metric,
                                   aggfunc="mean")
            fig, ax = plt.subplots(figsize=(6.0, 4.5))
            image = ax.imshow(pivot.to_numpy(dtype=float), origin="lower", aspect="auto",
                              cmap="viridis")
            ax.set_xticks(range(len(pivot.columns)), [f"{v:g}" for v in pivot.columns])
            ax.set_yticks(range(len(pivot.index)), [f"{v:g}" for v in pivot.index])
            ax.set_xlabel(grid[0].name)
            ax.set_ylabel(grid[1].name)
            fig.colorbar(image, ax=ax, label=metric)
            ax.set_title(f"{plan_.scenario}: {metric}")
            save_figure(fig, directory / f"{_safe(metric)}.heatmap.png", written)
    return written


# ---------------------------------------------------------------- the command

def prepare_directory(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CliError(f"cannot create output directory {out}: {error.strerror}") from None
    if not os.access(out, os.W_OK):
        raise CliError(f"output directory {out} is not writable")


def parse_domains(text: str | None) -> tuple[int, int]:
    from trajstab_ros.app.processes import DomainError, DomainRange

    if text is None:
        return default_domains()
    try:
        domains = DomainRange.parse(text)
    except DomainError as error:
        raise CliError(f"--domains: {error}", EXIT_USAGE) from None
    return domains.first, domains.count


def require_extra(command: str) -> None:
    """Usage error naming the missing package when the ``sweep`` extra is not installed."""
    import importlib.util

    for module in ("distributed", "optuna", "pandas", "pyarrow"):
        if importlib.util.find_spec(module) is None:
            raise CliError(f"trajstab {command} needs the 'sweep' extra ({module} is not "
                           "installed): pip install 'trajstab_ros[sweep]'", EXIT_USAGE)


def check_command(args, command: str, root: str) -> Path:
    """What ``sweep`` and ``tune`` check first, before their plan: the extra installed and
    ``--workers``; returns the output directory (``--out``, default ROOT/SCENARIO)."""
    require_extra(command)
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers {args.workers}: must be >= 1", EXIT_USAGE)
    return Path(args.out) if args.out else Path(root) / Path(args.scenario).stem


def cluster_options(args, out: Path) -> tuple[tuple[int, int] | None, str]:
    """Once the plan is valid: ``out`` created, the workers' ROS domains (engine ros, else
    None) and where the runs go (for the first line printed)."""
    domains = parse_domains(args.domains) if args.engine == "ros" else None
    prepare_directory(out)
    where = args.scheduler or f"a local cluster of {args.workers or os.cpu_count()} workers"
    return domains, where


def cmd_sweep(args) -> int:
    """``trajstab sweep``: plan (validated), run on the cluster, table, figures, summary."""
    from trajstab_ros.app.console import text_table
    from trajstab_ros.app.engines import signals_as_interrupts

    out = check_command(args, "sweep", "sweeps")
    keep = out / BAGS_DIR if args.keep_bags else None
    plan_ = plan(args.scenario, args.parameter, args.engine, args.samples, args.seed,
                 args.params, (), args.duration, args.rate, keep)
    domains, where = cluster_options(args, out)
    started = time.monotonic()
    with signals_as_interrupts(), dask_client(args.workers, args.scheduler, domains) as client:
        print(f"trajstab sweep {plan_.scenario}: {len(plan_.specs)} runs "
              f"(engine {args.engine}) on {where} ({slots(client)} at once) -> {out}",
              file=sys.stderr)
        frame, ran = sweep(plan_, client, out, args.csv, show_progress=True)
    wall = time.monotonic() - started
    figures = make_figures(plan_, frame, out / FIGURES_DIR)
    counts = frame["status"].value_counts().to_dict()
    print(text_table(["status", "runs"], [[s, str(n)] for s, n in counts.items()]))
    print(f"\n{ran} runs now, {len(frame) - ran} from the earlier table; {wall:.1f} s wall"
          f"\ntable: {table_path(out, args.csv)}\nfigures: {len(figures)} in "
          f"{out / FIGURES_DIR}")
    for row in frame[frame["status"] == ERROR].head(3).itertuples():
        print(f"error ({row.key}): {row.reason}", file=sys.stderr)
    return 0


def add_cluster_options(parser) -> None:
    """--workers / --scheduler / --domains (sweep and tune)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--workers", type=int, metavar="N",
                       help="a local Dask cluster of N worker processes, one thread each "
                            "(default: the core count)")
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help="an existing Dask cluster, e.g. tcp://HOST:8786 (its workers "
                            "need this package installed)")
    parser.add_argument("--domains", metavar="FIRST:COUNT",
                        help="engine ros: the workers' ROS domains (default: the 20 after "
                             "$ROS_DOMAIN_ID)")


def add_run_options(parser, engine_default: str = "reference") -> None:
    """The options a sweep and a tune share with ``trajstab run``."""
    from trajstab_ros.app.engines import ENGINES

    parser.add_argument("--engine", choices=tuple(ENGINES), default=engine_default,
                        help="reference: the core's discrete loop (default); ros: the four "
                             "nodes in one process per run, a ROS domain per worker")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="simulated seconds of each run (default: the scenario's)")
    parser.add_argument("--rate", type=float, metavar="HZ",
                        help="control/plant rate of each run (default: the scenario's)")
    parser.add_argument("--params", metavar="FILE",
                        help="a ROS parameter file merged over the scenario")


def add_arguments(parser) -> None:
    """The ``sweep`` subcommand's arguments."""
    add_scenario_argument(parser)
    parser.add_argument("-p", dest="parameter", action="append", metavar="NODE.NAME:=SPEC",
                        help="a swept parameter (repeatable; NODE.NAME[i] for an element "
                             "of an array)")
    parser.add_argument("--samples", type=int, metavar="K",
                        help="draws of the uniform() axes (random design)")
    parser.add_argument("--seed", type=int, metavar="S", help="seed of the random design")
    parser.add_argument("--out", metavar="DIR", help="output directory (default "
                                                     "sweeps/SCENARIO)")
    parser.add_argument("--csv", action="store_true", help="the table as CSV, not Parquet")
    parser.add_argument("--keep-bags", action="store_true",
                        help="keep each run's bag in DIR/bags/KEY/bag")
    add_run_options(parser)
    add_cluster_options(parser)


COMMAND = Command(
    "sweep", "many runs over a grid or random design of parameters (Dask)", add_arguments,
    cmd_sweep,
    description=(
        "Run SCENARIO once per point of the design given by the -p SPECs (their product; "
        "uniform() axes drawn --samples times), on a Dask cluster, into DIR/sweep.parquet "
        "(a row per run: swept values, per-segment metrics, status, wall time, key) and "
        "DIR/figures/*.png. Re-running into DIR skips the runs already done."),
    epilog="SPEC: 1,2,5 | linspace(a,b,n) | logspace(a,b,n) | uniform(a,b). Example: "
           "trajstab sweep q1 -p trajectory_manager.speed:=linspace(0.5,5,10) --duration 100")

