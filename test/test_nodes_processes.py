"""The node executables as separate processes: lockstep across processes with a params file,
clean exit on SIGINT/SIGTERM, one-line configuration errors with exit code 2.

Few and short (process start-up dominates): one closed-loop run, one signal round, one
round of bad configurations, each with all processes started at once.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import NodeProcess
from rclpy.node import Node
from rclpy.parameter_client import AsyncParameterClient

from trajstab_ros.contract import topics
from trajstab_ros.core import scenarios
from trajstab_ros.core.config import loop_config_from_parameters
from trajstab_ros.core.reference import run_discrete
from trajstab_ros.nodes.collector import CollectorNode
from trajstab_ros.nodes.graph import build_graph, run_lockstep
from trajstab_ros.nodes.runner import STOP_BACKSTOP

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "q2.yaml"
EXECUTABLES = ("plant", "trajectory_manager", "translational_controller",
               "attitude_controller")
DT_NS = 1_000_000


def test_four_processes_close_the_loop_and_reproduce_the_in_process_run(
        spinner, subprocess_env, tmp_path, processes) -> None:
    duration = 0.5
    samples = int(round(duration * 1e9 / DT_NS)) + 1
    collector = spinner.add(CollectorNode(context=spinner.context))
    common = ["--ros-args", "--params-file", str(CONFIG)]
    # Each node holds its first answer until its outputs have two matched readers (the
    # next node and this test's collector): the collector's side of a match (below) does
    # not mean the writer's side has matched too, and a volatile writer never sends a
    # sample to a reader it matched later.
    for name in ("trajectory_manager", "translational_controller", "attitude_controller"):
        processes.append(NodeProcess(name, [*common, "-p", "wait_for_subscribers:=2"],
                                     subprocess_env, tmp_path))
    # The collector's subscriptions to the controllers' topics are matched before the plant
    # starts (its first state is the run's t_0).
    answers = (topics.PATH_ERROR, topics.FORCE, topics.TORQUE)
    assert spinner.spin_until(lambda: all(
        collector.subscriptions_by_topic[topic].get_publisher_count() >= 1
        for topic in answers), timeout=60.0)
    # plant/pose listeners: trajectory manager, attitude controller, this test's collector.
    plant = NodeProcess("plant", [*common, "-p", f"duration:={duration}",
                              "-p", "wait_for_subscribers:=3"], subprocess_env, tmp_path)
    processes.append(plant)

    def complete() -> bool:
        return (plant.popen.poll() is not None
                and all(collector.count(topic) >= samples
                        for topic in (topics.PLANT_POSE, topics.PLANT_TWIST, *answers)))

    assert spinner.spin_until(complete, timeout=90.0), plant.stderr
    assert plant.wait(timeout=10.0) == 0, plant.stderr
    data = collector.data()

    # Lockstep across processes: every stamp once, in order, on every topic.
    expected = np.arange(samples, dtype=np.int64) * DT_NS
    for topic in ("pose", "twist", "error", "force", "torque"):
        np.testing.assert_array_equal(getattr(data, f"{topic}_stamps"), expected, topic)

    # The same numbers as the core's discrete loop with the file's parameters ...
    parameters = scenarios.load_params_file(CONFIG)
    parameters["plant"]["duration"] = duration
    ref = run_discrete(loop_config_from_parameters(parameters))
    np.testing.assert_allclose(data.position, ref.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(data.force, ref.force, rtol=0, atol=1e-9)
    np.testing.assert_allclose(data.torque, ref.torque, rtol=0, atol=1e-9)

    # The remaining nodes exit cleanly on a signal (0, no traceback).
    for process, sig in zip(processes[:3], (signal.SIGINT, signal.SIGTERM, signal.SIGINT),
                            strict=True):
        process.popen.send_signal(sig)
    for process in processes[:3]:
        assert process.wait(timeout=15.0) == 0, process.stderr
        assert "Traceback" not in process.stderr, process.stderr

    # ... and as the four nodes in this process (its own namespace, after the others left).
    graph = build_graph(spinner.context, parameters, namespace="/in_process")
    for node in graph.nodes:
        spinner.add(node)
    in_process = run_lockstep(graph, spinner.executor, timeout=60.0).data
    np.testing.assert_array_equal(in_process.pose_stamps, data.pose_stamps)
    np.testing.assert_allclose(in_process.position, data.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(in_process.torque, data.torque, rtol=0, atol=1e-9)


def test_every_node_exits_cleanly_on_sigint_and_sigterm(
        spinner, subprocess_env, tmp_path, processes) -> None:
    # Each executable twice, one per signal, in two namespaces. The plant waits for 100
    # subscribers, so no loop runs and the processes only idle in their executors.
    # config/*.yaml keys its nodes as /**/<node>, so it applies in any namespace.
    started: dict[tuple[str, int], NodeProcess] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        namespace = f"/{sig.name.lower()}"
        for name in EXECUTABLES:
            args = ["--ros-args", "--params-file", str(CONFIG), "-r", f"__ns:={namespace}"]
            if name == "plant":
                args += ["-p", "wait_for_subscribers:=100"]
            process = NodeProcess(name, args, subprocess_env, tmp_path, tag=namespace[1:])
            processes.append(process)
            started[(name, sig)] = process

    # Spinning, not merely started: each answers a parameter-service request.
    client_node = spinner.add(Node("signal_test", context=spinner.context))
    for name, sig in started:
        client = AsyncParameterClient(client_node, f"/{sig.name.lower()}/{name}")
        assert client.wait_for_services(timeout_sec=60.0), (name, sig)
        assert spinner.call_until_answered(lambda c=client: c.list_parameters([], 1)), (
            name, sig)

    for (_, sig), process in started.items():
        process.popen.send_signal(sig)
    # A process not gone 2 s before its own backstop (which exits 1 with only the Python
    # stack) is looked at while it still hangs: its native stack goes into the report.
    deadline = time.monotonic() + STOP_BACKSTOP - 2.0
    for (name, sig), process in started.items():
        try:
            code = process.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:  # where it hangs, for the report
            stack = subprocess.run([str(Path(sys.executable).parent / "py-spy"), "dump",
                                    "--native", "--pid", str(process.popen.pid)],
                                   capture_output=True, text=True, timeout=60).stdout
            raise AssertionError(f"{name} did not exit on {sig.name}:\n{stack}") from None
        assert code == 0, (name, sig.name, process.stderr)
        assert "Traceback" not in process.stderr, (name, sig.name, process.stderr)


def test_configuration_errors_give_one_line_and_exit_code_2(
        subprocess_env, tmp_path, processes) -> None:
    malformed = tmp_path / "malformed.yaml"
    malformed.write_text("plant:\n  ros__parameters:\n    mass: [1.0, 'a'\n")
    cases = [
        ("plant", ["-p", "mass:=-1.0"], "mass"),
        ("plant", ["-p", "dt:=0.0"], "dt"),
        ("plant", ["-p", "no_such_gain:=1.0"], "no_such_gain"),
        ("trajectory_manager", ["--params-file", str(CONFIG),
                                "-p", "curve.surface1.shape:=hexagon"], "hexagon"),
        ("trajectory_manager", [], "segments"),  # required, no params file
        ("translational_controller", ["--params-file", str(tmp_path / "missing.yaml")],
         "missing.yaml"),
        ("attitude_controller", ["--params-file", str(malformed)], "malformed.yaml"),
    ]
    runs = []
    for index, (name, args, needle) in enumerate(cases):
        process = NodeProcess(name, ["--ros-args", *args], subprocess_env, tmp_path,
                          tag=f"_bad{index}")
        processes.append(process)
        runs.append((process, needle))
    deadline = time.monotonic() + 60.0
    for process, needle in runs:
        code = process.wait(timeout=max(1.0, deadline - time.monotonic()))
        lines = [line for line in process.stderr.splitlines() if line.strip()]
        assert code == 2, (process.name, needle, process.stderr)
        assert len(lines) == 1, (process.name, process.stderr)
        assert lines[0].startswith(f"{process.name}: error: "), lines
        assert needle in lines[0], lines


HANGING_TEARDOWN = """
import ctypes, sys, time
from rclpy.node import Node
from trajstab_ros.nodes import runner, teardown
# The ROS tear-down hangs: destroying an endpoint, in Python (the GIL is free) or in C with
# the GIL held (ctypes.PyDLL keeps it during the call); or rcl_node_fini, where Fast DDS can
# deadlock destroying the participant (teardown calls it without the GIL).
mode = sys.argv[2]
if mode == "python":
    Node.destroy_publisher = lambda self, publisher: time.sleep(3600)
