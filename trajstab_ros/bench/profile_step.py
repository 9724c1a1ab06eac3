"""Where the in-process lockstep step spends its time: py-spy on the four real nodes.

    python -m trajstab_ros.bench.profile_step [--steps 20000] [--seconds 8] [--executor ...]

A child process runs ``trajstab_ros.bench.cases.bench_inprocess`` (Q2, 1 kHz, one executor);
once t_0 is out, ``py-spy record --native`` attaches to it for ``--seconds`` and every
sample is put in one category (below). Printed: the categories' shares of the step and
the functions with the most self time. py-spy is in the ``test`` extra; attaching needs
ptrace rights (root, or kernel.yama.ptrace_scope = 0).

Categories, from the sample's innermost frame:
- DDS / rmw / rcl: Fast DDS, the rmw layer, rcl (write, deliver, take, wake-ups);
- CDR (de)serialization: typesupport code that turns C structs into CDR and back;
- rosidl py<->C: the generated converters between Python message objects and C structs;
- executor and rclpy C++: the (Events)Executor and rclpy's pybind layer;
- message objects: the generated Python message classes (construction, setters), split
  into those the nodes build to publish and those rclpy builds for a received message;
- rclpy Python: rclpy's Python layer (publish wrapper, executor in Python);
- conversions: trajstab_ros/contract/codec.py (CDR bytes <-> numpy, checks);
- node callbacks: the rest of trajstab_ros/nodes (pairing, diagnostics, bookkeeping);
- core math: trajstab_ros/core (laws, plant step), numpy calls made from it included;
- recorder and bag writer (with ``--record``: a Recorder on every contract topic);
- time in numpy, libpython and libc (malloc, locks) goes to the code that called it.
"""
from __future__ import annotations

import argparse
import collections
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from trajstab_ros.app.processes import DomainError, node_environment, pick_domain

CORE = "core math (trajstab_ros/core, numpy included)"
CONVERSIONS = "CDR <-> numpy conversions (contract/codec.py)"
CALLBACKS = "node callbacks (pairing, diagnostics, bookkeeping)"
MESSAGES = "message objects built by the nodes (generated Python classes)"
MESSAGES_TAKE = "message objects built on take (deserialization to Python)"
RCLPY_PY = "rclpy Python layer"
EXECUTOR = "executor and rclpy C++ (pybind)"
ROSIDL = "rosidl py<->C message conversion"
CDR = "CDR (de)serialization"
DDS = "DDS / rmw / rcl (write, deliver, take, wake-ups)"
RECORDING = "recorder and bag writer (nodes/recorder.py, bag/, mcap)"
OTHER = "other"
# Where the executor is spun from: the one lockstep loop and the benchmark's cases.
SPIN_LOOPS = ("trajstab_ros/nodes/graph.py", "trajstab_ros/bench/")


def _python_owner(frame: str) -> str | None:
    """The category of a Python frame ``func (path:line)``, or None to look further out."""
    if "(" not in frame or ".py:" not in frame:
        return None
    path = frame.rsplit("(", 1)[1]
    if any(part in path for part in ("trajstab_ros/nodes/recorder.py", "trajstab_ros/bag/",
                                     "mcap/")):
        return RECORDING
    if "trajstab_ros/core/" in path:
        return CORE
    if "trajstab_ros/contract/codec.py" in path:
        return CONVERSIONS
    if any(part in path for part in SPIN_LOOPS):
        return EXECUTOR  # the spin call: below it is the executor
    if "trajstab_ros/nodes/" in path:
        return CALLBACKS
    if "/msg/_" in path:
        return MESSAGES
    if "rclpy/" in path:
        return RCLPY_PY
    return None  # numpy's Python wrappers, importlib, ...: the caller owns it


def _native_category(frame: str) -> str | None:
    """The category of a native frame, or None when its caller owns it (numpy, libpython,
    libc/libstdc++: malloc, locks, condition variables)."""
    if "convert_to_py" in frame or "convert_from_py" in frame or "rosidl_generator_py" in frame:
        return ROSIDL
    if "typesupport" in frame or "fastcdr" in frame or "serialize" in frame.lower():
        return CDR
    if any(lib in frame for lib in ("fastrtps", "fastdds", "eprosima", "librmw", "rmw_",
                                    "librcl.so", "librcutils")):
        return DDS
    if "_rclpy_pybind11" in frame:
        return EXECUTOR
    return None


def categorise(stack: list[str]) -> str:
    """The category of one sample (``stack``: outermost frame first)."""
    for depth in range(len(stack) - 1, -1, -1):
        frame = stack[depth]
        is_python = ".py:" in frame
        category = _python_owner(frame) if is_python else _native_category(frame)
        if category == MESSAGES and any("convert_to_py" in f for f in stack[:depth]):
            return MESSAGES_TAKE
        if category is not None:
            return category
    return OTHER


