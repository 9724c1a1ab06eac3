"""``trajstab tune``: Optuna (TPE) over parameter ranges, trials run concurrently on the
same Dask cluster as ``trajstab sweep``, each trial a full run (``sweep_run.execute``, in the
worker's child process: ``sweep_child.run_in_child``).

    trajstab tune q3 --param attitude_controller.k_w:=0.5:30 \\
        --param attitude_controller.k_omega:=1:100:log --objective curve.attitude_error_final

The objective and the constraints are metric columns of a sweep's table
(``<segment>.<metric>``). A trial whose run diverged, was rejected (the plant rejected
commands) or failed, or whose objective is not a finite number, is told to the study as
PRUNED: it informs no model and is never chosen.
``--constraint METRIC<=VALUE`` (or ``>=``) goes to the TPE sampler's ``constraints_func``
and the best trial is the best feasible one.

Output directory: ``best.yaml``, a ROS parameter file with every parameter of the best
trial's run (what ``build_setup`` resolved, the duration included), so that
``trajstab run DIR/best.yaml``, ``ros2 launch trajstab_ros sim.launch.py scenario:=...``
and ``ros2 run trajstab_ros <node> --ros-args --params-file ...`` run it unchanged;
``study.parquet`` (or .csv; a row per trial: number, state, parameters, objective, every
metric); ``objective.png`` (objective by trial, best so far) and ``importance.png``
(Optuna's fANOVA parameter importance); ``study.journal``, the study itself (Optuna's
journal, with its definition): re-running the same tune into DIR goes on from it.
"""
from __future__ import annotations

import json
import math
import re
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trajstab_ros.app import sweep as sweep_
from trajstab_ros.app.command import Command
from trajstab_ros.app.errors import EXIT_USAGE, CliError
from trajstab_ros.app.overrides import RunSetup, add_scenario_argument, build_setup
from trajstab_ros.app.sweep_spec import Bound, format_value, parse_bound

if TYPE_CHECKING:
    import optuna
    import pandas as pd

BEST_FILE = "best.yaml"
STUDY_STEM = "study"
#: Optuna's journal of the study in the output directory: a re-run goes on from it.
JOURNAL_FILE = "study.journal"
STUDY_NAME = "trajstab-tune"
_CONSTRAINT = re.compile(r"^(?P<metric>[^<>=\s]+)\s*(?P<op><=|>=)\s*(?P<value>\S+)$")


@dataclass(frozen=True)
class Constraint:
    """``metric <= value`` (op '<=') or ``metric >= value``."""

    metric: str
    op: str
    value: float

    def violation(self, row: dict[str, Any]) -> float:
        """Optuna's convention: <= 0 feasible; a missing or non-finite metric: inf."""
        x = row.get(self.metric, math.nan)
        if x is None or not math.isfinite(float(x)):
            return math.inf
        return float(x) - self.value if self.op == "<=" else self.value - float(x)


def metric_names(setup: RunSetup) -> list[str]:
    """Every ``<segment>.<metric>`` a run of ``setup`` reports."""
    from trajstab_ros.core import schema

    segments = setup.parameters.get(schema.TRAJECTORY_MANAGER, {}).get("segments", [])
    return [f"{segment}.{name}" for segment in segments for name in sweep_.metric_fields()]


def check_metric(metric: str, known: Sequence[str], option: str) -> str:
    if metric not in known:
        hint = ", ".join(n for n in known if n.endswith(metric.rpartition(".")[2]))
        raise CliError(f"{option} {metric}: not a metric of this scenario's runs (expected "
                       f"<segment>.<metric>, e.g. {hint or known[0]})", EXIT_USAGE)
    return metric


def parse_constraint(text: str, known: Sequence[str]) -> Constraint:
    match = _CONSTRAINT.match(text.strip())
    try:
        value = float(match.group("value")) if match else math.nan
    except ValueError:
        value = math.nan
    if not match or not math.isfinite(value):
        raise CliError(f"--constraint '{text}': expected METRIC<=VALUE or METRIC>=VALUE",
                       EXIT_USAGE)
    return Constraint(check_metric(match.group("metric"), known, "--constraint"),
                      match.group("op"), value)


