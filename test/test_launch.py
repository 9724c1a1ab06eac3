"""`ros2 launch trajstab_ros sim.launch.py` with the real ROS 2 launch, from a colcon build.

Each run gets its own ROS domain. The bags are read with ``rosbags`` (not our reader). A run
ends by itself when the plant exits; the exit code is 0 for a finished run and 1 for a
diverged one; a Ctrl-C (SIGINT to the process group as a terminal sends it, or to
`ros2 launch` alone) ends everything with 0 and a readable bag. Skipped without the ROS 2
tools (conftest.ros2_executable), failed instead under CI.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import header_stamps

DT_NS = 1_000_000  # every preset runs at dt = 1 ms
DURATION = 2.0  # simulated s of the runs that end by themselves
CHAIN_Q2 = ("/plant/pose", "/plant/twist", "/control/force", "/control/torque",
            "/trajectory/error")
CHAIN_Q1 = ("/plant/pose", "/plant/twist", "/control/force", "/trajectory/error")
MID_RUN = 100  # states answered before a mid-run SIGINT
RUN_TIMEOUT = 120.0  # s wall; a safety net, a 2 s q2 run takes about 10 s here


def launch(ros2, *arguments: str, name: str = "launch"):
    return ros2.start("launch", "trajstab_ros", "sim.launch.py", *arguments, name=name)


def assert_clean(output: str) -> None:
    """Every process exited 0 and nothing printed a traceback."""
    assert "Traceback" not in output, output
    assert "process has died" not in output, output
    assert "Caught exception" not in output, output


def assert_every_stamp_once(bag: Path, topics: tuple[str, ...], steps: int) -> None:
    """Each topic holds the stamps 0, dt, ..., steps·dt exactly once (in any order)."""
    expected = np.arange(steps + 1, dtype=np.int64) * DT_NS
    for topic, stamps in header_stamps(bag, topics).items():
        values = np.sort(np.asarray(stamps, dtype=np.int64))
        missing = np.setdiff1d(expected, values)
        assert len(values) == len(expected) and not len(missing), (
            f"{topic}: {len(values)} messages, {len(missing)} of {len(expected)} stamps "
            f"missing (first {missing[:5] / DT_NS} ms), duplicates "
            f"{len(values) - len(np.unique(values))}")
        np.testing.assert_array_equal(values, expected, topic)


def flushed_counts(bag: Path) -> dict[str, int]:
    """Messages per topic the recorder has flushed so far (its metadata.yaml is rewritten
    after every chunk); empty before the first one."""
    try:
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return {entry["topic_metadata"]["name"]: int(entry["message_count"])
                for entry in info["topics_with_message_count"]}
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return {}  # not written yet, or caught in the middle of a rewrite


def test_show_args_describes_every_argument(ros2) -> None:
    """--show-args lists every argument with the description the launch file declares
    (read from the file itself) and its default."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "sim_launch", Path(__file__).resolve().parents[1] / "launch" / "sim.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    declared = {argument.name: argument for argument in module.ARGUMENTS}
    assert sorted(declared) == sorted(("scenario", "duration", "record", "bag", "namespace",
                                       "use_sim_time", "params", "overrides", "live"))
    shown = ros2.run("launch", "trajstab_ros", "sim.launch.py", "--show-args")
    assert shown.returncode == 0, shown.stderr
    blocks = shown.stdout.split("\n    '")
    for name, argument in declared.items():
        block = [b for b in blocks if b.startswith(f"{name}':")]
        assert len(block) == 1, f"no {name}:\n{shown.stdout}"
        text = " ".join(block[0].split())
        assert argument.description and " ".join(argument.description.split()) in text, \
            (name, text)
        assert f"(default: '{argument.default_value[0].text}')" in text, (name, text)


@pytest.mark.parametrize(("scenario", "chain", "nodes"), [
    ("q2", CHAIN_Q2, 5),
    ("q1", CHAIN_Q1, 4),  # planar: no attitude controller, no control/torque
])
def test_run_ends_by_itself_and_records_every_stamp(ros2, scenario, chain, nodes) -> None:
    bag = ros2.directory / "bag"
    start = time.monotonic()
    process = launch(ros2, f"scenario:={scenario}", f"duration:={DURATION}", "record:=true",
                     f"bag:={bag}")
    code = process.wait(timeout=RUN_TIMEOUT)
    wall = time.monotonic() - start
    output = process.output
    assert code == 0, output
    assert_clean(output)
    assert output.count("process has finished cleanly") == nodes, output
    assert "after 2000 steps (0 with a held command, 0 commands rejected)" in output, output
    assert ("attitude_controller" in output) == (scenario == "q2")
    print(f"{scenario}: {DURATION:g} s simulated in {wall:.1f} s wall (ros2 launch)")
    assert_every_stamp_once(bag, chain, round(DURATION * 1e9 / DT_NS))
    if scenario == "q1":
        assert header_stamps(bag, ["/control/torque"])["/control/torque"] == []


def test_a_diverged_run_ends_with_exit_code_1(ros2) -> None:
    """An envelope the q2 start-up leaves at once (5 m/s > 1 m/s): the plant exits 1, the
    launch shuts the others down and returns non-zero; the bag is readable up to there."""
    bag = ros2.directory / "bag"
    process = launch(ros2, "scenario:=q2", "duration:=3", f"bag:={bag}",
                     "overrides:=plant.envelope_speed:=1.0")
    code = process.wait(timeout=RUN_TIMEOUT)
    output = process.output
    assert code == 1, output
    assert "plant-1 exited with code 1 (the run diverged)" in output, output
    assert "beyond envelope_speed" in output, output
    assert "Traceback" not in output, output
    assert output.count("process has finished cleanly") == 4, output  # all but the plant
    stamps = header_stamps(bag, ["/plant/pose"])["/plant/pose"]
    assert stamps == [k * DT_NS for k in range(len(stamps))] and stamps, stamps


