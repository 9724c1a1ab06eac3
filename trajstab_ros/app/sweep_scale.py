"""How ``trajstab sweep`` scales, measured: ``python -m trajstab_ros.app.sweep_scale``.

The same RUNS reference runs of Q2 (DURATION simulated s each; the start's x drawn
uniformly in [17, 19] m, seed 0, so that no two runs are equal), cut into ROUNDS chunks,
three ways per chunk:

1. bare: ``sweep_run.execute`` of each run of the chunk in turn, in a plain child process (one
   thread, no Dask imported, started once);
2. ``sweep.sweep`` of the chunk into a fresh directory on a LocalCluster of 1 worker, and
3. of 2 workers (``sweep.dask_client``; both clusters started once, before the rounds):
   scheduling, each worker handing its runs to its child process
   (``sweep_child.run_in_child``) and the Parquet table written as rows arrive included.

The three take turns within each round, in an order that rotates from round to round, so
that a shared machine's load changes and any order effect fall on each alike (measured in
blocks, one after the other, a busy spell on one block read as its overhead). Printed (and
written to OUT/scale.json): wall s and runs/s of each (sums over the rounds), the speed-up
of 2 workers over 1 and the machinery's overhead (1 worker against bare) as the medians of
the per-round ratios, the same overhead in the runs' own CPU time (the rows' ``cpu_time``,
which a busy machine's waiting does not inflate), the clusters' start-up, and the load
average (``os.getloadavg``) before and after. On an idle machine with 2 cores the
speed-up should be >= 1.8 and the overhead <= 10 %.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import ExitStack
from pathlib import Path

BARE = "bare"


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _bare_chunk(specs: list) -> tuple[float, list[dict]]:
    """In the bare child: each run in turn; (wall s, rows)."""
    from trajstab_ros.app import sweep_run

    started = time.perf_counter()
    rows = [sweep_run.execute(spec) for spec in specs]
    return time.perf_counter() - started, rows


def measure(runs: int, duration: float, workers: list[int], out: Path,
            rounds: int = 10) -> dict:
    from trajstab_ros.app import sweep, sweep_run
    from trajstab_ros.app.sweep_child import run_in_child

    plan = sweep.plan("q2", ["plant.initial_position[0]:=uniform(17,19)"], "reference",
                      samples=runs, seed=0, duration=duration)
    rounds = max(1, min(rounds, runs))
    bounds = [round(i * runs / rounds) for i in range(rounds + 1)]
    result: dict = {"runs": runs, "duration": duration, "rounds": rounds,
                    "cores": os.cpu_count(), "load_before": _load(),
                    "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    print(f"sweep_scale: {runs} reference runs of q2, {duration:g} s each, in {rounds} "
          f"interleaved rounds; load average {result['load_before']} on {os.cpu_count()} "
          "cores", file=sys.stderr)
    modes = [BARE, *(f"workers_{n}" for n in workers)]
    walls: dict[str, list[float]] = {m: [] for m in modes}
    cpus: dict[str, list[float]] = {m: [] for m in modes}  # the runs' own thread CPU s
    ok = {m: 0 for m in modes}
    with ExitStack() as stack:
        bare = stack.enter_context(ProcessPoolExecutor(
            1, mp_context=multiprocessing.get_context("spawn")))
        clients = {}
        for n in workers:
            started = time.perf_counter()
            clients[f"workers_{n}"] = stack.enter_context(sweep.dask_client(n, None))
            result[f"workers_{n}_start"] = time.perf_counter() - started

        def chunk(a: int, b: int) -> sweep.Sweep:
            return sweep.Sweep(plan.scenario, plan.engine, plan.axes, plan.points[a:b],
                               plan.specs[a:b])

        # Imports (the package in each process, pyarrow here) before the clock: one run
        # each, not counted.
        bare.submit(_bare_chunk, plan.specs[:1]).result()
        for client in clients.values():
            client.run(run_in_child, plan.specs[0])  # every worker's child started
        with tempfile.TemporaryDirectory(prefix="sweep-scale-warm-", dir=out) as scratch:
            import pandas as pd

            pd.DataFrame({"key": ["k"]}).to_parquet(Path(scratch) / "t.parquet")
        for r in range(rounds):
            chunk_r = chunk(bounds[r], bounds[r + 1])
            for mode in modes[r % len(modes):] + modes[:r % len(modes)]:
                if mode == BARE:
                    wall, rows = bare.submit(_bare_chunk, chunk_r.specs).result()
                else:
                    with tempfile.TemporaryDirectory(prefix=f"sweep-scale-{mode}-",
                                                     dir=out) as scratch:
                        started = time.perf_counter()
                        frame, _ = sweep.sweep(chunk_r, clients[mode], Path(scratch))
                        wall = time.perf_counter() - started
                    rows = frame.to_dict("records")
                ok[mode] += sum(row["status"] == sweep_run.OK for row in rows)
                walls[mode].append(wall)
                cpus[mode].append(sum(row["cpu_time"] for row in rows))
            print(f"  round {r + 1}/{rounds}: " + ", ".join(
                f"{m} {walls[m][-1]:.1f} s" for m in modes), file=sys.stderr)
    for mode in modes:
        total = sum(walls[mode])
        result[mode] = {"wall": total, "runs_per_s": runs / total, "ok": ok[mode],
                        "cpu_per_run": sum(cpus[mode]) / runs, "round_walls": walls[mode]}
        print(f"  {mode}: {total:.1f} s, {runs / total:.3f} runs/s", file=sys.stderr)

    def median_ratio(a: str, b: str, of: dict[str, list[float]] = walls) -> float:
        return statistics.median(x / y for x, y in zip(of[a], of[b], strict=True))

    if "workers_1" in walls:
        result["overhead_vs_bare"] = median_ratio("workers_1", BARE) - 1.0
        # The same runs' CPU: what the worker costs a run, whatever the machine's load.
        result["cpu_overhead_vs_bare"] = median_ratio("workers_1", BARE, cpus) - 1.0
    if "workers_1" in walls and "workers_2" in walls:
        result["speedup_2_over_1"] = median_ratio("workers_1", "workers_2")
        result["speedup_2_over_bare"] = median_ratio(BARE, "workers_2")
    result["load_after"] = _load()
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trajstab_ros.app.sweep_scale",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--duration", type=float, default=5.0, help="simulated s per run")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rounds", type=int, default=10,
                        help="interleaved rounds the runs are cut into (default 10)")
    parser.add_argument("--out", default="sweeps/scale", help="where scale.json goes")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = measure(args.runs, args.duration, args.workers, out, args.rounds)
    (out / "scale.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