def _integer_parameter(name: str, setup: RunSetup) -> bool:
    from trajstab_ros.core import schema

    node, _, parameter = name.partition(".")
    try:
        spec = schema.node_specs(node).get(parameter)
    except schema.ParameterError:
        return False
    return spec is not None and spec.type == "integer"


@dataclass
class TunePlan:
    scenario: str
    engine: str
    bounds: list[Bound]
    objective: str
    direction: str
    constraints: list[Constraint]
    fixed: list[str]
    params_file: str | None
    duration: float | None
    rate: float | None

    def definition(self) -> dict[str, Any]:
        """What makes two studies the same (JSON): a re-run into the same directory goes on
        only with an equal one. The seed and the number of trials are not part of it."""
        return {"scenario": self.scenario, "engine": self.engine,
                "bounds": [asdict(b) for b in self.bounds], "objective": self.objective,
                "direction": self.direction,
                "constraints": [asdict(c) for c in self.constraints], "fixed": self.fixed,
                "params_file": self.params_file, "duration": self.duration,
                "rate": self.rate}

    def spec(self, values: dict[str, Any]) -> sweep_.RunSpec:
        """The run of a trial with these tuned values."""
        setup = self.setup(values)
        key = sweep_.run_key(setup.name, self.engine, setup.parameters)
        return sweep_.RunSpec(key, setup.name, self.engine, setup.parameters)

    def setup(self, values: dict[str, Any]) -> RunSetup:
        texts = [f"{name}:={format_value(value)}" for name, value in values.items()]
        return build_setup(self.scenario, self.params_file, [*self.fixed, *texts],
                           self.duration, self.rate)


def plan(args) -> TunePlan:
    """Everything validated before a trial runs: the ranges (both ends built), the
    objective and the constraints."""
    if not args.param:
        raise CliError("--param: give at least one node.param:=LOW:HIGH", EXIT_USAGE)
    base = build_setup(args.scenario, args.params, args.parameter or (), args.duration,
                       args.rate)
    bounds = []
    for text in args.param:
        bound = parse_bound(text)
        if bound.name.partition(".")[0] not in base.parameters:
            raise CliError(f"--param {bound.name}: give node.param with a node of this run "
                           f"({', '.join(base.parameters)})", EXIT_USAGE)
        integer = _integer_parameter(bound.name, base)
        bounds.append(Bound(bound.name, bound.low, bound.high, bound.log, integer))
    if len({b.name for b in bounds}) != len(bounds):
        raise CliError("--param: a parameter is tuned twice", EXIT_USAGE)
    known = metric_names(base)
    tune = TunePlan(base.name if args.scenario == base.name else args.scenario,
                    args.engine, bounds, check_metric(args.objective, known, "--objective"),
                    "maximize" if args.maximize else "minimize",
                    [parse_constraint(c, known) for c in args.constraint or ()],
                    list(args.parameter or ()), args.params, args.duration, args.rate)
    for end in ("low", "high"):  # both ends of every range are valid parameters
        tune.setup({b.name: _cast(b, getattr(b, end)) for b in bounds})
    if args.trials < 1:
        raise CliError("--trials: must be >= 1", EXIT_USAGE)
    return tune


def _cast(bound: Bound, value: float) -> float | int:
    return int(round(value)) if bound.integer else float(value)


def _suggest(trial: optuna.trial.Trial, bound: Bound) -> float | int:
    if bound.integer:
        return trial.suggest_int(bound.name, math.ceil(bound.low), math.floor(bound.high),
                                 log=bound.log)
    return trial.suggest_float(bound.name, bound.low, bound.high, log=bound.log)


