"""The baseline of ``monolithic_speedup_vs_baseline``: the commit before the core's
plain-float rewrite, measured in the same run.

``core.reference.run_discrete`` on the Q2 preset, 5 s at 1 kHz (what ``bench_monolithic``
times), in CPU time of the thread (on a shared machine far steadier than wall time).
``trajstab bench`` measures the baseline commit itself in every round when it runs from a
git checkout that holds it (``baseline_tree``: the commit's source extracted with ``git
archive``; then ``measure_tree`` in a child interpreter with only that source on its path),
so the speed-up is a ratio of one run. Without that commit (an installed wheel, a shallow
clone) there is no speed-up: a figure measured on another machine is no denominator, and
the document says why (``BASELINE_ABSENT``).
"""
from __future__ import annotations

import io
import os
import subprocess
import sys
import tarfile
from pathlib import Path

#: The source revision the baseline figure was measured on (git commit).
BASELINE_COMMIT = "962fca0"
#: Why a run has no speed-up when the baseline's source is not at hand.
BASELINE_ABSENT = (f"not measured: the baseline commit {BASELINE_COMMIT} is not in this "
                   "checkout's git history (an installed package or a shallow clone)")


def baseline_tree(into: Path) -> Path | None:
    """The package source at BASELINE_COMMIT, extracted under ``into`` from the git history
    of the checkout this module runs from; None without git, a checkout or that commit."""
    checkout = Path(__file__).resolve().parents[2]
    try:
        archive = subprocess.run(
            ["git", "-C", str(checkout), "archive", "--format=tar", BASELINE_COMMIT,
             "trajstab_ros"], capture_output=True, check=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    tree = into / f"baseline_{BASELINE_COMMIT}"
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(tree, filter="data")
    return tree


def measure_tree(tree: Path, duration: float = 5.0) -> float:
    """CPU-time steps/s of the Q2 monolithic loop (``duration`` s simulated) of the package
    source at ``tree``, in a child interpreter whose path puts that source first."""
    environment = dict(os.environ, PYTHONPATH=str(tree))
    result = subprocess.run([sys.executable, __file__, repr(duration)], env=environment,
                            cwd=tree, capture_output=True, text=True, timeout=600)
    if result.returncode != 0:
        raise RuntimeError(f"the baseline run at {BASELINE_COMMIT} failed: "
                           f"{result.stderr.strip()[-500:]}")
    rate, package = result.stdout.split()
    if not Path(package).is_relative_to(tree):  # e.g. an import hook that wins over the path
        raise RuntimeError(f"the baseline run imported {package}, not the source at {tree}")
    return float(rate)


def _measure(duration: float = 5.0) -> float:
    """CPU-time steps/s of the Q2 monolithic loop (``duration`` s simulated) of the
    trajstab_ros on sys.path."""
    import time

    from trajstab_ros.core import scenarios
    from trajstab_ros.core.config import loop_config_from_parameters
    from trajstab_ros.core.reference import run_discrete

    parameters = {node: dict(values)
                  for node, values in scenarios.get_scenario("q2").parameters.items()}
    parameters["plant"]["duration"] = duration
    loop = loop_config_from_parameters(parameters)
    start = time.thread_time()
    run = run_discrete(loop, duration)
    return (len(run) - 1) / (time.thread_time() - start)


if __name__ == "__main__":  # run as a script: measures whichever tree PYTHONPATH names
    import trajstab_ros

    print(f"{_measure(*(float(arg) for arg in sys.argv[1:2])):.1f}",
          Path(trajstab_ros.__file__).resolve().parent)
