"""The benchmark cannot rot: every case runs briefly (``--quick``) through ``trajstab bench``.

No timing assertions: the figures must only exist, be finite and have the right sign.
Also: bad arguments are refused with a one-line reason, and the profiler's sample
categories are stable (pure function on synthetic py-spy stacks).
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import next_domain_id

from trajstab_ros.app.processes import domain_after
from trajstab_ros.bench import harness, metrics, profile_step
from trajstab_ros.bench.baseline import BASELINE_COMMIT
from trajstab_ros.bench.cli import main as bench_main
from trajstab_ros.core import build as core_build


def _trajstab() -> list[str]:
    """The ``trajstab`` console script beside this interpreter (what ``make bench`` runs)."""
    script = Path(sys.executable).parent / "trajstab"
    return [str(script)] if script.exists() else [sys.executable, "-m", "trajstab_ros.app.cli"]


@pytest.mark.timeout(180)
def test_quick_benchmark_writes_every_field(tmp_path, subprocess_env, domain_id) -> None:
    # The multi-process cases use the two domains after ours: keep them from later tests.
    next_domain_id()
    next_domain_id()
    out = tmp_path / "bench.json"
    result = subprocess.run(
        [*_trajstab(), "bench", "--quick", "--out", str(out), "--domain-id", str(domain_id)],
        env=subprocess_env, cwd=tmp_path, capture_output=True, text=True, timeout=170)
    assert result.returncode == 0, result.stderr[-3000:]

    document = json.loads(out.read_text())
    for name in metrics.METRIC_NAMES:
        assert name in document, f"{name} missing from the JSON"
        value = document[name]
        assert isinstance(value, float) and math.isfinite(value), (name, value)
        if name == "realtime_missed_deadline_ratio":
            assert 0.0 <= value <= 1.0
        else:
            assert value > 0.0, (name, value)
        assert name in result.stdout  # the table has a row for it
    assert set(document["executors"]) == set(metrics.EXECUTORS)
    for executor, figures in document["executors"].items():
        assert set(figures) == set(metrics.PER_EXECUTOR), executor
        assert all(math.isfinite(v) and v > 0 for v in figures.values()), executor
    # The top-level in-process figures are the EventsExecutor's.
    assert document["lockstep_inprocess_steps_per_s"] == \
        document["executors"][metrics.EVENTS]["lockstep_inprocess_steps_per_s"]
    assert document["settings"]["quick"] is True and document["settings"]["repeats"] == 1
    assert all(len(series) == 1 for series in document["samples"].values())
    # The issue-14 ratios are what they say, from the same round's figures.
    samples = {key: series[0] for key, series in document["samples"].items()}
    assert document["inprocess_over_raw_floor"] == pytest.approx(
        samples[f"{metrics.EVENTS}/lockstep_inprocess_steps_per_s"]
        / samples["floor_raw_steps_per_s"], rel=1e-12)
    baseline = document["settings"]["baseline"]
    assert baseline["commit"] == BASELINE_COMMIT
    assert document["monolithic_speedup_vs_baseline"] == pytest.approx(
        samples["monolithic_cpu_steps_per_s"] / baseline["monolithic_steps_per_s"], rel=1e-12)
    # The build of the core that ran: the one this interpreter selects (same environment).
    assert document["settings"]["core_build"] == {"active": core_build.ACTIVE,
                                                  "reason": core_build.REASON}


@pytest.mark.parametrize("args, reason", [
    (["--repeats", "0"], "must be at least 1"),
    (["--cases", "floor,warp"], "unknown warp"),
    (["--executors", "MultiThreadedExecutor"], "unknown MultiThreadedExecutor"),
])
def test_bad_arguments_are_refused(args, reason, tmp_path) -> None:
    result = subprocess.run([sys.executable, "-m", "trajstab_ros.bench", *args],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert reason in result.stderr
    assert "Traceback" not in result.stderr


def test_unwritable_output_is_a_clear_error(tmp_path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = blocker / "bench.json"
    code = bench_main(["--cases", "bag", "--quick", "--out", str(out)])
    assert code == 1
    errors = [line for line in capsys.readouterr().err.splitlines()
              if line.startswith("trajstab bench: error:")]
    assert len(errors) == 1 and f"cannot write {out}" in errors[0], errors


def test_a_domain_in_use_is_refused(ros_context, domain_id) -> None:
    from rclpy.node import Node

    node = Node("someone_else", context=ros_context)
    try:
        with pytest.raises(harness.BenchError, match="in use by /someone_else"):
            harness.check_domain_free(domain_id)
    finally:
        node.destroy_node()


def test_domains_wrap_within_the_valid_range() -> None:
    assert domain_after(77, 1) == 78
    assert domain_after(232, 1) == 1  # 0 is everyone's default: never picked
    assert domain_after(231, 2) == 1


def test_profiler_categories() -> None:
    profile = profile_step
    spin = "spin_lockstep (trajstab_ros/nodes/graph.py:184)"
    callback = "TrajectoryManagerNode._answer (trajstab_ros/nodes/trajectory_manager.py:101)"
    cases = {
        profile.CORE: [spin, callback, "step (trajstab_ros/core/plant.py:150)",
                       "ufunc_generic_fastcall (numpy/_core/_multiarray_umath.so)"],
        profile.CONVERSIONS: [spin, callback,
                              "require_finite (trajstab_ros/contract/codec.py:306)",
                              "all (numpy/_core/fromnumeric.py:2634)"],
        profile.DDS: [spin, "Publisher.publish (rclpy/publisher.py:70)", "0x1 (rclpy/_rclpy_"
                      "pybind11.so)", "rcl_publish (librcl.so)",
                      "eprosima::fastdds::dds::DataWriterImpl::write (libfastrtps.so.2.14)"],
        profile.MESSAGES: [spin, callback, "Header.__init__ (std_msgs/msg/_header.py:95)",
                           "_handle_fromlist (<frozen importlib._bootstrap>:1229)"],
        profile.MESSAGES_TAKE: [spin, "0x2 (rclpy/_rclpy_pybind11.so)",
                                "geometry_msgs__msg__twist__convert_to_py (libgeometry_msgs__"
                                "rosidl_generator_py.so)",
                                "Twist.__init__ (geometry_msgs/msg/_twist.py:98)"],
        profile.ROSIDL: [spin, "std_msgs__msg__header__convert_to_py (libstd_msgs__rosidl_"
                         "generator_py.so)"],
        profile.EXECUTOR: [spin, "0x3 (rclpy/_rclpy_pybind11.so)"],
    }
    for expected, stack in cases.items():
        assert profile.categorise(stack) == expected, stack
    total, categories, numpy_share, _ = profile.breakdown(
        [(stack, 2) for stack in cases.values()])
    assert total == 2 * len(cases) and sum(categories.values()) == total
    assert numpy_share == {profile.CORE: 2, profile.CONVERSIONS: 2}
