"""The recorded baseline of ``monolithic_speedup_vs_baseline`` (issue 14).

``core.reference.run_discrete`` on the Q2 preset, 5 s at 1 kHz (what ``bench_monolithic``
times), at the commit before the core's plain-float rewrite. Measured in CPU time of the
thread (on an idle machine the same as wall time; on a shared one far steadier), five
rounds interleaved with a later commit, medians:

    git worktree add /tmp/baseline 962fca0
    for tree in /tmp/baseline .; do
        PYTHONPATH=$tree python trajstab_ros/bench/baseline.py; done   # five times

gave 11,122 steps/s at 962fca0 and 24,003 steps/s at 1981b49 (2.16x), load average 0.5 (an
earlier measurement under a load average of 9 gave 9,124 and 21,884, 2.40x). A speed-up the
bench reports against it (its thread CPU time, as here) is a ratio across two runs of a
shared machine: read it as ±20 %.
"""
from __future__ import annotations

#: The source revision the baseline figure was measured on (git commit).
BASELINE_COMMIT = "962fca0"
#: Median steps/s (CPU time) of the Q2 monolithic loop at BASELINE_COMMIT.
BASELINE_MONOLITHIC_STEPS_PER_S = 11122.0
#: Where, when and how.
BASELINE_MEASURED = ("2026-12-16, 2-core x86_64 VM, Python 3.11, thread CPU time, medians "
                     "of 5 rounds interleaved with 1981b49 (24,003 steps/s), load average 0.5")


def _measure() -> float:
    """CPU-time steps/s of the Q2 monolithic loop of the trajstab_ros on sys.path."""
    import time

    from trajstab_ros.core import scenarios
    from trajstab_ros.core.config import loop_config_from_parameters
    from trajstab_ros.core.reference import run_discrete

    parameters = {node: dict(values)
                  for node, values in scenarios.get_scenario("q2").parameters.items()}
    parameters["plant"]["duration"] = 5.0
    loop = loop_config_from_parameters(parameters)
    start = time.thread_time()
    run = run_discrete(loop, 5.0)
    return (len(run) - 1) / (time.thread_time() - start)


if __name__ == "__main__":  # run as a script: measures whichever tree PYTHONPATH names
    print(f"{_measure():.0f}")