def open_study(tune_plan: TunePlan, journal: Path | None, seed: int | None
               ) -> optuna.Study:
    """The study, in memory (``journal`` None) or in Optuna's journal file ``journal``:
    created there, or loaded when it holds the same study definition (usage error if it
    holds another one)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    constraints = tune_plan.constraints

    def constraints_func(trial: optuna.trial.FrozenTrial) -> list[float]:
        return trial.user_attrs.get("constraint", [math.inf] * len(constraints))

    sampler = optuna.samplers.TPESampler(
        seed=seed, constraints_func=constraints_func if constraints else None)
    storage = None
    if journal is not None:
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        storage = JournalStorage(JournalFileBackend(str(journal)))
    study = optuna.create_study(storage=storage, study_name=STUDY_NAME, sampler=sampler,
                                direction=tune_plan.direction, load_if_exists=True)
    definition = json.loads(json.dumps(tune_plan.definition()))
    held = study.user_attrs.get("definition")
    if held is None:
        study.set_user_attr("definition", definition)
    elif held != definition:
        changed = [k for k in definition if held.get(k) != definition[k]]
        raise CliError(f"{journal} holds another study (its {', '.join(changed)} "
                       f"{'differs' if len(changed) == 1 else 'differ'}); give another --out "
                       f"or delete {journal}", EXIT_USAGE)
    return study


def _finished(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    import optuna

    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    return [t for t in study.get_trials(deepcopy=False) if t.state in done]


def _requeue_unfinished(study: optuna.Study) -> int:
    """Trials an interrupted earlier run left running: failed, their values queued again
    (run first, so that the study is the one an uninterrupted run would have)."""
    import optuna

    stale = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    for trial in stale:
        study.tell(trial.number, state=optuna.trial.TrialState.FAIL)
        study.enqueue_trial(trial.params, skip_if_exists=False)
    return len(stale)


def tune(tune_plan: TunePlan, client, trials: int, seed: int | None,
         progress: sweep_.SweepProgress | None = None, journal: Path | None = None
         ) -> tuple[optuna.Study, list[dict[str, Any]], int]:
    """The study (``open_study``): ask, run on the cluster (as many trials at once as it
    has threads), tell as each finishes, until ``trials`` are finished (those of an earlier
    run into the same journal count and are not run again); returns the study, a row per
    finished trial (trial order) and how many ran now."""
    import optuna
    from distributed import as_completed

    from trajstab_ros.app.sweep_child import run_in_child

    study = open_study(tune_plan, journal, seed)
    _requeue_unfinished(study)
    todo = max(0, trials - len(_finished(study)))
    if progress is not None:
        progress.set_total(todo)
    constraints = tune_plan.constraints
    running: dict[Any, tuple[optuna.trial.Trial, sweep_.RunSpec]] = {}
    queue = as_completed()
    asked = 0

    def submit() -> None:
        nonlocal asked
        trial = study.ask()
        asked += 1
        spec = tune_plan.spec({bound.name: _suggest(trial, bound)
                               for bound in tune_plan.bounds})
        future = client.submit(run_in_child, spec, pure=False,
                               key=f"trajstab-trial-{trial.number}-{spec.key}")
        running[future] = (trial, spec)
        queue.add(future)

    for _ in range(min(todo, sweep_.slots(client))):
        submit()
    for future in queue:
        trial, spec = running.pop(future)
        if future.status == "finished":
            row = future.result()
        else:
            error = future.exception()
            row = {"key": spec.key, "status": sweep_.ERROR,
                   "reason": f"{type(error).__name__}: {error}"}
        future.release()
        objective = row.get(tune_plan.objective, math.nan)
        objective = math.nan if objective is None else float(objective)
        trial.set_user_attr("constraint", [c.violation(row) for c in constraints])
        trial.set_user_attr("status", row["status"])
        trial.set_user_attr("row", {**row, "objective": objective})
        if row["status"] == sweep_.OK and math.isfinite(objective):
            study.tell(trial, objective)
        else:  # diverged, rejected or failed: informs no model, never chosen
            study.tell(trial, state=optuna.trial.TrialState.PRUNED)
        if progress is not None:
            progress.advance(row["status"])
        if asked < todo:
            submit()
    rows = [{"trial": t.number, "state": t.state.name, **t.params,
             **t.user_attrs["row"]} for t in _finished(study)]
    return study, sorted(rows, key=lambda r: r["trial"]), todo


def best_trial(study: optuna.Study, constraints: Sequence[Constraint]
               ) -> optuna.trial.FrozenTrial | None:
    """The best COMPLETE trial that meets every constraint (pruned ones never), or None."""
    import optuna

    candidates = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE
                  and all(v <= 0.0 for v in t.user_attrs.get("constraint", []))]
    if not candidates:
        return None
    pick = min if study.direction == optuna.study.StudyDirection.MINIMIZE else max
    return pick(candidates, key=lambda t: t.value)


def write_best(spec: sweep_.RunSpec, path: Path, trial: optuna.trial.FrozenTrial,
               objective: str) -> Path:  # spec: TunePlan.spec(trial.params)
    """The best trial's full parameter set as a ROS parameter file."""
    from trajstab_ros.core.scenarios import Scenario, params_yaml

    params = {node: dict(values) for node, values in spec.parameters.items()}
    chosen = ", ".join(f"{k} = {v:.6g}" for k, v in trial.params.items())
    scenario = Scenario(
        name=path.stem, duration=float(params["plant"]["duration"]), parameters=params,
        description=(f"trajstab tune of {spec.scenario}: trial {trial.number} of the study, "
                     f"{objective} = {trial.value:.6g} with {chosen}"))
    try:
        text = params_yaml(scenario).replace(
            "# Generated by trajstab_ros.core.scenarios.write_params_file; do not edit.\n",
            "# Written by trajstab tune: every parameter of that trial's run.\n")
        path.write_text(text)
    except OSError as error:
        raise CliError(f"cannot write {path}: {error.strerror}") from None
    return path