elif mode == "gil":
    Node.destroy_publisher = lambda self, publisher: ctypes.PyDLL(None).sleep(3600)
else:
    teardown._rcl_node_fini = lambda: (lambda pointer: ctypes.CDLL(None).sleep(3600))
sys.argv = ["translational_controller", "--ros-args", "--params-file", sys.argv[1]]
sys.exit(runner.translational_controller())
"""


def _hanging_controller(hang: str, spinner, subprocess_env, tmp_path, processes):
    """The translational controller with its tear-down made to hang (``hang``), spinning;
    returns the process and the monotonic time its SIGINT was sent."""
    script = tmp_path / "hanging.py"
    script.write_text(HANGING_TEARDOWN)
    process = NodeProcess("translational_controller", [str(CONFIG), hang], subprocess_env,
                          tmp_path, command=[sys.executable, str(script)])
    processes.append(process)
    client_node = spinner.add(Node("teardown_test", context=spinner.context))
    client = AsyncParameterClient(client_node, "/translational_controller")
    assert client.wait_for_services(timeout_sec=60.0)
    # spinning, handlers installed
    assert spinner.call_until_answered(lambda: client.list_parameters([], 1))
    signalled = time.monotonic()
    process.popen.send_signal(signal.SIGINT)
    return process, signalled


@pytest.mark.parametrize(("hang", "code"), [("python", 0), ("gil", 1)])
def test_a_hanging_ros_teardown_ends_the_process_with_the_native_stacks(
        hang, code, spinner, subprocess_env, tmp_path, processes) -> None:
    """After SIGINT, a tear-down that never returns is ended: its native stacks are printed
    (py-spy) first; then, if the GIL is free, one line, the Python stacks and the run's
    code (0) at TEARDOWN_TIMEOUT s; else faulthandler's thread (which needs no GIL) exits 1
    a second later. Both well before launch's SIGKILL (15 s)."""
    from trajstab_ros.nodes.teardown import LAST_RESORT_DELAY, TEARDOWN_TIMEOUT

    process, signalled = _hanging_controller(hang, spinner, subprocess_env, tmp_path,
                                             processes)
    assert process.wait(timeout=30.0) == code, process.stderr
    took = time.monotonic() - signalled
    due = TEARDOWN_TIMEOUT + (LAST_RESORT_DELAY if hang == "gil" else 0.0)
    assert due <= took < due + 2.0, took
    stderr = process.stderr
    assert "tear-down still running; native stacks:" in stderr, stderr
    assert "leave_graph" in stderr.split("native stacks:")[1], stderr  # py-spy's frames
    assert "most recent call first" in stderr  # faulthandler's Python stacks
    if hang == "python":
        assert "the ROS tear-down had not returned" in stderr, stderr
    assert "Traceback" not in stderr, stderr


def test_a_node_fini_that_never_returns_leaves_the_process_with_its_own_code(
        spinner, subprocess_env, tmp_path, processes) -> None:
    """rcl_node_fini (where Fast DDS can deadlock destroying the participant) runs without
    the GIL on a thread of its own: when it never returns, the process still ends with exit
    0 NODE_FINI_TIMEOUT s later, quietly, and well before the tear-down watchdog's bound."""
    from trajstab_ros.nodes.teardown import NODE_FINI_TIMEOUT, TEARDOWN_TIMEOUT

    process, signalled = _hanging_controller("fini", spinner, subprocess_env, tmp_path,
                                             processes)
    assert process.wait(timeout=30.0) == 0, process.stderr
    took = time.monotonic() - signalled
    assert NODE_FINI_TIMEOUT <= took < TEARDOWN_TIMEOUT, took
    assert "tear-down" not in process.stderr and "Traceback" not in process.stderr, \
        process.stderr