def test_a_bad_argument_fails_at_once_with_one_line(ros2) -> None:
    process = launch(ros2, "scenario:=q9")
    assert process.wait(timeout=RUN_TIMEOUT) == 1
    output = process.output
    assert "scenario 'q9': expected one of q1, q1_fast, q2, q3 or a params file" in output
    assert "process started" not in output and "Traceback" not in output, output


@pytest.mark.parametrize("whole_group", [True, False], ids=["ctrl-c", "sigint-to-launch"])
def test_sigint_mid_run_ends_everything_cleanly(ros2, whole_group: bool) -> None:
    """Mid-run = the recorder has flushed the answers to 100 states of the endless run."""
    bag = ros2.directory / "bag"
    process = launch(ros2, "scenario:=q2", "duration:=0", f"bag:={bag}")
    process.wait_for(lambda: flushed_counts(bag).get("/control/force", 0) >= MID_RUN,
                     RUN_TIMEOUT, f"{MID_RUN} forces in the bag")
    interrupted = time.monotonic()
    process.interrupt(whole_group=whole_group)
    code = process.wait(timeout=RUN_TIMEOUT)
    output = process.output
    print(f"ended {time.monotonic() - interrupted:.2f} s after the SIGINT")
    assert code == 0, output
    assert_clean(output)
    assert output.count("process has finished cleanly") == 5, output
    stamps = header_stamps(bag, CHAIN_Q2)
    for topic, values in stamps.items():
        np.testing.assert_array_equal(
            np.sort(values), np.arange(len(values), dtype=np.int64) * DT_NS, topic)
    assert min(len(values) for values in stamps.values()) >= MID_RUN, stamps


def _chain_bytes(bag: Path, topics: tuple[str, ...]) -> dict[str, dict[int, bytes]]:
    """CDR bytes by header stamp of ``topics`` in ``bag``, read with ``rosbags``."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    found: dict[str, dict[int, bytes]] = {topic: {} for topic in topics}
    with Reader(bag) as reader:
        for connection, _, data in reader.messages():
            if connection.topic in found:
                stamp = typestore.deserialize_cdr(data, connection.msgtype).header.stamp
                found[connection.topic][stamp.sec * 1_000_000_000 + stamp.nanosec] = data
    return found


def test_replay_launch_answers_every_recorded_state_as_the_loop_did(ros2) -> None:
    """replay.launch.py with the run's own gains: the controllers, fed the recorded states by
    the player, answer every stamp once with the very bytes the closed loop recorded, and
    the launch ends by itself when the recorder has the last answer."""
    run = ros2.directory / "run"
    code = launch(ros2, "scenario:=q2", "duration:=1.0", f"bag:={run}").wait(
        timeout=RUN_TIMEOUT)
    assert code == 0
    replay = ros2.directory / "replay"
    process = ros2.start("launch", "trajstab_ros", "replay.launch.py", f"bag:={run}",
                         f"out:={replay}", "scenario:=q2", "rate:=4.0", name="replay")
    code = process.wait(timeout=RUN_TIMEOUT)
    output = process.output
    assert code == 0, output
    assert_clean(output)
    # the recorder ended by itself (holding the last answer); launch then stopped the rest
    assert "[recorder-4]: process has finished cleanly" in output, output
    assert "sending signal 'SIGINT' to process[recorder" not in output, output
    answers = ("/trajectory/velocity_setpoint", "/trajectory/accel_setpoint",
               "/trajectory/error", "/control/force", "/control/torque")
    assert_every_stamp_once(replay, answers, 1000)
    recorded, replayed = _chain_bytes(run, answers), _chain_bytes(replay, answers)
    for topic in answers:
        assert replayed[topic] == recorded[topic], topic


def test_live_serves_the_launched_run_to_a_foxglove_viewer(ros2) -> None:
    """live:=PORT adds live_view: a viewer receives plant/pose from the four processes as
    the run goes; the live view ends cleanly with the run."""
    from test_live_view import Reader, _free_port, handshake, subscribe, wait_for

    from trajstab_ros.contract import codec, topics

    port = _free_port()
    process = launch(ros2, "scenario:=q2", "duration:=4", "record:=false", f"live:={port}")
    client, _, channels = handshake(port, timeout=RUN_TIMEOUT)
    name = topics.PLANT_POSE.resolved()
    reader = Reader(client, subscribe(client, channels, name))
    reader.start()
    try:
        assert wait_for(lambda: len(reader.frames[name]) >= 3, timeout=RUN_TIMEOUT)
        code = process.wait(timeout=RUN_TIMEOUT)
    finally:
        reader.stop.set()
        reader.join()
        client.close()
    output = process.output
    assert code == 0, output
    assert_clean(output)
    assert output.count("process has finished cleanly") == 5, output  # 4 nodes + live_view
    for log_time, payload in reader.frames[name]:
        pose = codec.decode(topics.PLANT_POSE, payload)
        assert pose.stamp_ns == log_time and pose.frame_id == "world"
        assert abs(np.linalg.norm(pose.values[3:]) - 1.0) < 1e-12
