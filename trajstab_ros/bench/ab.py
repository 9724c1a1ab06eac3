"""Interleaved A/B of checkouts of the package: CPU µs per lockstep step, medians.

    python -m trajstab_ros.bench.ab NAME=PATH NAME=PATH ... [--rounds 5] [--steps 4000]
                                    [--cases inprocess,floor_raw,node_work,recording]

Each PATH is a source tree of trajstab_ros (a worktree, or ``git archive <commit>``
unpacked), run with this interpreter and PYTHONPATH=PATH. Every round runs every case once
per tree, the trees' order rotating from round to round, each run in a fresh process, so a
slow phase of a shared machine hits all trees alike. Cases (Q2, 1 kHz, EventsExecutor):

- ``inprocess``: the four real nodes in one process (``bench.cases.bench_inprocess``'s
  graph), the process's CPU time from t_0 out to the plant's end, per step;
- ``floor_raw``: the raw floor graph (``bench.floor``, CDR bytes, nothing computed), the
  same way: the middleware's CPU per step;
- ``node_work``: ``bench.node_work`` (this checkout's loopback on the tree's nodes): the
  nodes' own CPU per step without DDS;
- ``recording``: ``inprocess`` with the tree's Recorder tapping the graph (``trajstab
  run``'s recording; the bench's ``recording_overhead`` case), the bag in a temporary
  directory.

Printed: per tree and case the median µs per step and every round's value, and the ratio
floor_raw / inprocess per round (median): ``inprocess_over_raw_floor`` in CPU time, which
is steadier than the benchmark's wall-time ratio on a loaded machine; with ``recording``
and ``inprocess``, recording / inprocess per round (``recording_overhead`` in CPU time).
Uses $ROS_DOMAIN_ID
(else one of 201..230) for every run, one at a time.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

CASES = ("inprocess", "floor_raw", "node_work", "recording")
NODE_WORK_STEPS = 2000  # per node_work round (it runs 5 and reports the median)


def _child(case: str, steps: int, domain_id: int) -> dict[str, float]:
    """One run of ``inprocess``, ``recording`` or ``floor_raw`` in this process: CPU µs
    per step."""
    import tempfile
    import time
    from pathlib import Path

    from trajstab_ros.bench.floor import floor_nodes
    from trajstab_ros.bench.harness import scenario_parameters, session
    from trajstab_ros.core.plant import dt_ns
    from trajstab_ros.nodes.graph import build_graph, spin_lockstep

    start: dict[str, float] = {}

    def on_start() -> None:
        start["cpu"], start["wall"] = time.process_time(), time.perf_counter()

    with tempfile.TemporaryDirectory() as work, session(domain_id) as ros:
        if case in ("inprocess", "recording"):
            parameters = scenario_parameters(steps, wait_for_subscribers=2)
            recorder = None
            if case == "recording":  # as bench.cases.bench_inprocess(..., bag_directory)
                from trajstab_ros.nodes.recorder import Recorder

                recorder = ros.add(Recorder(Path(work) / "bag", context=ros.context))
            graph = build_graph(ros.context, parameters, collect=False)
            if recorder is not None:
                recorder.tap(graph.nodes)
            plant, nodes = graph.plant, graph.nodes
        else:
            plant, nodes = floor_nodes(ros.context, steps, dt_ns(0.001), True)
        for node in nodes:
            ros.add(node)
        spin_lockstep(plant, ros.executor, stall_timeout=60.0 + steps / 20.0,
                      on_start=on_start)
        cpu, wall = time.process_time() - start["cpu"], time.perf_counter() - start["wall"]
        if getattr(getattr(plant, "stats", None), "timeouts", 0):
            raise RuntimeError("command timeouts: not a lockstep measurement")
    return {"cpu_us": cpu / steps * 1e6, "wall_us": wall / steps * 1e6}


def _run(tree: Path, case: str, steps: int, domain_id: int) -> float:
    """CPU µs per step of one ``case`` run on the checkout at ``tree``."""
    from trajstab_ros.app.processes import node_environment

    if case == "node_work":
        script = Path(__file__).with_name("node_work.py")
        command = [sys.executable, "-P", str(script), "--json", "--steps", str(NODE_WORK_STEPS),
                   "--rounds", "5", "--domain-id", str(domain_id)]
    else:
        command = [sys.executable, "-P", __file__, "--child", case, "--steps", str(steps),
                   "--domain-id", str(domain_id)]
    # -P: the script's directory (bench/, modules named run, table, ...) stays off sys.path
    env = node_environment(domain_id)
    env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    result = subprocess.run(command, env=env, cwd=tree, capture_output=True, text=True,
                            timeout=600)
    if result.returncode != 0:
        raise RuntimeError(f"{tree} {case}: {result.stderr.strip().splitlines()[-1:]}")
    document = json.loads(result.stdout.strip().splitlines()[-1])
    return document["node_work_us_per_step"] if case == "node_work" else document["cpu_us"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("trees", nargs="*", help="NAME=PATH of each checkout")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=4000, help="lockstep steps per run")
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--domain-id", type=int, default=None)
    parser.add_argument("--child", choices=("inprocess", "floor_raw", "recording"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    from trajstab_ros.app.processes import DomainError, pick_domain
    from trajstab_ros.bench.metrics import BENCH_DOMAINS

    try:
        domain_id = args.domain_id if args.domain_id is not None else pick_domain(BENCH_DOMAINS)
    except DomainError as error:
        print(f"ab: {error}", file=sys.stderr)
        return 2
    if args.child:
        print(json.dumps(_child(args.child, args.steps, domain_id)))
        return 0
    cases = [case for case in args.cases.split(",") if case]
    trees = dict(tree.partition("=")[::2] for tree in args.trees)
    problems = ([f"unknown case {case}" for case in cases if case not in CASES]
                + [f"not a source tree: {path}" for path in trees.values()
                   if not (Path(path) / "trajstab_ros" / "__init__.py").is_file()])
    if not trees or args.rounds < 1 or args.steps < 1 or problems:
        print(f"ab: {'; '.join(problems) or 'give NAME=PATH trees, rounds and steps >= 1'}",
              file=sys.stderr)
        return 2
    names = list(trees)
    results: dict[tuple[str, str], list[float]] = {(n, c): [] for n in names for c in cases}
    try:
        for round_index in range(args.rounds):
            order = names[round_index % len(names):] + names[:round_index % len(names)]
            for name in order:
                for case in cases:
                    value = _run(Path(trees[name]).resolve(), case, args.steps, domain_id)
                    results[(name, case)].append(value)
                    print(f"[round {round_index + 1}/{args.rounds}] {name} {case}: "
                          f"{value:.1f} µs/step", flush=True)
    except (RuntimeError, subprocess.TimeoutExpired) as error:
        print(f"ab: {error}", file=sys.stderr)
        return 1
    print(f"\nCPU µs per step, medians of {args.rounds} interleaved rounds")
    for (name, case), values in results.items():
        print(f"{name:>12} {case:>10}: {statistics.median(values):7.1f}   "
              f"({', '.join(f'{v:.1f}' for v in values)})")
    if {"inprocess", "floor_raw"} <= set(cases):
        for name in names:
            ratios = [floor / inprocess for floor, inprocess in
                      zip(results[(name, "floor_raw")], results[(name, "inprocess")],
                          strict=True)]
            print(f"{name:>12} floor_raw / inprocess (CPU): {statistics.median(ratios):.3f}")
    if {"inprocess", "recording"} <= set(cases):
        for name in names:
            ratios = [recording / inprocess for recording, inprocess in
                      zip(results[(name, "recording")], results[(name, "inprocess")],
                          strict=True)]
            print(f"{name:>12} recording / inprocess (CPU): {statistics.median(ratios):.3f}   "
                  f"({', '.join(f'{r:.3f}' for r in ratios)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
