"""How a node process ends (``trajstab_ros.nodes.teardown``): it never hangs on its way out,
its exit code is its own, and peers see it leave at once.

The hazard: many processes of one graph stopping at the same moment while writers of
other participants are being removed (a churn process creates and destroys publishers
without pause), which is when destroying a Fast DDS participant can deadlock. Every round
starts the four loop nodes, waits until a peer in this process sees them all, signals them
together, and requires each to exit 0 within ``EXIT_WITHIN`` s, the peer's graph to hold
none of the chain topics' endpoints within ``GONE_WITHIN`` s of the last exit, and none of
their names (as ``ros2 node list`` shows them) within the participants' DDS lease once the
churn has stopped (names normally go at once, with the participant's goodbye; a lost
goodbye leaves them until the lease expires, which a discovery storm delays).
``make test`` runs ``ROUNDS`` rounds; the ``stress`` test (``pytest -m stress
test/test_exit.py``) runs ``STRESS_ROUNDS``.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import NodeProcess
from rclpy.node import Node
from rclpy.parameter_client import AsyncParameterClient

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "q2.yaml"
LOOP = ("plant", "trajectory_manager", "translational_controller", "attitude_controller")
TOPICS = ("/plant/pose", "/plant/twist", "/trajectory/velocity_setpoint", "/control/force",
          "/control/torque", "/clock")
ROUNDS = 10
STRESS_ROUNDS = 100
EXIT_WITHIN = 5.0  # s from the signal to the process's exit (launch's SIGTERM comes at 5 s)
GONE_WITHIN = 5.0  # s from the exits to a peer's graph without their endpoints
NAMES_GONE_WITHIN = 25.0  # s from the churn's end to a graph without their names: Fast
# DDS's 20 s lease (a killed node's name measured gone 19.9 s after its SIGKILL), and margin


def visible_nodes(peer: Node) -> set[str]:
    """The node names a peer's ``ros2 node list`` shows (hidden ``_`` names left out)."""
    return {name for name, _ in peer.get_node_names_and_namespaces()
            if not name.startswith("_")} - {peer.get_name()}


def endpoints(peer: Node) -> int:
    return sum(peer.count_publishers(topic) + peer.count_subscribers(topic)
               for topic in TOPICS)


def stop_round(index: int, spinner, peer: Node, client: AsyncParameterClient,
               env: dict[str, str], directory: Path, processes: list) -> float:
    churn = NodeProcess("churn", [], env, directory, tag=str(index),
                        command=[sys.executable, str(ROOT / "test" / "churn_writers.py")])
    processes.append(churn)
    started = []
    for name in LOOP:
        args = ["--ros-args", "--params-file", str(CONFIG)]
        if name == "plant":  # no loop runs: the processes idle in their executors
            args += ["-p", "wait_for_subscribers:=100"]
        started.append(NodeProcess(name, args, env, directory, tag=str(index)))
    processes.extend(started)
    assert spinner.spin_until(lambda: visible_nodes(peer) >= set(LOOP), timeout=60.0), (
        index, visible_nodes(peer))
    # Spinning, not merely started: the last one built answers a parameter request.
    assert client.wait_for_services(timeout_sec=60.0)
    assert spinner.call_until_answered(lambda: client.list_parameters([], 1)), index
    signum = (signal.SIGINT, signal.SIGTERM)[index % 2]
    for process in started:
        process.popen.send_signal(signum)
    signalled = time.monotonic()
    for process in started:
        try:
            code = process.wait(timeout=max(0.1, signalled + EXIT_WITHIN - time.monotonic()))
        except subprocess.TimeoutExpired:
            raise AssertionError(f"round {index}: {process.name} did not exit within "
                                 f"{EXIT_WITHIN:g} s of {signal.Signals(signum).name}:\n"
                                 f"{native_stack(process)}") from None
        assert code == 0, (index, process.name, process.stderr)
        assert "Traceback" not in process.stderr, (index, process.name, process.stderr)
    exited = time.monotonic()
    assert spinner.spin_until(lambda: endpoints(peer) == 0, timeout=GONE_WITHIN), (
        index, endpoints(peer))
    # A lost goodbye (a deadlocked participant) leaves a name until the participant's lease
    # expires; the churn's discovery storm delays Fast DDS's lease timers, so it stops first.
    churn.popen.send_signal(signal.SIGTERM)
    assert churn.wait(timeout=30.0) == 0, churn.stderr
    assert spinner.spin_until(lambda: not visible_nodes(peer), timeout=NAMES_GONE_WITHIN), (
        index, visible_nodes(peer))
    took = time.monotonic() - exited
    print(f"round {index}: names gone {took:.3f} s after the exits")
    return took


def native_stack(process: NodeProcess) -> str:
    py_spy = Path(sys.executable).with_name("py-spy")
    return subprocess.run([str(py_spy), "dump", "--native", "--pid", str(process.popen.pid)],
                          capture_output=True, text=True, timeout=60).stdout


def run_rounds(rounds: int, spinner, domain_env, tmp_path, processes) -> None:
    peer = spinner.add(Node("exit_peer", context=spinner.context))
    client = AsyncParameterClient(peer, f"/{LOOP[-1]}")
    for index in range(rounds):
        stop_round(index, spinner, peer, client, domain_env, tmp_path, processes)


def test_nodes_stopping_together_under_writer_churn_exit_0_and_leave_the_graph(
        spinner, subprocess_env, tmp_path, processes) -> None:
    run_rounds(ROUNDS, spinner, subprocess_env, tmp_path, processes)


@pytest.mark.stress
@pytest.mark.timeout(STRESS_ROUNDS * 30)
def test_stress_nodes_stopping_together(spinner, subprocess_env, tmp_path, processes) -> None:
    run_rounds(STRESS_ROUNDS, spinner, subprocess_env, tmp_path, processes)
