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

import numpy as np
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
    # The speed-up's baseline: this run's own measurement of the commit, from a checkout
    # that holds it (as here: the tests run from the repository); without it, no speed-up.
    baseline = document["settings"]["baseline"]
    assert baseline["commit"] == BASELINE_COMMIT
    in_history = subprocess.run(["git", "-C", str(Path(__file__).parent), "cat-file", "-e",
                                 f"{BASELINE_COMMIT}^{{commit}}"]).returncode == 0
    if in_history:
        assert baseline["source"] == "this_run"
        assert document["monolithic_speedup_vs_baseline"] == pytest.approx(
            samples["monolithic_cpu_steps_per_s"]
            / samples["baseline_monolithic_cpu_steps_per_s"], rel=1e-12)
    else:
        assert baseline["source"] == "absent"
        assert "monolithic_speedup_vs_baseline" not in document
        assert f"monolithic_speedup_vs_baseline: {baseline['why']}" in result.stdout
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


@pytest.mark.parametrize("scenario", ["q1", "q2"])
def test_node_work_loopback_is_the_real_lockstep_run(scenario, domain_id) -> None:
    # What bench.node_work measures must be the graph's real work: its loopback delivers
    # every sample to the nodes that subscribe to it, so the plant's states after N steps
    # are bit-identical to the discrete reference's (as the DDS graph's are).
    from trajstab_ros.bench.node_work import loopback_graph, preset_parameters
    from trajstab_ros.core.config import loop_config_from_parameters
    from trajstab_ros.core.plant import measure
    from trajstab_ros.core.reference import run_discrete

    steps = 300
    parameters = preset_parameters(steps, scenario)
    ref = run_discrete(loop_config_from_parameters(parameters))
    with loopback_graph(parameters, domain_id) as loopback:
        loopback.run(steps)
        plant = loopback.graph.plant
        assert plant.step_count == steps and plant.finished is False
        assert plant.stats.timeouts == plant.stats.stale == plant.stats.invalid == 0
        state = measure(plant.state)
    np.testing.assert_array_equal(state.position, ref.position[steps])
    np.testing.assert_array_equal(state.linear_velocity, ref.velocity[steps])
    np.testing.assert_array_equal(state.quaternion, ref.quaternion[steps])
    np.testing.assert_array_equal(state.angular_velocity, ref.angular_velocity[steps])
    assert ref.position[steps].tolist() != ref.position[0].tolist()  # it moved


def test_node_work_refuses_bad_arguments(tmp_path) -> None:
    for args, reason in ((["--steps", "0"], "at least 1"),
                         (["--scenario", "q9"], "unknown scenario 'q9'")):
        result = subprocess.run([sys.executable, "-m", "trajstab_ros.bench.node_work", *args],
                                cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert result.returncode == 2, result.stderr
        assert reason in result.stderr and "Traceback" not in result.stderr


@pytest.mark.timeout(240)
def test_ab_compares_checkouts_in_cpu_time(subprocess_env, tmp_path) -> None:
    checkout = Path(__file__).resolve().parents[1]
    result = subprocess.run(
        [sys.executable, "-m", "trajstab_ros.bench.ab", f"a={checkout}", f"b={checkout}",
         "--rounds", "2", "--steps", "2000"],
        env=subprocess_env, cwd=tmp_path, capture_output=True, text=True, timeout=230)
    assert result.returncode == 0, result.stderr[-2000:]
    lines = result.stdout.splitlines()
    medians = {}
    for name in ("a", "b"):
        for case in ("inprocess", "floor_raw", "node_work"):
            row = [line for line in lines if line.split(":")[0].split() == [name, case]]
            assert len(row) == 1, (name, case, result.stdout)
            medians[name, case] = float(row[0].split(":")[1].split()[0])
            assert medians[name, case] > 0.0
    # a and b are one checkout: the same cost, to the noise of two rounds in which each
    # tree runs first once (the first process of a round pays for the machine's cold state).
    for case in ("inprocess", "floor_raw", "node_work"):
        assert 0.5 < medians["a", case] / medians["b", case] < 2.0, (case, result.stdout)
        ratio = [line for line in lines if line.split()[:2] == [name, "floor_raw"]
                 and "(CPU)" in line]
        assert len(ratio) == 1 and float(ratio[0].rsplit(" ", 1)[1]) > 0.0


def test_ab_refuses_what_is_not_a_checkout(tmp_path) -> None:
    result = subprocess.run([sys.executable, "-m", "trajstab_ros.bench.ab", f"x={tmp_path}"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert f"not a source tree: {tmp_path}" in result.stderr
    assert "Traceback" not in result.stderr


def test_the_raw_floor_runs_no_function_of_the_codec(domain_id, monkeypatch) -> None:
    """The raw floor is the denominator of ``inprocess_over_raw_floor``: with every function
    of ``contract.codec`` made to raise, it still runs its steps (prebuilt bytes out, stamp
    bytes in), so a change of the codec's cost moves the nodes' figure and not the floor."""
    import inspect

    from trajstab_ros.bench.cases import bench_floor
    from trajstab_ros.bench.metrics import EVENTS
    from trajstab_ros.contract import codec

    def refuse(*args, **kwargs):
        raise AssertionError("the raw floor called the package's codec")

    functions = [name for name, value in vars(codec).items()
                 if inspect.isfunction(value) and value.__module__ == codec.__name__]
    assert {"encode", "decode", "decode_stamp", "encode_clock"} <= set(functions)
    for name in functions:
        monkeypatch.setattr(codec, name, refuse)
    assert bench_floor(EVENTS, 200, domain_id, raw=True) > 0


GOALS_MET = {"lockstep_inprocess_steps_per_s": 4000.0, "recording_overhead": 1.1,
             "inprocess_over_raw_floor": 0.7, "monolithic_speedup_vs_baseline": 6.0,
             "settings": {"cases": ["monolithic", "inprocess"],
                          "baseline": {"commit": BASELINE_COMMIT, "source": "this_run"}}}


@pytest.mark.parametrize(("change", "named"), [
    ({}, None),
    ({"recording_overhead": 1.2}, "recording_overhead = 1.2 x, goal <= 1.15"),
    ({"inprocess_over_raw_floor": 0.45}, "inprocess_over_raw_floor = 0.45 x, goal >= 0.5"),
    ({"settings": {"cases": ["monolithic"], "baseline": {
        "commit": BASELINE_COMMIT, "source": "absent", "why": "not measured: reason"}}},
     "monolithic_speedup_vs_baseline not measured: reason"),
], ids=["met", "overhead", "floor_ratio", "no_baseline"])
def test_check_exits_1_naming_the_goal_a_run_missed(change, named, monkeypatch, tmp_path,
                                                     capsys) -> None:
    """``trajstab bench --check``: exit 0 when every goal is met, else 1 with one line per
    missed goal naming the figure, its value and the goal."""
    document = {**GOALS_MET, **change}
    document["settings"] = {**document["settings"], "repeats": 1, "wall_s": 1.0,
                            "cpu_count": 2, "load_average_1min_before_after": [0.0, 0.0]}
    if document["settings"]["baseline"]["source"] == "absent":
        document.pop("monolithic_speedup_vs_baseline")
    monkeypatch.setattr("trajstab_ros.bench.cli.run_benchmark", lambda options: document)
    code = bench_main(["--check", "--out", str(tmp_path / "bench.json")])
    err = capsys.readouterr().err
    assert code == (0 if named is None else 1), err
    if named is not None:
        assert err.strip().splitlines() == [f"trajstab bench: goal not met: {named}"]
