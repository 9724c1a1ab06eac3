"""``trajstab sweep`` and ``trajstab tune``: the SPEC grammar, the design, each row equal to
the single ``trajstab run`` of its point, resumption, failed runs as rows, a cluster given by
address, ROS-engine runs on a domain per worker, and the tuned params file reproducing the
best trial."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from trajstab_ros.app import cli
from trajstab_ros.app.errors import EXIT_USAGE, CliError
from trajstab_ros.app.sweep_spec import Axis, design, overrides_for, parse_axis, parse_bound

SPEEDS = (1.0, 2.0, 5.0)
SHORT = "1.5"  # simulated s per run: q1 is on φ1 and moving, q2/q3 well into their transients


def _run_summary(tmp_path: Path, scenario: str, overrides: list[str], duration: str,
                 name: str) -> dict:
    out = tmp_path / name
    argv = ["run", scenario, "--engine", "reference", "--duration", duration, "--out",
            str(out)]
    for text in overrides:
        argv += ["-p", text]
    assert cli.main(argv) == 0
    return json.loads((out / "summary.json").read_text())


def _metrics(summary: dict) -> dict[str, float]:
    """summary.json's per-segment metrics, flattened as the sweep table's columns."""
    out = {}
    for segment in summary["metrics"]["segments"]:
        for name, value in segment.items():
            if name != "name":
                out[f"{segment['name']}.{name}"] = math.nan if value is None else value
    return out


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


# ---------------------------------------------------------------- SPEC and design

def test_specs_give_the_values_they_name():
    assert parse_axis("trajectory_manager.speed:=1,2,5").values == (1, 2, 5)
    assert parse_axis("trajectory_manager.normalized:=true,false").values == (True, False)
    lin = parse_axis("a.b:=linspace(0.5, 5, 10)").values
    assert lin[0] == 0.5 and lin[-1] == 5.0 and len(lin) == 10
    assert np.allclose(np.diff(lin), 0.5)
    log = parse_axis("a.b:=logspace(0,2,3)").values
    assert np.allclose(log, (1.0, 10.0, 100.0))
    axis = parse_axis("plant.initial_position[1]:=uniform(-5,5)")
    assert (axis.target, axis.index, axis.bounds) == ("plant.initial_position", 1, (-5.0, 5.0))
    assert parse_bound("attitude_controller.k_omega:=1:100:log").log


def test_the_design_is_the_grid_times_the_same_draws():
    axes = [parse_axis("a.x:=1,2"), parse_axis("a.y:=uniform(10,20)"),
            parse_axis("a.z:=uniform(-1,0)")]
    points = design(axes, samples=4, seed=7)
    assert len(points) == 8
    for point in points:
        assert 10 <= point["a.y"] < 20 and -1 <= point["a.z"] < 0
    first = [(p["a.y"], p["a.z"]) for p in points if p["a.x"] == 1]
    second = [(p["a.y"], p["a.z"]) for p in points if p["a.x"] == 2]
    assert first == second and len(set(first)) == 4  # common random numbers
    assert design(axes, 4, 7) == points and design(axes, 4, 8) != points


def test_an_indexed_axis_replaces_one_element_of_the_scenario_array():
    axes = [Axis("p.v[0]", "p.v", 0, bounds=(0, 1)), Axis("p.v[2]", "p.v", 2, bounds=(0, 1))]
    texts = overrides_for({"p.v[0]": 0.25, "p.v[2]": 0.5}, axes, {"p": {"v": [7.0, 8.0, 9.0]}})
    assert texts == ["p.v:=[0.25,8.0,0.5]"]
    with pytest.raises(CliError):
        overrides_for({"p.v[0]": 1.0}, axes[:1], {"p": {"v": 3.0}})


@pytest.mark.parametrize("arguments, words", [
    (["-p", "trajectory_manager.speed:=linspace(1,2)"], "expected 3 finite numbers"),
    (["-p", "trajectory_manager.speed:=gauss(0,1)"], "unknown SPEC"),
    (["-p", "trajectory_manager.speed:=1,,2"], "empty item"),
    (["-p", "trajectory_manager.speed:=uniform(1,2)"], "needs --samples"),
    (["-p", "trajectory_manager.speed:=1,2", "--samples", "3"], "no -p is a random draw"),
    (["-p", "trajectory_manager.nonsense:=1,2"], "nonsense"),
    (["-p", "trajectory_manager.speed:=1,2000"], "speed"),  # outside the schema's range
    (["-p", "plant.mass:=1[0]"], "plant"),
    (["-p", "plant.initial_position[5]:=1,2"], "index 5"),
    (["-p", "trajectory_manager.speed:=1,2", "--workers", "0"], "--workers 0"),
])
def test_a_bad_spec_is_one_line_and_exit_2_before_anything_runs(arguments, words, tmp_path,
                                                                capsys):
    out = tmp_path / "sweep"
    code = cli.main(["sweep", "q1", "--duration", "1", "--out", str(out), *arguments])
    err = capsys.readouterr().err.strip()
    assert code == EXIT_USAGE
    assert len(err.splitlines()) == 1 and words in err, err
    assert not out.exists()


def test_a_bad_objective_or_range_is_one_line_and_exit_2(tmp_path, capsys):
    for arguments, words in (
            (["--param", "attitude_controller.k_w:=1:30", "--objective", "curve.nope"],
             "not a metric"),
            (["--param", "attitude_controller.k_w:=30:1", "--objective",
              "curve.attitude_error_final"], "LOW < HIGH"),
            (["--param", "attitude_controller.k_w:=-5:1", "--objective",
              "curve.attitude_error_final"], "k_w"),  # the low end is not a valid gain
            (["--param", "attitude_controller.k_w:=1:3", "--objective",
              "curve.attitude_error_final", "--constraint", "curve.speed_mean<"],
             "--constraint")):
        code = cli.main(["tune", "q3", "--duration", "1", "--out", str(tmp_path / "t"),
                         *arguments])
        err = capsys.readouterr().err.strip()
        assert code == EXIT_USAGE and len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "t").exists()


# ---------------------------------------------------------------- the sweep

@pytest.fixture(scope="module")
def q1_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("q1_sweep")
    argv = ["sweep", "q1", "-p", "trajectory_manager.speed:=" + ",".join(map(str, SPEEDS)),
            "--workers", "2", "--duration", SHORT, "--out", str(out)]
    assert cli.main(argv) == 0
    return argv, out


def test_each_row_equals_the_single_run_of_its_point(q1_sweep, tmp_path):
    _, out = q1_sweep
    table = pd.read_parquet(out / "sweep.parquet")
    assert list(table["trajectory_manager.speed"]) == list(SPEEDS)
    assert set(table["status"]) == {"ok"}
    for row in table.to_dict("records"):
        speed = row["trajectory_manager.speed"]
        single = _metrics(_run_summary(tmp_path, "q1", [f"trajectory_manager.speed:={speed}"],
                                       SHORT, f"run_{speed}"))
        assert single, "the run has metrics"
        for name, value in single.items():
            assert _same(row[name], value), (speed, name, row[name], value)
    # and the rows differ: the speed reached each run (ṡ = ṡ_d cos θ along φ1 at most)
    assert table["phi1.speed_mean"].is_monotonic_increasing
    assert len(set(table["key"])) == len(SPEEDS)


def test_the_sweep_draws_a_figure_per_metric(q1_sweep):
    _, out = q1_sweep
    figures = {p.name for p in (out / "figures").glob("*.png")}
    for metric in ("phi1.path_error_mean", "phi1.speed_error_mean", "phi1.speed_mean"):
        assert f"{metric}.png" in figures
        assert (out / "figures" / f"{metric}.png").read_bytes()[:4] == b"\x89PNG"
    assert not any("attitude" in f for f in figures)  # q1 has no attitude: no empty plots


def test_rerunning_into_the_same_directory_runs_nothing_again(q1_sweep, capsys):
    argv, out = q1_sweep
    before = pd.read_parquet(out / "sweep.parquet")
    capsys.readouterr()
    assert cli.main(argv) == 0
    assert "0 runs now, 3 from the earlier table" in capsys.readouterr().out
    after = pd.read_parquet(out / "sweep.parquet")
    # a run again would have a wall time of its own
    assert list(after["wall_time"]) == list(before["wall_time"])
    # a grown sweep runs only the new point
    assert cli.main([*argv[:3], argv[3] + ",3", *argv[4:]]) == 0
    assert "1 runs now, 3 from the earlier table" in capsys.readouterr().out
    grown = pd.read_parquet(out / "sweep.parquet")
    assert len(grown) == 4
    kept = grown.set_index("key").loc[before["key"], "wall_time"]
    assert list(kept) == list(before["wall_time"])


def test_a_diverged_run_is_a_row_with_its_reason_and_the_sweep_goes_on(tmp_path):
    out = tmp_path / "s"
    # q1 starts at rest and reaches ≈ 0.28 m/s on φ1: an envelope of 0.05 m/s is left
    assert cli.main(["sweep", "q1", "-p", "plant.envelope_speed:=0.05,1000", "--workers", "1",
                     "--duration", "1", "--out", str(out), "--csv"]) == 0
    table = pd.read_csv(out / "sweep.csv").set_index("plant.envelope_speed")
    assert table.loc[0.05, "status"] == "diverged"
    assert "diverged" in table.loc[0.05, "reason"] and "speed" in table.loc[0.05, "reason"]
    assert table.loc[1000.0, "status"] == "ok"


def test_a_run_whose_commands_the_plant_rejects_is_not_ok():
    """q3's first torque is ≈ 10 N·m: with max_torque 1e-9 the plant rejects every torque
    (holding no valid one, it integrates zero), so the attitude never converges."""
    from trajstab_ros.app import sweep, sweep_run

    plan = sweep.plan("q3", ["plant.max_torque:=1e-9,1e4"], "reference", None, None,
                      duration=float(SHORT))
    rejected, accepted = (sweep_run.execute(spec) for spec in plan.specs)
    assert rejected["status"] == "rejected"
    assert "rejected" in rejected["reason"] and "max_torque" in rejected["reason"]
    assert rejected["rejected_commands"] == rejected["curve.samples"]  # every sample's
    assert accepted["status"] == "ok" and accepted["rejected_commands"] == 0
    assert accepted["curve.attitude_error_final"] < rejected["curve.attitude_error_final"]


def test_a_random_design_runs_its_draws_and_keeps_their_bags(tmp_path):
    from trajstab_ros.app.runbag import read_run_bag

    out = tmp_path / "mc"
    assert cli.main(["sweep", "q2", "-p", "plant.initial_position[0]:=uniform(17,19)",
                     "-p", "plant.initial_position[2]:=uniform(-1,1)", "--samples", "3",
                     "--seed", "5", "--workers", "2", "--duration", "0.5", "--keep-bags",
                     "--out", str(out)]) == 0
    table = pd.read_parquet(out / "sweep.parquet")
    assert len(table) == 3 and set(table["status"]) == {"ok"}
    for row in table.to_dict("records"):
        bag = read_run_bag(out / "bags" / row["key"] / "bag")
        x, y, z = bag.parameters["plant"]["initial_position"]
        assert (x, y, z) == (row["plant.initial_position[0]"], 0.0,
                             row["plant.initial_position[2]"])
        assert np.allclose(bag.series.position[0], (x, y, z))  # the run started there


# ---------------------------------------------------------------- a cluster by address

@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster started here, as `dask scheduler` + `dask worker` would give."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as local:  # a free port: machine is shared
        yield local


def test_a_local_cluster_started_explicitly_runs_a_planned_sweep(cluster, tmp_path):
    from distributed import Client

    from trajstab_ros.app import sweep

    plan = sweep.plan("q2", ["trajectory_manager.k_s:=20,50", "trajectory_manager.speed:=4,5"],
                      "reference", None, None, duration=0.5)
    with Client(cluster) as client:
        assert sweep.slots(client) == 2
        frame, ran = sweep.sweep(plan, client, tmp_path)
    assert ran == 4 and list(frame["status"]) == ["ok"] * 4
    assert list(zip(frame["trajectory_manager.k_s"], frame["trajectory_manager.speed"],
                    strict=True)) == [(20, 4), (20, 5), (50, 4), (50, 5)]
    assert frame["curve.speed_error_mean"].nunique() == 4
    figures = {p.name for p in sweep.make_figures(plan, frame, tmp_path / "figures")}
    assert {"curve.speed_error_mean.png", "curve.speed_error_mean.heatmap.png"} <= figures


def test_sweep_and_tune_connect_to_a_cluster_by_address(cluster, tmp_path, capsys):
    address = cluster.scheduler_address
    assert address.startswith("tcp://")
    out = tmp_path / "s"
    assert cli.main(["sweep", "q2", "-p", "trajectory_manager.speed:=4,5", "--scheduler",
                     address, "--duration", "0.5", "--out", str(out)]) == 0
    assert f"on {address}" in capsys.readouterr().err
    assert set(pd.read_parquet(out / "sweep.parquet")["status"]) == {"ok"}
    assert cli.main(["tune", "q2", "--param", "trajectory_manager.k_s:=5:80", "--objective",
                     "curve.speed_error_mean", "--trials", "3", "--scheduler", address,
                     "--duration", "0.5", "--out", str(tmp_path / "t")]) == 0
    assert (tmp_path / "t" / "best.yaml").is_file()


def test_the_local_cluster_s_workers_keep_glibc_s_own_trim_threshold(monkeypatch):
    """The nanny's MALLOC_TRIM_THRESHOLD_=65536 doubled a run's page faults in a worker
    (docs/sweeps.md, "Scale"); the cluster sweep starts leaves it out. (A nanny started earlier in
    this process leaves it in os.environ, where a later worker would inherit it.)"""
    from trajstab_ros.app import sweep

    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    with sweep.dask_client(1, None) as client:
        seen = client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_", "unset"))
        threads = client.run(lambda: os.environ.get("OMP_NUM_THREADS"))
    assert list(seen.values()) == ["unset"]
    assert list(threads.values()) == ["1"]  # the nanny's other settings stay


def test_an_unreachable_scheduler_is_one_line_and_exit_1(tmp_path, capsys):
    import socket

    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    code = cli.main(["sweep", "q2", "-p", "trajectory_manager.speed:=4", "--scheduler",
                     f"tcp://127.0.0.1:{port}", "--duration", "0.5", "--out",
                     str(tmp_path / "s")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and "cannot connect" in err[-1], err


def test_ros_engine_runs_take_a_domain_per_worker_and_agree_with_the_reference(tmp_path):
    from conftest import next_domain_pair

    from trajstab_ros.app import sweep

    first = next_domain_pair()
    with sweep.dask_client(2, None, (first, 2)) as client:
        seen = client.run(lambda: os.environ["ROS_DOMAIN_ID"])
        assert sorted(int(domain) for domain in seen.values()) == [first, first + 1]
        plans = {engine: sweep.plan("q2", ["trajectory_manager.speed:=4,5"], engine, None,
                                    None, duration=0.4) for engine in ("ros", "reference")}
        frames = {engine: sweep.sweep(p, client, tmp_path / engine)[0]
                  for engine, p in plans.items()}
    ros, reference = frames["ros"], frames["reference"]
    assert list(ros["status"]) == ["ok", "ok"], list(ros["reason"])
    for column in ("curve.path_error_mean", "curve.speed_error_mean",
                   "curve.attitude_error_final", "curve.final_path_error"):
        assert np.allclose(ros[column], reference[column], rtol=1e-9, atol=1e-12), column
    assert not np.allclose(ros["curve.speed_error_mean"].iloc[0],
                           ros["curve.speed_error_mean"].iloc[1])


# ---------------------------------------------------------------- a worker's child process

def _child_facts(spec) -> dict:
    """A run target (in the worker's child): where it ran."""
    return {"key": spec.key, "status": "ok", "pid": os.getpid(), "parent": os.getppid(),
            "domain": os.environ.get("ROS_DOMAIN_ID")}


def _die(spec) -> dict:
    """A run target whose process crashes without a word."""
    import signal

    os.kill(os.getpid(), signal.SIGKILL)
    raise AssertionError("unreachable")


def _hang(spec) -> dict:
    """A run target that says it started (a file named by the spec's key), then never
    ends."""
    import time

    Path(spec.key).write_text(str(os.getpid()))
    time.sleep(3600)
    raise AssertionError("unreachable")


def _alive(pid: int) -> bool:
    """Running (a zombie that no init reaps in a container is not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _wait_until(condition, timeout: float = 20.0) -> bool:
    import time

    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _one_spec(tmp_path: Path):
    from trajstab_ros.app import sweep

    return sweep.plan("q2", ["trajectory_manager.speed:=4"], "reference", None, None,
                      duration=0.3).specs[0]


def test_each_worker_runs_in_one_child_of_its_own_on_the_worker_s_domain(tmp_path):
    from conftest import next_domain_pair

    from trajstab_ros.app import sweep
    from trajstab_ros.app.sweep_child import run_in_child

    first = next_domain_pair()
    spec = _one_spec(tmp_path)
    with sweep.dask_client(2, None, (first, 2)) as client:
        workers = client.run(os.getpid)
        facts = {address: [client.submit(run_in_child, spec, _child_facts, pure=False,
                                         workers=[address]).result() for _ in range(3)]
                 for address in workers}
        domain = client.run(lambda: os.environ["ROS_DOMAIN_ID"])
        children = [f["pid"] for runs in facts.values() for f in runs]
    for address, runs in facts.items():
        assert len({f["pid"] for f in runs}) == 1  # started once, kept
        assert {f["parent"] for f in runs} == {workers[address]}
        assert {f["domain"] for f in runs} == {domain[address]}
    assert len(set(children)) == 2
    # The cluster closed: its workers' children are gone with it.
    assert _wait_until(lambda: not any(_alive(pid) for pid in children)), children


def test_a_run_whose_process_dies_is_an_error_row_and_the_next_run_a_new_child(tmp_path):
    from trajstab_ros.app import sweep, sweep_run
    from trajstab_ros.app.sweep_child import run_in_child

    spec = _one_spec(tmp_path)
    with sweep.dask_client(1, None) as client:
        before = client.submit(run_in_child, spec, _child_facts, pure=False).result()
        crashed = client.submit(run_in_child, spec, _die, pure=False).result()
        after = client.submit(run_in_child, spec, pure=False).result()
        again = client.submit(run_in_child, spec, _child_facts, pure=False).result()
    assert crashed["key"] == spec.key and crashed["status"] == sweep_run.ERROR
    assert crashed["reason"] == "the run's process was killed by SIGKILL"
    assert after["status"] == sweep_run.OK and math.isfinite(after["curve.speed_error_mean"])
    assert again["pid"] != before["pid"] and not _alive(before["pid"])


def test_a_sweep_whose_run_process_dies_has_its_row_and_goes_on(tmp_path, monkeypatch):
    """Through ``sweep.sweep``: the dead child's run is an error row among the others."""
    from trajstab_ros.app import sweep, sweep_child, sweep_run

    plan = sweep.plan("q2", ["trajectory_manager.speed:=3,4,5"], "reference", None, None,
                      duration=0.3)
    doomed = plan.specs[1].key

    def run_in_child(spec, target=sweep_run.execute):  # sent to the worker by value
        return sweep_child.run_in_child(spec, _die if spec.key == doomed else target)

    monkeypatch.setattr(sweep_child, "run_in_child", run_in_child)
    with sweep.dask_client(1, None) as client:
        frame, ran = sweep.sweep(plan, client, tmp_path)
    assert ran == 3
    assert list(frame["status"]) == [sweep_run.OK, sweep_run.ERROR, sweep_run.OK]
    assert frame["reason"].iloc[1] == "the run's process was killed by SIGKILL"


def test_a_child_whose_worker_is_killed_mid_run_exits(tmp_path, monkeypatch):
    """A worker SIGKILLed (as a nanny does to one that will not stop) cannot close its
    child's pipe; the child, in the middle of a run, sees its parent gone and exits."""
    import signal

    from trajstab_ros.app import sweep
    from trajstab_ros.app.sweep_child import run_in_child

    monkeypatch.chdir(tmp_path)  # _hang's file
    spec = _one_spec(tmp_path)
    with sweep.dask_client(1, None) as client:
        worker = next(iter(client.run(os.getpid).values()))
        future = client.submit(run_in_child, spec, _hang, pure=False)
        started = tmp_path / spec.key
        assert _wait_until(lambda: started.exists() and started.read_text())
        child = int(started.read_text())
        assert _alive(child)
        os.kill(worker, signal.SIGKILL)
        assert _wait_until(lambda: not _alive(child)), child
        future.cancel()


def _descendants(root: int) -> list[int]:
    """Every process under ``root`` now (from /proc's parent pids)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parent = int((entry / "stat").read_text().rpartition(")")[2].split()[1])
            except (OSError, IndexError, ValueError):  # gone meanwhile
                continue
            children.setdefault(parent, []).append(int(entry.name))
    found, todo = [], [root]
    while todo:
        below = children.get(todo.pop(), [])
        found += below
        todo += below
    return found


def _is_run_process(pid: int) -> bool:
    try:
        return b"trajstab_ros.app.sweep_child" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


@pytest.mark.parametrize("how", ["ctrl-c", "ctrl-c, started with SIGINT ignored",
                                 "sigterm to the command"])
def test_an_interrupted_sweep_keeps_its_table_and_leaves_no_process_behind(tmp_path, how):
    """SIGINT to the command's process group (a terminal's Ctrl-C) while its workers'
    children run: exit 130, the table kept, every process the sweep started gone. Also
    when the command started with SIGINT ignored (a script's background job, as a CI
    runner may start the suite: Python then installs no KeyboardInterrupt handler of its
    own), and for SIGTERM to the command alone (exit 143)."""
    import signal
    import subprocess
    import sys

    from trajstab_ros.app.errors import EXIT_INTERRUPTED, EXIT_TERMINATED

    out = tmp_path / "s"
    ignore_sigint = "ignored" in how
    command = subprocess.Popen(  # ~24 s of runs: still running when interrupted
        [str(Path(sys.executable).with_name("trajstab")), "sweep", "q2", "-p",
         "plant.initial_position[0]:=uniform(17,19)", "--samples", "20", "--seed", "1",
         "--duration", "30", "--workers", "2", "--out", str(out)],
        start_new_session=True, stderr=subprocess.PIPE, text=True,
        preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_sigint
        else (lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)))
    try:
        assert _wait_until(lambda: sum(map(_is_run_process, _descendants(command.pid))) == 2,
                           timeout=60.0)
        started = _descendants(command.pid)
        if how.startswith("sigterm"):
            os.kill(command.pid, signal.SIGTERM)
        else:
            os.killpg(command.pid, signal.SIGINT)
        _, err = command.communicate(timeout=60)
    finally:
        if command.poll() is None:
            os.killpg(command.pid, signal.SIGKILL)
            command.wait()
    expected = EXIT_TERMINATED if how.startswith("sigterm") else EXIT_INTERRUPTED
    assert command.returncode == expected, err
    last = err.strip().splitlines()[-1]
    assert ("terminated" if expected == EXIT_TERMINATED else "interrupted") in last, last
    assert "holds the runs done" in last and (out / "sweep.parquet").exists(), last
    assert _wait_until(lambda: not any(_alive(pid) for pid in started)), \
        [pid for pid in started if _alive(pid)]


# ---------------------------------------------------------------- tune

@pytest.fixture(scope="module")
def q3_tune(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("q3_tune")
    assert cli.main(["tune", "q3", "--param", "attitude_controller.k_w:=0.5:30",
                     "--param", "attitude_controller.k_omega:=1:100:log", "--objective",
                     "curve.attitude_error_final", "--trials", "6", "--seed", "3",
                     "--workers", "2", "--duration", SHORT, "--out", str(out)]) == 0
    return out


def test_the_tuned_params_file_reproduces_the_best_trial(q3_tune, tmp_path):
    study = pd.read_parquet(q3_tune / "study.parquet")
    assert len(study) == 6 and set(study["state"]) == {"COMPLETE"}
    assert study["objective"].nunique() == 6  # the gains reached the runs
    best = study.loc[study["objective"].idxmin()]
    document = yaml.safe_load((q3_tune / "best.yaml").read_text())
    gains = document["/**/attitude_controller"]["ros__parameters"]
    assert (gains["k_w"], gains["k_omega"]) == (best["attitude_controller.k_w"],
                                                best["attitude_controller.k_omega"])
    summary = _run_summary(tmp_path, str(q3_tune / "best.yaml"), [], SHORT, "best_run")
    assert _metrics(summary)["curve.attitude_error_final"] == best["objective"]
    for figure in ("objective.png", "importance.png"):
        assert (q3_tune / figure).read_bytes()[:4] == b"\x89PNG"


def test_the_tuned_file_is_what_launch_gives_every_node(q3_tune):
    """sim.launch.py scenario:=FILE passes the file to each node as --params-file (the
    launch plan); the file holds every parameter each node of the run had."""
    from trajstab_ros.app.launch_plan import sim_plan
    from trajstab_ros.app.overrides import build_setup
    from trajstab_ros.core.scenarios import load_params_file

    best = q3_tune / "best.yaml"
    root = Path(__file__).resolve().parents[1]
    plan = sim_plan(str(best), root / "config", record=False)
    loaded = load_params_file(best)
    assert {n.executable for n in plan.nodes} == set(loaded)
    for node in plan.nodes:
        assert node.parameters[0] == str(best.resolve())
    tuned = build_setup(str(best)).parameters
    preset = build_setup("q3", overrides=[
        f"attitude_controller.k_w:={loaded['attitude_controller']['k_w']!r}",
        f"attitude_controller.k_omega:={loaded['attitude_controller']['k_omega']!r}"],
        duration=float(SHORT)).parameters
    assert tuned == preset


# Minimising q1's mean speed, a trial whose run never got going looks best, so only pruning
# keeps it out: q1 reaches ≈ 0.28 m/s, so speed envelopes below that diverge; its first
# force is ≈ 1.2 kN, so a plant with a lower max_force rejects it and never moves.
@pytest.mark.parametrize("parameter, bounds, status", [
    ("plant.envelope_speed", "0.01:1000:log", "diverged"),
    ("plant.max_force", "100:1e6:log", "rejected"),
])
def test_failed_trials_are_pruned_and_never_chosen(parameter, bounds, status, tmp_path):
    out = tmp_path / "t"
    assert cli.main(["tune", "q1", "--param", f"{parameter}:={bounds}",
                     "--objective", "phi1.speed_mean", "--trials", "8", "--seed", "2",
                     "--workers", "2", "--duration", "1", "--out", str(out)]) == 0
    study = pd.read_parquet(out / "study.parquet")
    pruned = study[study["state"] == "PRUNED"]
    complete = study[study["state"] == "COMPLETE"]
    assert len(pruned) and len(complete)
    assert set(pruned["status"]) == {status}
    assert set(complete["status"]) == {"ok"} and (complete["rejected_commands"] == 0).all()
    if status == "rejected":
        assert (pruned["rejected_commands"] > 0).all()
    assert pruned["objective"].min() < complete["objective"].min()  # would have won
    chosen = yaml.safe_load((out / "best.yaml").read_text())
    node, _, name = parameter.partition(".")
    assert chosen[f"/**/{node}"]["ros__parameters"][name] in set(complete[parameter])


def test_a_tune_rerun_into_its_directory_goes_on_and_a_different_one_is_refused(
        tmp_path, capsys):
    import optuna
    from optuna.distributions import FloatDistribution
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    out = tmp_path / "t"
    tune = ["tune", "q1", "--param", "trajectory_manager.speed:=0.5:3", "--objective",
            "phi1.path_error_mean", "--seed", "3", "--workers", "1", "--duration", "0.5",
            "--out", str(out)]
    assert cli.main([*tune, "--trials", "3"]) == 0
    first = pd.read_parquet(out / "study.parquet")
    # a trial an interrupt left running (asked, never told) is run again, with its values
    journal = JournalStorage(JournalFileBackend(str(out / "study.journal")))
    study = optuna.load_study(study_name="trajstab-tune", storage=journal)
    left = study.ask({"trajectory_manager.speed": FloatDistribution(0.5, 3.0)})
    assert cli.main([*tune, "--trials", "5"]) == 0
    grown = pd.read_parquet(out / "study.parquet")
    assert list(grown["trial"]) == [0, 1, 2, 4, 5]  # 3 was the interrupted one
    assert grown.iloc[3]["trajectory_manager.speed"] == left.params["trajectory_manager.speed"]
    # the earlier trials are the earlier rows, not run again (their wall times kept)
    pd.testing.assert_frame_equal(grown.iloc[:3][first.columns], first)
    capsys.readouterr()
    assert cli.main([*tune, "--trials", "5"]) == 0  # all done: nothing runs
    assert "0 now, 5 from" in capsys.readouterr().out
    pd.testing.assert_frame_equal(pd.read_parquet(out / "study.parquet"), grown)
    other = [a if a != "phi1.path_error_mean" else "phi1.speed_mean" for a in tune]
    assert cli.main([*other, "--trials", "5"]) == EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "objective" in err and "another study" in err


def test_without_the_sweep_extra_the_commands_say_what_to_install(monkeypatch, tmp_path,
                                                                  capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "optuna" else real(name, *a))
    for command in (["sweep", "q1", "-p", "trajectory_manager.speed:=1"],
                    ["tune", "q1", "--param", "trajectory_manager.speed:=1:2",
                     "--objective", "phi1.speed_mean"]):
        code = cli.main([*command, "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err.strip()
        assert code == EXIT_USAGE and len(err.splitlines()) == 1, err
        assert "optuna is not installed" in err and "[sweep]" in err
    assert not (tmp_path / "x").exists()
