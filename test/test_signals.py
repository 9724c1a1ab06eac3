"""SIGINT and SIGTERM at any phase: every node executable exits 0, with no traceback.

Each round starts a whole lockstep graph as separate processes (plant with a 1 s run, the
trajectory manager, both controllers, the recorder) plus a player looping a bag, and
delivers one signal to each process a round-dependent delay after that process installed its
handlers (read from ``/proc/PID/status``, SigCgt): from the first instant (imports, rclpy
start-up), through building the node and the start-up handshake, the lockstep run, to the
plant finishing. Over the rounds that is more than 100 deliveries at about 20 phases per
executable; a last round signals the others once the plant has finished. Every process must
exit 0 (a signal or a finished run), print no traceback, and the recorder's bag must open
with every chain stamp it holds contiguous from 0 (the whole run in the last round).

The delays aim the signals at phases; no assertion depends on where a signal actually
landed. Before the fix of the watchdog race (rclpy's handler shutting the Context down
while a timer callback queried the graph) this failed in about one round in three.
"""
from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import NodeProcess, header_stamps, next_domain_id, subprocess_environment
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import serialize_message

from trajstab_ros.bag import BagWriter, OfferedQos

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "q2.yaml"
ROUNDS = 20
PHASE_STEP = 0.15  # s wall between the delays of two rounds: 0 ... 2.85 s after install
GRAPH = ("plant", "trajectory_manager", "translational_controller", "attitude_controller",
         "recorder")
CHAIN = ("/plant/pose", "/plant/twist", "/trajectory/error", "/control/force",
         "/control/torque")
CAUGHT = (1 << (signal.SIGINT - 1)) | (1 << (signal.SIGTERM - 1))


