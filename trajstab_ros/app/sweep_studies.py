"""The seed's three studies with ``trajstab sweep`` / ``trajstab tune``, as in docs/sweeps.md
("Sweeps and tuning"): ``python -m trajstab_ros.app.sweep_studies q1|q3|q2mc|all
[--out sweeps] [--figures docs/figures] [--workers N]``.

Each study is the ``trajstab`` command docs/sweeps.md shows (run here through ``cli.main``),
then one figure that sets the table beside what the laws imply:

- ``q1``: ``sweep q1`` over ṡ_d = 0.5 … 5 (10 values, 90 s: φ1, φ2, 10 s of φ3, the speed
  limit of q1_fast so that every speed survives the 80 s switch); |φ| at each segment's
  end and the mean speed error against φ* (root of k_e φ ‖∇φ‖² = −ṡ_d sin θ,
  ‖∇φ‖² = 1 on the line, 4(r² + φ) on a circle) and ṡ_d(1 − cos θ).
- ``q3``: ``tune q3`` on k_w, k_omega (24 trials, the preset's 160 s), the best trial
  re-run from its params file and the seed's gains run beside it: the attitude error and
  the floor |‖n‖ − ‖n_c‖| the law keeps it above (‖n‖ is conserved once ω tracks ω_d; on
  SO(3) the geodesic distance d(R, R_c) ≥ |‖n‖ − ‖n_c‖|).
- ``q2mc``: ``sweep q2`` from 80 start points uniform in the box [−25, 25]² × [−15, 35] m
  around the curve (20 s each): which converge (settled: d < 0.01 m to the end), and the
  settling times.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

Q1_SPEEDS = "linspace(0.5,5,10)"
Q1_DURATION = 90.0
Q3_TRIALS = 24
Q2_SAMPLES = 80
Q2_BOX = {0: (-25.0, 25.0), 1: (-25.0, 25.0), 2: (-15.0, 35.0)}
Q2_DURATION = 20.0


def _cli(argv: list[str]) -> None:
    from trajstab_ros.app import cli

    print("$ trajstab " + " ".join(argv), file=sys.stderr)
    code = cli.main(argv)
    if code != 0:
        raise SystemExit(f"trajstab {argv[0]} exited {code}")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def derived_offset(speed: float, theta: float, k_e: float, spec: dict) -> float:
    """φ* of the field law on one planar path: the root nearest 0 of
    k_e φ ‖∇φ‖² = −ṡ_d sin θ (line: ‖∇φ‖ = 1; circle (x−c)² − r²: ‖∇φ‖² = 4(r² + φ))."""
    rhs = -speed * math.sin(theta) / k_e
    if spec["shape"] == "line":
        return rhs
    r2 = float(spec["radius"]) ** 2
    return (-r2 + math.sqrt(r2 * r2 + rhs)) / 2.0  # φ² + r²φ − rhs/4 = 0


def study_q1(out: Path, figures: Path, workers: int | None) -> dict:
    import pandas as pd

    from trajstab_ros.app.overrides import load_scenario

    directory = out / "q1_speed"
    argv = ["sweep", "q1", "-p", f"trajectory_manager.speed:={Q1_SPEEDS}",
            "-p", "trajectory_manager.max_speed:=20", "--duration", f"{Q1_DURATION:g}",
            "--out", str(directory)]
    _cli(argv + (["--workers", str(workers)] if workers else []))
    table = pd.read_parquet(directory / "sweep.parquet")
    table = table[table["trajectory_manager.max_speed"] == 20].sort_values(
        "trajectory_manager.speed")
    _, parameters = load_scenario("q1")
    manager = parameters["trajectory_manager"]
    theta, k_e = float(manager["theta"]), float(manager["k_e"])
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(13.0, 7.5))
    speeds = table["trajectory_manager.speed"].to_numpy(dtype=float)
    fine = np.linspace(speeds.min(), speeds.max(), 100)
    summary: dict = {"ok": int((table["status"] == "ok").sum()), "runs": len(table)}
    for column, segment in enumerate(manager["segments"]):
        spec = {key.split(".", 1)[1]: value for key, value in manager.items()
                if key.startswith(f"{segment}.")}
        derived = np.array([abs(derived_offset(s, theta, k_e, spec)) for s in fine])
        ax = axes[0, column]
        ax.plot(speeds, table[f"{segment}.final_path_error"], "o", label="|φ| at segment end")
        ax.plot(speeds, table[f"{segment}.path_error_mean"], "s", mfc="none",
                label="mean e (after settling, or all)")
        ax.plot(fine, derived, "k--", label="|φ*| derived")
        ax.set_title(f"{segment} ({spec['shape']})")
        ax.set_xlabel("ṡ_d (m/s)")
        ax.set_ylabel("path error e = |φ|")
        ax.legend(fontsize="small")
        ax.grid(True, alpha=0.3)
        ax = axes[1, column]
        ax.plot(speeds, table[f"{segment}.speed_error_mean"], "o", label="mean ṡ_d − ṡ")
        ax.plot(fine, fine * (1 - math.cos(theta)), "k--", label="ṡ_d (1 − cos θ) derived")
        ax.set_xlabel("ṡ_d (m/s)")
        ax.set_ylabel("speed error (m/s)")
        ax.legend(fontsize="small")
        ax.grid(True, alpha=0.3)
        final = table[f"{segment}.final_path_error"].to_numpy(dtype=float)
        expected = np.array([abs(derived_offset(s, theta, k_e, spec)) for s in speeds])
        summary[segment] = {
            "final_over_derived": [float(x) for x in final / expected],
            "speed_error_over_derived": [
                float(x) for x in table[f"{segment}.speed_error_mean"].to_numpy(dtype=float)
                / (speeds * (1 - math.cos(theta)))]}
    fig.suptitle(f"trajstab sweep q1 -p trajectory_manager.speed:={Q1_SPEEDS} "
                 f"(max_speed 20, {Q1_DURATION:g} s, reference): offset and speed error")
    fig.tight_layout()
    fig.savefig(figures / "sweep_q1_speed.png", dpi=90)
    plt.close(fig)
    return summary


def _attitude_series(bag: Path):
    from trajstab_ros.app.analysis import quaternion_angle
    from trajstab_ros.app.runbag import read_run_bag

    series = read_run_bag(bag).series
    identity = np.tile([0.0, 0.0, 0.0, 1.0], (len(series.t), 1))
    norm_n = quaternion_angle(identity, series.quaternion)  # ‖n‖ of the Euler vector
    norm_c = quaternion_angle(identity, series.target_quaternion)
    return series.t, series.attitude_error, np.abs(norm_n - norm_c), norm_n


def _redraw_tune_figures(study, argv: list[str], figures: Path) -> None:
    """objective.png and importance.png of the stored study (tune.make_figures on an
    Optuna study rebuilt from study.parquet), as tune_q3_*.png."""
    import optuna

    from trajstab_ros.app import cli, tune

    args = cli.build_parser().parse_args(argv)
    tune_plan = tune.plan(args)
    distributions = {b.name: optuna.distributions.FloatDistribution(b.low, b.high, log=b.log)
                     for b in tune_plan.bounds}
    rebuilt = optuna.create_study(direction=tune_plan.direction)
    for row in study.to_dict("records"):
        complete = row["state"] == "COMPLETE"
        rebuilt.add_trial(optuna.trial.create_trial(
            params={name: row[name] for name in distributions}, distributions=distributions,
            value=row["objective"] if complete else None,
            state=optuna.trial.TrialState.COMPLETE if complete
            else optuna.trial.TrialState.PRUNED))
    with tempfile.TemporaryDirectory() as scratch:
        for path in tune.make_figures(rebuilt, study, tune_plan, Path(scratch)):
            shutil.copy(path, figures / f"tune_q3_{path.name}")


def study_q3(out: Path, figures: Path, workers: int | None) -> dict:
    import pandas as pd

    directory = out / "q3_tune"
    argv = ["tune", "q3", "--param", "attitude_controller.k_w:=0.5:50:log",
            "--param", "attitude_controller.k_omega:=1:1000:log",
            "--objective", "curve.attitude_error_final", "--trials", str(Q3_TRIALS),
            "--seed", "1", "--out", str(directory)]
    if not (directory / "study.parquet").exists():  # done (an older one has no journal)
        _cli(argv + (["--workers", str(workers)] if workers else []))
    study = pd.read_parquet(directory / "study.parquet")
    _redraw_tune_figures(study, argv, figures)
    runs = {"seed (k_w = 3, k_omega = 10)": ["q3"],
            "tuned": [str(directory / "best.yaml")]}
    curves = {}
    for label, scenario in runs.items():
        run_dir = directory / ("run_seed" if label.startswith("seed") else "run_best")
        if not (run_dir / "summary.json").exists():
            _cli(["run", *scenario, "--engine", "reference", "--out", str(run_dir)])
        curves[label] = (_attitude_series(run_dir / "bag"),
                         json.loads((run_dir / "summary.json").read_text()))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.0, 5.0))
    summary: dict = {"trials": len(study),
                     "pruned": int((study["state"] != "COMPLETE").sum())}
    for (label, ((t, error, floor, norm_n), run)), color in zip(
            curves.items(), ("tab:blue", "tab:orange"), strict=True):
        ax.semilogy(t, np.maximum(error, 1e-12), color=color, label=f"{label}: error")
        ax.semilogy(t, np.maximum(floor, 1e-12), "--", color=color,
                    label=f"{label}: |‖n‖ − ‖n_c‖| (the floor)")
        segment = run["metrics"]["segments"][0]
        gains = run["parameters"]["attitude_controller"]
        summary[label] = {"k_w": gains["k_w"], "k_omega": gains["k_omega"],
                          "final_error": segment["attitude_error_final"],
                          "final_floor": float(floor[-1]), "norm_n_final": float(norm_n[-1]),
                          "norm_n_min": float(norm_n.min())}
    best = study.loc[study["objective"].idxmin()]
    summary["best_trial_objective"] = float(best["objective"])
    summary["rerun_equals_best"] = summary["tuned"]["final_error"] == float(best["objective"])
    ax.set_ylim(1e-3, 1.5)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("attitude error (rad)")
    ax.set_title("q3 attitude: seed gains against trajstab tune's best (160 s, reference)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(figures / "tune_q3_attitude.png", dpi=90)
    plt.close(fig)
    return summary


def study_q2mc(out: Path, figures: Path, workers: int | None) -> dict:
    import pandas as pd

    directory = out / "q2_montecarlo"
    argv = ["sweep", "q2"]
    for index, (low, high) in Q2_BOX.items():
        argv += ["-p", f"plant.initial_position[{index}]:=uniform({low:g},{high:g})"]
    argv += ["--samples", str(Q2_SAMPLES), "--seed", "1", "--duration", f"{Q2_DURATION:g}",
             "--out", str(directory)]
    _cli(argv + (["--workers", str(workers)] if workers else []))
    table = pd.read_parquet(directory / "sweep.parquet")
    converged = (table["status"] == "ok") & (table["curve.settled"] == True)  # noqa: E712
    x = table["plant.initial_position[0]"].to_numpy(dtype=float)
    y = table["plant.initial_position[1]"].to_numpy(dtype=float)
    radius = np.hypot(x, y)
    settle = table.loc[converged, "curve.settling_time"].to_numpy(dtype=float)
    plt = _plt()
    fig, (left, right) = plt.subplots(1, 2, figsize=(12.0, 5.0))
    circle = np.linspace(0, 2 * np.pi, 200)
    left.plot(20 * np.cos(circle), 20 * np.sin(circle), "k--", lw=1, label="cylinder r = 20")
    for mask, style, label in ((converged, "o", "converged"),
                               (~converged & (table["status"] == "ok"), "s",
                                "not settled in 20 s"),
                               (table["status"] != "ok", "x", "diverged / failed")):
        left.plot(x[mask], y[mask], style, label=f"{label} ({int(mask.sum())})")
    left.set_aspect("equal")
    left.set_xlabel("x0 (m)")
    left.set_ylabel("y0 (m)")
    left.set_title("start points (z0 uniform in [−15, 35] m)")
    left.legend(fontsize="small", loc="upper right")
    # The plane error e2 = z + y − 10 obeys ë2 + √2 ė2 + 10√2 e2 = 0 from rest: its
    # envelope |e2_0| √(1 + (σ/ω)²) e^(−σt) falls below √2 · 0.01 (d < 0.01 m from the
    # plane) at the time drawn; the cylinder's double pole at −20 s⁻¹ is done long before.
    z = table["plant.initial_position[2]"].to_numpy(dtype=float)
    e2 = np.abs(z + y - 10.0)
    sigma, omega = math.sqrt(2) / 2, math.sqrt(10 * math.sqrt(2) - 0.5)
    bound = np.log(e2 * math.sqrt(1 + (sigma / omega) ** 2) / (math.sqrt(2) * 0.01)) / sigma
    right.semilogx(e2[converged], settle, "o", label="measured")
    order = np.argsort(e2)
    right.semilogx(e2[order], bound[order], "k--",
                   label="plane mode's envelope reaches 0.01 m (derived)")
    right.set_xlabel("|e2(0)| = |z0 + y0 − 10| (m)")
    right.set_ylabel("settling time (s): d < 0.01 m from then on")
    right.legend(fontsize="small")
    right.grid(True, which="both", alpha=0.3)
    right.set_title(f"{converged.sum()} of {len(table)} converged; median settling "
                    f"{np.median(settle):.1f} s" if len(settle) else "none converged")
    fig.suptitle(f"Monte-Carlo of q2: {Q2_SAMPLES} starts, {Q2_DURATION:g} s each")
    fig.tight_layout()
    fig.savefig(figures / "sweep_q2_montecarlo.png", dpi=90)
    plt.close(fig)
    reasons = table.loc[table["status"] != "ok", "reason"].astype(str)
    return {"runs": len(table), "converged": int(converged.sum()),
            "diverged": int((table["status"] == "diverged").sum()),
            "error": int((table["status"] == "error").sum()),
            "not_settled": int((~converged & (table["status"] == "ok")).sum()),
            "settling_time": {q: float(np.quantile(settle, p)) for q, p in
                              (("min", 0), ("median", 0.5), ("p90", 0.9), ("max", 1))}
            if len(settle) else None,
            "radius_of_failures": sorted(float(r) for r in radius[~converged]),
            "settle_below_envelope": int(np.sum(settle <= bound[converged] + 1e-9)),
            "settle_over_envelope": {
                "min": float(np.min(settle / bound[converged])),
                "max": float(np.max(settle / bound[converged]))} if len(settle) else None,
            "reasons": sorted(set(r.split(":")[0][:60] for r in reasons))}


STUDIES = {"q1": study_q1, "q3": study_q3, "q2mc": study_q2mc}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trajstab_ros.app.sweep_studies",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("study", choices=[*STUDIES, "all"])
    parser.add_argument("--out", default="sweeps", help="where the sweeps go")
    parser.add_argument("--figures", default="docs/figures", help="where the figures go")
    parser.add_argument("--workers", type=int, help="local workers (default: core count)")
    args = parser.parse_args(argv)
    out, figures = Path(args.out), Path(args.figures)
    out.mkdir(parents=True, exist_ok=True)
    figures.mkdir(parents=True, exist_ok=True)
    for name in STUDIES if args.study == "all" else [args.study]:
        summary = STUDIES[name](out, figures, args.workers)
        (out / f"study_{name}.json").write_text(json.dumps(summary, indent=2) + "\n")
        print(json.dumps({name: summary}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