def make_figures(study: optuna.Study, frame: pd.DataFrame, tune_plan: TunePlan,
                 directory: Path) -> list[Path]:
    """objective.png (each trial's objective, pruned ones marked, the best so far) and
    importance.png (fANOVA importance of each parameter; needs two complete trials)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import optuna

    written = []
    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    complete = frame[frame["state"] == "COMPLETE"]
    pruned = frame[frame["state"] != "COMPLETE"]
    ax.plot(complete["trial"], complete["objective"], "o", label="trial")
    if len(complete):
        values = complete["objective"].to_numpy(dtype=float)
        best = (np.minimum if tune_plan.direction == "minimize" else np.maximum
                ).accumulate(values)
        ax.step(complete["trial"], best, where="post", label="best so far")
        if np.all(values > 0) and values.max() > 100 * values.min():
            ax.set_yscale("log")
    for number in pruned["trial"]:
        ax.axvline(number, color="tab:red", alpha=0.3, lw=1)
    if len(pruned):
        ax.plot([], [], color="tab:red", alpha=0.5, label="pruned (diverged/failed)")
    ax.set_xlabel("trial")
    ax.set_ylabel(tune_plan.objective)
    ax.set_title(f"trajstab tune {tune_plan.scenario}: {tune_plan.direction} "
                 f"{tune_plan.objective}")
    ax.grid(True, alpha=0.3)
    ax.legend()
    sweep_.save_figure(fig, directory / "objective.png", written)
    fig, ax = plt.subplots(figsize=(7.5, 1.8 + 0.6 * len(tune_plan.bounds)))
    try:
        with warnings.catch_warnings():  # few complete trials: optuna says so, the plot too
            warnings.simplefilter("ignore", UserWarning)
            importance = optuna.importance.get_param_importances(study)
    except (ValueError, RuntimeError) as error:  # too few complete trials
        importance = {}
        ax.text(0.5, 0.5, f"no importance: {error}", ha="center", wrap=True)
    names = list(importance)[::-1]
    ax.barh(names, [importance[n] for n in names])
    ax.set_xlabel("importance (fANOVA: share of the objective's variance)")
    ax.set_xlim(0.0, 1.0)
    ax.set_title(f"{tune_plan.scenario}: {tune_plan.objective}")
    sweep_.save_figure(fig, directory / "importance.png", written)
    return written


def cmd_tune(args) -> int:
    """``trajstab tune``: plan (validated), the study on the cluster, the outputs."""
    import pandas as pd

    from trajstab_ros.app.engines import interruption, signals_as_interrupts

    out = sweep_.check_command(args, "tune", "tunes")
    tune_plan = plan(args)
    domains, where = sweep_.cluster_options(args, out)
    journal = out / JOURNAL_FILE
    open_study(tune_plan, journal, args.seed)  # another study there: exit 2 before a cluster
    started = time.monotonic()
    with signals_as_interrupts(), sweep_.dask_client(args.workers, args.scheduler,
                                                     domains) as client:
        print(f"trajstab tune {tune_plan.scenario}: {args.trials} trials, {tune_plan.direction}"
              f" {tune_plan.objective} (engine {args.engine}) on {where} "
              f"({sweep_.slots(client)} at once) -> {out}", file=sys.stderr)
        progress = sweep_.SweepProgress(args.trials, label="trials")
        try:
            study, rows, ran = tune(tune_plan, client, args.trials, args.seed, progress,
                                    journal)
        except KeyboardInterrupt as interrupt:
            raise interruption(interrupt, f"; {journal} holds the trials done (re-run to go "
                               "on)") from None
        finally:
            progress.done()
    wall = time.monotonic() - started
    columns = ["trial", "state", *(b.name for b in tune_plan.bounds), "objective", "status",
               "reason", "key", "wall_time"]
    frame = pd.DataFrame(rows)
    frame = frame[[c for c in columns if c in frame.columns]
                  + [c for c in frame.columns if c not in columns]]
    table = out / f"{STUDY_STEM}.{'csv' if args.csv else 'parquet'}"
    sweep_.write_table(frame, table)
    figures = make_figures(study, frame, tune_plan, out)
    best = best_trial(study, tune_plan.constraints)
    pruned = int((frame["state"] != "COMPLETE").sum())
    print(f"{len(frame)} trials ({pruned} pruned; {ran} now, {len(frame) - ran} from "
          f"{journal}) in {wall:.1f} s wall\nstudy: {table}\n"
          f"figures: {', '.join(str(f) for f in figures)}")
    if best is None:
        raise CliError("no trial completed within the constraints; no parameter file "
                       "written")
    path = write_best(tune_plan.spec(best.params), out / BEST_FILE, best,
                      tune_plan.objective)
    chosen = ", ".join(f"{k} = {v:.6g}" for k, v in best.params.items())
    print(f"best: trial {best.number}, {tune_plan.objective} = {best.value:.6g} with "
          f"{chosen}\nparameters: {path} (trajstab run {path})")
    return 0


def add_arguments(parser) -> None:
    """The ``tune`` subcommand's arguments."""
    add_scenario_argument(parser)
    parser.add_argument("--param", action="append", metavar="NODE.NAME:=LOW:HIGH[:log]",
                        help="a tuned parameter and its range (repeatable)")
    parser.add_argument("--objective", required=True, metavar="METRIC",
                        help="the metric to optimise, <segment>.<metric>")
    direction = parser.add_mutually_exclusive_group()
    direction.add_argument("--minimize", action="store_true", help="(default)")
    direction.add_argument("--maximize", action="store_true")
    parser.add_argument("--trials", type=int, default=50, metavar="N",
                        help="trials (default 50)")
    parser.add_argument("--constraint", action="append", metavar="METRIC<=VALUE",
                        help="a constraint on a metric (repeatable; <= or >=)")
    parser.add_argument("--seed", type=int, metavar="S", help="seed of the TPE sampler")
    parser.add_argument("-p", dest="parameter", action="append",
                        metavar="[NODE.]NAME:=VALUE",
                        help="a fixed override for every trial (repeatable), as run's -p")
    parser.add_argument("--out", metavar="DIR", help="output directory (default "
                                                     "tunes/SCENARIO)")
    parser.add_argument("--csv", action="store_true", help="the study table as CSV")
    sweep_.add_run_options(parser)
    sweep_.add_cluster_options(parser)


COMMAND = Command(
    "tune", "tune parameters with Optuna (TPE), trials on Dask", add_arguments, cmd_tune,
    description=(
        "Search the --param ranges for the runs of SCENARIO that minimise (or maximise) "
        "--objective, a metric <segment>.<metric> of the run (e.g. "
        "curve.attitude_error_final), with Optuna's TPE sampler; trials run at once on a "
        "Dask cluster. Writes DIR/best.yaml (runs with trajstab run), DIR/study.parquet, "
        "DIR/objective.png and DIR/importance.png."),
    epilog="Example: trajstab tune q3 --param attitude_controller.k_w:=0.5:30 --param "
           "attitude_controller.k_omega:=1:100:log --objective curve.attitude_error_final")