def handlers_installed(pid: int) -> bool:
    """Whether the process catches SIGINT and SIGTERM (its SigCgt mask in /proc)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:  # gone already
        return True
    mask = next(line for line in status.splitlines() if line.startswith("SigCgt:"))
    return int(mask.split()[1], 16) & CAUGHT == CAUGHT


def write_loop_bag(path: Path) -> Path:
    """One second of plant/pose at 1 kHz: the player, looping it, is always mid-playback."""
    with BagWriter(path) as writer:
        writer.add_topic("/plant/pose", "geometry_msgs/msg/PoseStamped", [OfferedQos()])
        message = PoseStamped()
        for k in range(1000):
            message.header.stamp.nanosec = k * 1_000_000
            writer.write("/plant/pose", serialize_message(message), k * 1_000_000)
    return path


def start_round(index: int, bag: Path, directory: Path) -> list[tuple[NodeProcess, int]]:
    env = subprocess_environment(next_domain_id())
    player_env = subprocess_environment(next_domain_id())  # its poses must not enter the loop
    common = ["--ros-args", "--params-file", str(CONFIG)]
    arguments = {
        # The recorder is a reader of every output (as sim.launch.py sets it up): the plant
        # waits for it, each controller holds its first answer until it is matched.
        "plant": [*common, "-p", "duration:=1.0", "-p", "wait_for_subscribers:=3"],
        "trajectory_manager": [*common, "-p", "wait_for_subscribers:=2"],
        "translational_controller": [*common, "-p", "wait_for_subscribers:=2"],
        "attitude_controller": [*common, "-p", "wait_for_subscribers:=2"],
        "recorder": ["-o", str(directory / f"bag{index}")],
        "player": [str(bag), "--loop", "--rate", "2"],
    }
    signals = (signal.SIGINT, signal.SIGTERM)
    return [(NodeProcess(name, args, player_env if name == "player" else env, directory,
                         tag=str(index)),
             signals[(index + position) % 2])
            for position, (name, args) in enumerate(arguments.items())]


def deliver(round_processes: list[tuple[NodeProcess, int]], delay: float) -> int:
    """Signal each process ``delay`` s after its handlers are in; the deliveries made."""
    due: dict[int, float] = {}
    delivered = 0
    deadline = time.monotonic() + 60.0
    pending = list(range(len(round_processes)))
    while pending and time.monotonic() < deadline:
        now = time.monotonic()
        for position in list(pending):
            process, signum = round_processes[position]
            if position not in due:
                if handlers_installed(process.popen.pid):
                    due[position] = now + delay
                continue
            if now >= due[position]:
                pending.remove(position)
                if process.popen.poll() is None:  # not yet exited (a finished plant has)
                    process.popen.send_signal(signum)
                    delivered += 1
        time.sleep(0.002)  # the polling period of /proc, not a synchronisation
    assert not pending, "a process never installed its signal handlers"
    return delivered


def test_signals_at_every_phase_end_every_executable_cleanly(tmp_path, processes) -> None:
    bag = write_loop_bag(tmp_path / "loop_bag")
    delivered = 0
    for index in range(ROUNDS + 1):
        round_processes = start_round(index, bag, tmp_path)
        processes.extend(process for process, _ in round_processes)
        if index < ROUNDS:
            delivered += deliver(round_processes, delay=index * PHASE_STEP)
        else:
            # The last round's signals come once the plant has ended its 1 s run by itself
            # (the delays above may all land before t_0 on a slow machine: empty bags).
            plant = round_processes[0][0]
            assert plant.name == "plant" and plant.wait(timeout=120.0) == 0, plant.stderr
            delivered += deliver(round_processes[1:], delay=0.0)
        for process, signum in round_processes:
            code = process.wait(timeout=30.0)
            context = (index, process.name, signal.Signals(signum).name, process.stderr)
            assert code == 0, context
            assert "Traceback" not in process.stderr, context
        recorded = check_contiguous_chain(tmp_path / f"bag{index}")
    assert delivered >= 100, delivered
    # The last round's bag holds the run: t_0 .. t_999 at least on every chain topic (the
    # plant stepped past each only once its commands had been sent; the commands for t_1000
    # may come after the plant ended).
    assert recorded >= 1000, recorded


def check_contiguous_chain(bag: Path) -> int:
    """rosbags opens the bag; each chain topic holds stamps 0, 1 ms, 2 ms, ... once each.
    Returns the fewest stamps a chain topic holds."""
    counts = []
    for topic, values in header_stamps(bag, CHAIN).items():
        expected = np.arange(len(values), dtype=np.int64) * 1_000_000
        np.testing.assert_array_equal(np.sort(values), expected, topic)
        counts.append(len(values))
    return min(counts)


# A line each executable logs once its node is up (rclpy initialised, node built).
UP_LINE = {"trajectory_manager": "segments", "recorder": "recording"}


@pytest.mark.parametrize("name", sorted(UP_LINE))
def test_signals_repeated_while_stopping_still_exit_0(name: str, tmp_path, processes,
                                                      subprocess_env) -> None:
    """A second Ctrl-C, or launch's SIGINT after the terminal's, reaches a process that is
    already stopping, possibly while the interpreter tears rclpy down (where Python has put
    SIG_DFL back): signals every 2 ms from the first until the exit still give exit 0."""
    arguments = (["-o", str(tmp_path / "bag")] if name == "recorder"
                 else ["--ros-args", "--params-file", str(CONFIG)])
    process = NodeProcess(name, arguments, subprocess_env, tmp_path)
    processes.append(process)
    deadline = time.monotonic() + 60.0
    while UP_LINE[name] not in process.stderr and process.running():
        assert time.monotonic() < deadline, process.stderr
        time.sleep(0.01)  # polling the log file, not a synchronisation
    sent = 0
    while process.running() and time.monotonic() < deadline:
        try:
            process.popen.send_signal(signal.SIGINT)
            sent += 1
        except ProcessLookupError:
            break
        time.sleep(0.002)
    assert process.wait(timeout=30.0) == 0, (sent, process.stderr)
    assert "Traceback" not in process.stderr
    assert sent >= 2, sent
