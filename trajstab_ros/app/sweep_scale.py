"""How ``trajstab sweep`` scales, measured: ``python -m trajstab_ros.app.sweep_scale``.

The same RUNS reference runs of Q2 (DURATION simulated s each; the start's x drawn
uniformly in [17, 19] m, seed 0, so that no two runs are equal) three ways:

1. a bare loop: ``sweep.execute`` of each run in turn, in this process (no Dask, no table);
2. ``sweep.sweep`` on a fresh LocalCluster of 1 worker, then of 2 (each from the cluster's
   start to its close: scheduling, the Parquet table written as rows arrive, all of it).

Printed (and written to OUT/scale.json): wall s and runs/s of each, the speed-up of 2
workers over 1, the machinery's overhead (1 worker against the bare loop), and the load
average (``os.getloadavg``, as ``uptime`` shows it) before and after. On an idle machine
with 2 cores the speed-up should be >= 1.8 and the overhead <= 10 %; on a busy one the
load says why not.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def measure(runs: int, duration: float, workers: list[int], out: Path) -> dict:
    from trajstab_ros.app import sweep

    plan = sweep.plan("q2", ["plant.initial_position[0]:=uniform(17,19)"], "reference",
                      samples=runs, seed=0, duration=duration)
    result: dict = {"runs": runs, "duration": duration, "cores": os.cpu_count(),
                    "load_before": _load(), "date": time.strftime("%Y-%m-%d %H:%M UTC",
                                                                  time.gmtime())}
    print(f"sweep_scale: {runs} reference runs of q2, {duration:g} s each; load average "
          f"{result['load_before']} on {os.cpu_count()} cores", file=sys.stderr)
    started = time.perf_counter()
    statuses = [sweep.execute(spec)["status"] for spec in plan.specs]
    bare = time.perf_counter() - started
    result["bare_loop"] = {"wall": bare, "runs_per_s": runs / bare,
                           "ok": statuses.count(sweep.OK)}
    print(f"  bare loop: {bare:.1f} s, {runs / bare:.3f} runs/s", file=sys.stderr)
    for n in workers:
        with tempfile.TemporaryDirectory(prefix=f"sweep-scale-{n}-", dir=out) as scratch:
            started = time.perf_counter()
            with sweep.dask_client(n, None) as client:
                frame, ran = sweep.sweep(plan, client, Path(scratch))
            wall = time.perf_counter() - started
        result[f"workers_{n}"] = {"wall": wall, "runs_per_s": runs / wall, "ran": ran,
                                  "ok": int((frame["status"] == sweep.OK).sum())}
        print(f"  {n} worker(s): {wall:.1f} s, {runs / wall:.3f} runs/s", file=sys.stderr)
    if "workers_1" in result:
        result["overhead_vs_bare"] = result["workers_1"]["wall"] / bare - 1.0
    if "workers_1" in result and "workers_2" in result:
        result["speedup_2_over_1"] = (result["workers_1"]["wall"]
                                      / result["workers_2"]["wall"])
    result["load_after"] = _load()
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trajstab_ros.app.sweep_scale",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--duration", type=float, default=5.0, help="simulated s per run")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--out", default="sweeps/scale", help="where scale.json goes")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = measure(args.runs, args.duration, args.workers, out)
    (out / "scale.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