def read_raw(path: Path) -> list[tuple[list[str], int]]:
    """py-spy's ``--format raw`` output: (frames outermost first, sample count) per line."""
    samples = []
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if stack and count.isdigit():
            samples.append((stack.split(";"), int(count)))
    return samples


def in_numpy(stack: list[str]) -> bool:
    """The sample is inside numpy (its C core or its Python wrappers)."""
    return any("numpy/" in frame or "openblas" in frame for frame in stack)


def breakdown(samples: list[tuple[list[str], int]]) -> tuple[int, collections.Counter,
                                                             collections.Counter,
                                                             collections.Counter]:
    """(total samples, samples per category, of those inside numpy per category, self
    samples per leaf frame)."""
    categories: collections.Counter = collections.Counter()
    numpy_share: collections.Counter = collections.Counter()
    leaves: collections.Counter = collections.Counter()
    total = 0
    for stack, count in samples:
        total += count
        category = categorise(stack)
        categories[category] += count
        if in_numpy(stack):
            numpy_share[category] += count
        leaves[stack[-1]] += count
    return total, categories, numpy_share, leaves


def report(samples: list[tuple[list[str], int]], top: int = 15) -> str:
    total, categories, numpy_share, leaves = breakdown(samples)
    if total == 0:
        return "no samples"
    lines = [f"{total} samples", "", "share  numpy  category"]
    lines += [f"{100 * n / total:5.1f}%  {100 * numpy_share[name] / total:4.1f}%  {name}"
              for name, n in categories.most_common()]
    lines.append(f"numpy in all: {100 * sum(numpy_share.values()) / total:.1f}%")
    lines += ["", f"top {top} self time"]
    lines += [f"{100 * n / total:5.1f}%  {name}" for name, n in leaves.most_common(top)]
    return "\n".join(lines)


def _child(args: argparse.Namespace) -> int:
    """Run the in-process lockstep graph; print STARTED when t_0 is out."""
    from trajstab_ros.bench.cases import bench_inprocess

    with tempfile.TemporaryDirectory() as directory:
        bag = Path(directory) / "bag" if args.record else None
        steps_per_s = bench_inprocess(
            args.executor, args.steps, args.domain_id, bag_directory=bag,
            on_start=lambda: print("STARTED", flush=True))
    print(f"RESULT {steps_per_s:.1f}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20000, help="lockstep steps to run")
    parser.add_argument("--seconds", type=int, default=8, help="py-spy sampling time")
    parser.add_argument("--rate", type=int, default=250, help="py-spy samples per second")
    parser.add_argument("--executor", default="EventsExecutor",
                        choices=("EventsExecutor", "SingleThreadedExecutor"))
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS domain of the profiled graph (default $ROS_DOMAIN_ID or "
                             "one of 201..230)")
    parser.add_argument("--record", action="store_true",
                        help="with a Recorder on every contract topic (recording overhead)")
    parser.add_argument("--raw", type=Path, default=None,
                        help="keep py-spy's raw output here (else a temporary file)")
    parser.add_argument("--analyse", type=Path, default=None,
                        help="only categorise an existing raw file")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return _child(args)
    if args.analyse is not None:
        print(report(read_raw(args.analyse)))
        return 0
    if args.domain_id is None:
        from trajstab_ros.bench.metrics import BENCH_DOMAINS

        try:
            args.domain_id = pick_domain(BENCH_DOMAINS)
        except DomainError as error:
            print(f"profile_step: {error}", file=sys.stderr)
            return 2

    py_spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    if not Path(py_spy).exists():
        print("profile_step: py-spy not found (pip install py-spy, or the test extra)",
              file=sys.stderr)
        return 2
    child = subprocess.Popen(
        [sys.executable, "-m", "trajstab_ros.bench.profile_step", "--child",
         "--steps", str(args.steps), "--executor", args.executor,
         "--domain-id", str(args.domain_id), *(["--record"] if args.record else [])],
        stdout=subprocess.PIPE, text=True, env=node_environment(args.domain_id))
    raw = args.raw or Path(tempfile.mkstemp(prefix="profile_step_", suffix=".txt")[1])
    try:
        for line in child.stdout:
            if line.startswith("STARTED"):
                break
        else:
            print("profile_step: the graph did not start", file=sys.stderr)
            return 1
        time.sleep(0.5)  # past the first steps
        subprocess.run([py_spy, "record", "--native", "--pid", str(child.pid),
                        "--duration", str(args.seconds), "--rate", str(args.rate),
                        "--format", "raw", "--output", str(raw)], check=True,
                       stdout=subprocess.DEVNULL)
        rest = child.stdout.read()
        child.wait()
        print(report(read_raw(raw)))
        for line in rest.splitlines():
            if line.startswith("RESULT"):
                print(f"\nsteps/s while profiled: {line.split()[1]}")
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGINT)
            child.wait()
        if args.raw is None:
            raw.unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
