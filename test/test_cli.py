"""The ``trajstab`` command: run / report / plot / bench, checked against the bags it writes.

Every number the CLI reports is recomputed here from the bag with independent readers
(mcap_ros2 for ``run``'s summary, rosbags for ``report --json``) and the metric definitions
written out again (not through app/analysis.py). Runs are short (a fraction of a second
simulated); the Q1 run shortens the segment schedule so both switches happen. Exit codes and
one-line errors are checked in subprocesses of the installed console script.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import next_domain_id
from scipy.spatial.transform import Rotation

from trajstab_ros.app import cli
from trajstab_ros.app.overrides import apply_override, load_scenario

TRAJSTAB = Path(sys.executable).with_name("trajstab")
PNG_SIZE = (800, 600)  # app.plot.FIGURE_PIXELS, asserted from the PNG header
SETTLE_DISTANCE = 0.01  # m, analysis.Tolerances defaults
SETTLE_ATTITUDE = 1e-3  # rad

# (scenario, extra arguments): short runs. Q1 switches from φ1 to the line φ2 at 0.2 s and
# stays there (φ3 far away would need the preset's 80 s approach: its cubic field is stiff).
RUNS = {
    "q1": ["--duration", "0.5", "-p", "phi1.duration:=0.2", "-p", "phi2.duration:=0"],
    "q1_fast": ["--duration", "0.3"],
    "q2": ["--duration", "0.5"],
    "q3": ["--duration", "0.4"],
}


def _main(argv: list[str]) -> int:
    return cli.main(argv)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[tuple[str, str], Path]:
    """Output directories of the runs, by (scenario, engine); ros for every scenario, the
    reference engine for q1 and q2. Each ros run on a fresh ROS domain."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    saved = os.environ.get("ROS_DOMAIN_ID")
    out: dict[tuple[str, str], Path] = {}
    try:
        for scenario, extra in RUNS.items():
            engines = ("ros", "reference") if scenario in ("q1", "q2") else ("ros",)
            for engine in engines:
                os.environ["ROS_DOMAIN_ID"] = str(next_domain_id())
                directory = tmp_path_factory.mktemp(f"{scenario}_{engine}")
                code = _main(["run", scenario, "--engine", engine, "--out", str(directory),
                              *extra])
                assert code == 0, f"trajstab run {scenario} --engine {engine} failed"
                out[(scenario, engine)] = directory
    finally:
        if saved is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = saved
    return out


# ---------------------------------------------------------------- independent reading

def read_mcap_ros2(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """{topic: [(log_time, decoded message)]} with mcap_ros2 (the schemas in the file)."""
    from mcap_ros2.reader import read_ros2_messages

    (mcap_file,) = bag.glob("*.mcap")
    topics: dict[str, list[tuple[int, object]]] = {}
    for message in read_ros2_messages(str(mcap_file)):
        topics.setdefault(message.channel.topic, []).append((message.log_time_ns,
                                                              message.ros_msg))
    return topics


def read_rosbags(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """The same with rosbags, which opens the bag directory through metadata.yaml."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    topics: dict[str, list[tuple[int, object]]] = {}
    with Reader(bag) as reader:
        for connection, log_time, raw in reader.messages():
            topics.setdefault(connection.topic, []).append(
                (log_time, typestore.deserialize_cdr(raw, connection.msgtype)))
    return topics


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def space_curve_distance(p: np.ndarray) -> np.ndarray:
    """First-order distance to x²+y² = 400 ∩ y+z = 10: sqrt(φᵀ (G Gᵀ)⁻¹ φ)."""
    x, y, z = p.T
    phi = np.stack([x**2 + y**2 - 400, y + z - 10], axis=1)
    g1 = np.stack([2 * x, 2 * y, 0 * x], axis=1)
    g2 = np.tile([0.0, 1.0, 1.0], (len(p), 1))
    gram = np.array([[[a @ a, a @ b], [a @ b, b @ b]] for a, b in zip(g1, g2, strict=True)])
    return np.sqrt([f @ np.linalg.solve(m, f) for f, m in zip(phi, gram, strict=True)])


def q1_distance(p: np.ndarray, segment: str) -> np.ndarray:
    """|φ|/‖∇φ‖ for the seed's φ1, φ2, φ3."""
    x, y = p[:, 0], p[:, 1]
    if segment == "phi2":
        return np.abs(-np.sin(np.pi / 3) * x + np.cos(np.pi / 3) * y + 1.4)
    cx, cy, r = (-7.0, -5.0, 2.5) if segment == "phi1" else (10.0, 10.0, 6.0)
    return np.abs((x - cx) ** 2 + (y - cy) ** 2 - r**2) / np.hypot(2 * (x - cx), 2 * (y - cy))


#: ṡ_des of each run (the seed's: 2 and 5 for Q1, 5 for Q2, 1 for Q3).
SPEED = {"q1": 2.0, "q1_fast": 5.0, "q2": 5.0, "q3": 1.0}


def seed_errors(p: np.ndarray, v: np.ndarray, segment: str, scenario: str) -> np.ndarray:
    """(φ1, φ2, ṡ_des − ṡ) from position and velocity with the seed's own definitions,
    typed from the seed: Q1's φ1, φ2, φ3 and ṡ = ψ̇ = φ_y ẋ − φ_x ẏ (the first row of its
    J_i); Q2/Q3's φ1 = x² + y² − 400, φ2 = y + z − 10 and ṡ = (∇φ1 × ∇φ2)ᵀ q̇ / ‖∇φ1 × ∇φ2‖
    (the first row of its J(q))."""
    x, y, z = p.T
    if scenario in ("q2", "q3"):
        phi1, phi2 = x**2 + y**2 - 400, y + z - 10
        grad1 = np.stack([2 * x, 2 * y, 0 * x], axis=1)
        tangent = np.cross(grad1, np.tile([0.0, 1.0, 1.0], (len(p), 1)))
        along = np.einsum("ij,ij->i", tangent, v) / np.linalg.norm(tangent, axis=1)
        return np.stack([phi1, phi2, SPEED[scenario] - along], axis=1)
    if segment == "phi2":
        a = np.pi / 3
        phi, phi_x, phi_y = -np.sin(a) * x + np.cos(a) * y + 1.4, -np.sin(a), np.cos(a)
    else:
        cx, cy, r = (-7.0, -5.0, 2.5) if segment == "phi1" else (10.0, 10.0, 6.0)
        phi, phi_x, phi_y = (x - cx) ** 2 + (y - cy) ** 2 - r**2, 2 * (x - cx), 2 * (y - cy)
    along = phi_y * v[:, 0] - phi_x * v[:, 1]
    return np.stack([phi, 0 * x, SPEED[scenario] - along], axis=1)


def independent_metrics(topics: dict[str, list[tuple[int, object]]], scenario: str) -> dict:
    """The metric definitions of the report, recomputed from decoded messages."""
    pose = {_stamp(m): m for _, m in topics["/plant/pose"]}
    twist = {_stamp(m): m for _, m in topics["/plant/twist"]}
    error = {_stamp(m): m for _, m in topics["/trajectory/error"]}
    stamps = sorted(set(pose) & set(twist) & set(error))
    t = np.array(stamps) / 1e9
    position = np.array([[pose[s].pose.position.x, pose[s].pose.position.y,
                          pose[s].pose.position.z] for s in stamps])
    velocity = np.array([[twist[s].twist.linear.x, twist[s].twist.linear.y,
                          twist[s].twist.linear.z] for s in stamps])
    speed = np.linalg.norm(velocity, axis=1)
    phi = np.array([[error[s].vector.x, error[s].vector.y, error[s].vector.z] for s in stamps])
    segment_msgs = sorted(topics["/trajectory/segment"], key=lambda item: item[0])
    names = [msg.data for _, msg in segment_msgs]
    active = []
    for s in stamps:
        logged = [name for log_time, name in zip([lt for lt, _ in segment_msgs], names,
                                                 strict=True) if log_time <= s]
        active.append(logged[-1] if logged else names[0])
    active = np.array(active)
    angle = None
    if "/attitude/setpoint" in topics:
        target = topics["/attitude/setpoint"][0][1].quaternion
        target_rotation = Rotation.from_quat([target.x, target.y, target.z, target.w])
        rotations = Rotation.from_quat([[pose[s].pose.orientation.x, pose[s].pose.orientation.y,
                                         pose[s].pose.orientation.z, pose[s].pose.orientation.w]
                                        for s in stamps])
        angle = (target_rotation.inv() * rotations).magnitude()

    def settle(signal: np.ndarray, tolerance: float) -> int | None:
        index = len(signal)
        while index > 0 and signal[index - 1] < tolerance:
            index -= 1
        return None if index == len(signal) else index

    segments = []
    for name in dict.fromkeys(names):
        rows = np.flatnonzero(active == name)
        # What the trajectory manager published is the seed's φ and speed error of the state
        # (not taken on trust: a wrong φ or ṡ in the law's code would differ here).
        np.testing.assert_allclose(
            phi[rows], seed_errors(position[rows], velocity[rows], name, scenario),
            rtol=1e-9, atol=1e-9, err_msg=name)
        e = np.hypot(phi[rows, 0], phi[rows, 1])
        d = (space_curve_distance(position[rows]) if scenario in ("q2", "q3")
             else q1_distance(position[rows], name))
        first = settle(d, SETTLE_DISTANCE)
        window = slice(first or 0, None)
        entry = {
            "name": name, "samples": len(rows), "start": t[rows[0]], "end": t[rows[-1]],
            "settling_time": None if first is None else t[rows[first]] - t[rows[0]],
            "path_error_mean": e[window].mean(), "path_error_max": e[window].max(),
            "distance_mean": d[window].mean(), "distance_max": d[window].max(),
            "speed_mean": speed[rows][window].mean(),
            "speed_error_mean": phi[rows, 2][window].mean(),
        }
        if angle is not None:
            a = angle[rows]
            a_first = settle(a, SETTLE_ATTITUDE)
            entry.update(attitude_error_final=a[-1], attitude_error_max=a.max(),
                         attitude_settling_time=None if a_first is None
                         else t[rows[a_first]] - t[rows[0]])
        segments.append(entry)
    return {"samples": len(stamps), "segments": segments, "position": position}


def assert_metrics_match(reported: dict, expected: dict) -> None:
    assert reported["samples"] == expected["samples"]
    assert [s["name"] for s in reported["segments"]] == \
        [s["name"] for s in expected["segments"]]
    for got, want in zip(reported["segments"], expected["segments"], strict=True):
        for key, value in want.items():
            if key == "name" or value is None:
                assert got[key] == value, key
            elif key == "samples":
                assert got[key] == value
            elif key.startswith("attitude"):
                # scipy's rotation algebra vs our quaternion formula: rounding-level.
                assert got[key] == pytest.approx(value, rel=1e-6, abs=1e-9), key
            else:
                assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


def png_size(path: Path) -> tuple[int, int]:
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", header[16:24])


# ---------------------------------------------------------------- run

@pytest.mark.parametrize("scenario", list(RUNS))
def test_run_writes_bag_figures_and_a_summary_that_agrees_with_the_bag(runs, scenario):
    out = runs[(scenario, "ros")]
    summary = json.loads((out / "summary.json").read_text())
    topics = read_mcap_ros2(out / "bag")
    steps = summary["steps"]
    assert summary["scenario"] == scenario and summary["engine"] == "ros"
    assert summary["duration"] == pytest.approx(float(RUNS[scenario][1]))
    assert steps == round(summary["duration"] / summary["dt"])
    chain = ["/plant/pose", "/plant/twist", "/trajectory/error", "/control/force"]
    if scenario in ("q2", "q3"):
        chain.append("/control/torque")
        assert len(topics["/attitude/setpoint"]) == 1
    for topic in chain:  # every state t_0..t_N and every answer is in the bag, once
        stamps = [_stamp(m) for _, m in topics[topic]]
        assert stamps == [k * round(summary["dt"] * 1e9) for k in range(steps + 1)], topic
    assert summary["real_time_factor"] > 0 and summary["wall_time"]["total"] > 0
    assert summary["parameters"]["plant"]["duration"] == summary["duration"]

    figures = {"trajectory.png", "error.png", "speed.png"}
    if scenario in ("q2", "q3"):
        figures.add("attitude.png")
    assert set(summary["figures"]) == figures
    for name in figures:
        assert (out / name).stat().st_size > 10_000
        assert png_size(out / name) == PNG_SIZE

    expected = independent_metrics(topics, scenario)
    assert_metrics_match(summary["metrics"], expected)
    if scenario == "q1":
        assert [s["name"] for s in summary["metrics"]["segments"]] == ["phi1", "phi2"]
        starts = [s["start"] for s in summary["metrics"]["segments"]]
        assert starts == pytest.approx([0.0, 0.2])


@pytest.mark.parametrize("scenario", ["q1", "q2"])
def test_ros_and_reference_engines_agree(runs, scenario):
    ros = independent_metrics(read_mcap_ros2(runs[(scenario, "ros")] / "bag"), scenario)
    reference = independent_metrics(read_mcap_ros2(runs[(scenario, "reference")] / "bag"),
                                    scenario)
    assert ros["samples"] == reference["samples"]
    assert np.max(np.abs(ros["position"] - reference["position"])) <= 1e-9
    ros_summary = json.loads((runs[(scenario, "ros")] / "summary.json").read_text())
    reference_summary = json.loads(
        (runs[(scenario, "reference")] / "summary.json").read_text())
    for a, b in zip(ros_summary["metrics"]["segments"],
                    reference_summary["metrics"]["segments"], strict=True):
        assert a["name"] == b["name"] and a["samples"] == b["samples"]
        assert a["path_error_max"] == pytest.approx(b["path_error_max"], rel=1e-9)


def test_a_run_leaving_the_envelope_exits_1_and_keeps_what_it_recorded(tmp_path, capfd,
                                                                       monkeypatch):
    # The plant's envelope defines divergence. From (-7, -2) (|p| = 7.28 m) the Q1 field
    # takes the body through |p| = 7.35 m early on: a deterministic "divergence".
    envelope = 7.35
    failures, outs = {}, {}
    for engine in ("reference", "ros"):
        monkeypatch.setenv("ROS_DOMAIN_ID", str(next_domain_id()))
        outs[engine] = tmp_path / engine
        code = _main(["run", "q1", "--engine", engine, "--duration", "0.3",
                      "--out", str(outs[engine]), "-p", f"plant.envelope_position:={envelope}",
                      "-p", "plant.initial_position:=[-7, -2, 0]"])
        assert code == cli.EXIT_RUNTIME
        error = capfd.readouterr().err.strip().splitlines()[-1]
        summary = json.loads((outs[engine] / "summary.json").read_text())
        failures[engine] = summary["failure"]
        assert failures[engine] in error
        assert png_size(outs[engine] / "trajectory.png") == PNG_SIZE
    # Neither engine records the state outside: it is the one after the last recorded.
    poses = {engine: read_mcap_ros2(outs[engine] / "bag")["/plant/pose"] for engine in outs}
    assert [_stamp(m) for _, m in poses["ros"]] == [_stamp(m) for _, m in poses["reference"]]
    last = poses["ros"][-1][1]
    assert np.linalg.norm([last.pose.position.x, last.pose.position.y]) <= envelope
    t_outside = (_stamp(last) + 1_000_000) / 1e9
    assert 0.0 < t_outside < 0.3
    for failure in failures.values():
        assert failure.startswith(f"closed loop diverged at t = {t_outside:.6g} s: position ")
        assert f"beyond envelope_position = {envelope:g} m" in failure


def test_rerun_into_the_same_directory_replaces_the_bag(tmp_path):
    args = ["run", "q2", "--engine", "reference", "--duration", "0.05", "--out", str(tmp_path)]
    assert _main(args) == 0
    first = read_mcap_ros2(tmp_path / "bag")["/trajectory/velocity_setpoint"]
    assert _main([*args[:-2], "--out", str(tmp_path), "-p", "speed:=3"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["parameters"]["trajectory_manager"]["speed"] == 3
    # The bag (one file) is the second run's alone: each stamp once, its setpoints new.
    second = read_mcap_ros2(tmp_path / "bag")["/trajectory/velocity_setpoint"]
    assert [_stamp(m) for _, m in second] == [_stamp(m) for _, m in first] == [
        k * 1_000_000 for k in range(51)]
    speeds = [[np.linalg.norm([m.twist.linear.x, m.twist.linear.y, m.twist.linear.z])
               for _, m in run] for run in (first, second)]
    assert not np.allclose(speeds[0], speeds[1], rtol=0, atol=1e-6)


def test_a_parameter_file_is_a_scenario_and_params_merge_over_it(tmp_path):
    gains = tmp_path / "gains.yaml"
    gains.write_text("trajectory_manager:\n  ros__parameters:\n    speed: 4.0\n    k_s: 20.0\n")
    out = tmp_path / "out"
    config = Path(__file__).resolve().parent.parent / "config" / "q2.yaml"
    assert _main(["run", str(config), "--engine", "reference",
                  "--duration", "0.05", "--rate", "500", "--params", str(gains),
                  "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "q2"  # the file's stem
    assert summary["parameters"]["trajectory_manager"]["speed"] == 4.0
    assert summary["parameters"]["trajectory_manager"]["k_s"] == 20.0
    assert summary["dt"] == 0.002 and summary["steps"] == 25
    assert summary["metrics"]["samples"] == 26


# ---------------------------------------------------------------- report and plot

def test_report_json_matches_values_computed_from_the_bag(runs, capsys):
    out = runs[("q1", "ros")]
    capsys.readouterr()
    assert _main(["report", str(out / "bag"), "--json"]) == 0
    reported = json.loads(capsys.readouterr().out)
    assert reported["scenario"] == "q1" and reported["engine"] == "ros"
    assert reported["settle_on"] == "distance"
    assert reported["tolerances"]["distance"] == SETTLE_DISTANCE
    assert_metrics_match(reported, independent_metrics(read_rosbags(out / "bag"), "q1"))

    assert _main(["report", str(out / "bag")]) == 0
    table = capsys.readouterr().out
    for name in ("phi1", "phi2", "settle", f"< {SETTLE_DISTANCE:g} m"):
        assert name in table


def test_plot_draws_the_figures_from_a_bag(runs, tmp_path, capsys):
    assert _main(["plot", str(runs[("q3", "ros")] / "bag"), "--out", str(tmp_path)]) == 0
    written = {Path(line).name for line in capsys.readouterr().out.split()}
    assert written == {"trajectory.png", "error.png", "speed.png", "attitude.png"}
    for name in written:
        assert png_size(tmp_path / name) == PNG_SIZE


# ---------------------------------------------------------------- parameters and hooks

def test_overrides_reach_every_node_that_declares_them():
    _, parameters = load_scenario("q2")
    assert apply_override(parameters, "mass:=3.5") == ["plant", "translational_controller"]
    assert parameters["plant"]["mass"] == parameters["translational_controller"]["mass"] == 3.5
    assert apply_override(parameters, "attitude_controller.k_r:=1e-3") == \
        ["attitude_controller"]
    assert parameters["attitude_controller"]["k_r"] == 1e-3
    apply_override(parameters, "curve.surface1.radius:=25")
    assert parameters["trajectory_manager"]["curve.surface1.radius"] == 25
    apply_override(parameters, "plant.initial_position:=[1, 2, 3]")
    assert parameters["plant"]["initial_position"] == [1, 2, 3]


REGISTERED = ("analyze", "bench", "compare", "plot", "report", "run", "sweep", "tune")


def test_every_command_comes_from_the_one_registry() -> None:
    """The parser's subcommands are exactly the ``trajstab.commands`` entry points, each a
    Command of that name (setup.py lists them; app never imports bench for it)."""
    from trajstab_ros.app.command import Command, commands

    registered = commands()
    assert [command.name for command in registered] == list(REGISTERED)
    assert all(isinstance(command, Command) for command in registered)
    subparsers = next(action for action in cli.build_parser()._actions
                      if isinstance(action, argparse._SubParsersAction))
    assert sorted(subparsers.choices) == list(REGISTERED)


def test_a_registered_command_is_parsed_and_run(monkeypatch, capsys) -> None:
    """A command added to the registry is all it takes: its arguments parsed, its run's
    code returned, its CliError one line."""
    from trajstab_ros.app import command as command_module
    from trajstab_ros.app.errors import CliError

    def run(args):
        if args.fail:
            raise CliError("it failed", cli.EXIT_RUNTIME)
        print(f"ran with {args.value}")
        return 0

    extra = command_module.Command(
        "extra", "a command of another package",
        lambda parser: (parser.add_argument("value"),
                        parser.add_argument("--fail", action="store_true")), run)
    registered = command_module.commands()
    monkeypatch.setattr(cli, "commands", lambda: [*registered, extra])
    assert _main(["extra", "42"]) == 0
    assert capsys.readouterr().out == "ran with 42\n"
    assert _main(["extra", "1", "--fail"]) == cli.EXIT_RUNTIME
    assert capsys.readouterr().err == "trajstab extra: error: it failed\n"


def test_bench_is_the_benchmark_command(monkeypatch, tmp_path) -> None:
    """``trajstab bench`` runs ``bench.cli.run`` with the benchmark's own options."""
    seen = []

    def fake(options):
        seen.append(options)
        raise SystemExit(0)

    monkeypatch.setattr("trajstab_ros.bench.cli.run_benchmark", fake)
    with pytest.raises(SystemExit):
        _main(["bench", "--quick", "--repeats", "3", "--cases", "monolithic",
               "--out", str(tmp_path / "b.json")])
    assert seen[0].quick and seen[0].repeats == 3 and seen[0].cases == ("monolithic",)


@pytest.mark.parametrize("command", [[], *([name] for name in REGISTERED)])
def test_help_on_every_command(command, capsys):
    assert _main([*command, "--help"]) == 0
    usage = " ".join(["usage: trajstab", *command])
    assert re.match(rf"{usage}\s", capsys.readouterr().out)


# ---------------------------------------------------------------- bad input (subprocess)

def _garbage(tmp_path: Path) -> Path:
    path = tmp_path / "garbage.mcap"
    path.write_bytes(os.urandom(4096))
    return path


def _foreign_bag(tmp_path: Path) -> Path:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from trajstab_ros.bag import BagWriter

    path = tmp_path / "chatter"
    with BagWriter(path) as writer:
        writer.add_topic("/chatter", "std_msgs/msg/String")
        writer.write("/chatter", serialize_message(String(data="hello")), 1)
    return path


def _not_a_directory(tmp_path: Path) -> Path:
    blocker = tmp_path / "file"
    blocker.write_text("in the way")
    return blocker / "out"


BAD_INPUT = [
    # (arguments, expected exit code, words the one-line error must contain)
    (["run", "q9"], 2, ["unknown scenario 'q9'", "q1, q1_fast, q2, q3"]),
    (["run", "q2", "-p", "no_such_gain:=1"], 2, ["no_such_gain", "unknown parameter"]),
    (["run", "q2", "-p", "plant.mass:=-1"], 2, ["plant", "mass", "must be"]),
    (["run", "q2", "-p", "trajectory_manager.k_s:=fast"], 2, ["trajectory_manager", "k_s",
                                                               "number"]),
    (["run", "q2", "-p", "attitude_controller.law:=q7"], 2, ["attitude_controller", "law"]),
    (["run", "q1", "-p", "attitude_controller.k_r:=1"], 2, ["attitude_controller"]),
    (["run", "q2", "--duration", "-1"], 2, ["--duration"]),
    (["run", "q2", "--rate", "0"], 2, ["--rate"]),
    (["run", "q2", "--engine", "gazebo"], 2, ["--engine"]),
    (["run", "q2", "--duration", "0.01", "--out", _not_a_directory], 1, ["output directory"]),
    (["report", "no/such/bag"], 2, ["no/such/bag", "no such bag"]),
    (["report", _garbage], 1, ["garbage.mcap"]),
    (["plot", _foreign_bag], 1, ["plant/pose"]),
    (["report", _foreign_bag], 1, ["plant/pose"]),
]


@pytest.mark.parametrize(("arguments", "code", "words"), BAD_INPUT,
                         ids=[" ".join(a if isinstance(a, str) else a.__name__
                                       for a in case[0]) for case in BAD_INPUT])
def test_bad_input_gives_one_line_and_an_exit_code(arguments, code, words, tmp_path,
                                                   subprocess_env):
    from conftest import assert_one_line_failure

    assert_one_line_failure(arguments, code, words, tmp_path, subprocess_env)


@pytest.mark.parametrize(("sig", "code", "word"), [(signal.SIGTERM, 143, "terminated"),
                                                   (signal.SIGINT, 130, "interrupted")])
def test_a_signal_stops_the_run_and_finalises_the_bag(sig, code, word, tmp_path,
                                                      subprocess_env):
    from trajstab_ros.bag import BagReader

    process = subprocess.Popen(
        [str(TRAJSTAB), "run", "q2", "--duration", "600", "--out", str(tmp_path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=subprocess_env,
        # A child of a non-interactive shell may inherit SIGINT ignored; Ctrl-C semantics.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        lines = []
        for line in process.stderr:  # the first progress line: the graph is stepping
            lines.append(line)
            if line.startswith("["):
                break
        process.send_signal(sig)
        _, rest = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    last = rest.strip().splitlines()[-1]
    assert process.returncode == code, rest
    assert "Traceback" not in rest
    assert last.startswith(f"trajstab run: error: {word} at t = ")
    reader = BagReader(tmp_path / "bag")  # complete (summary written), not truncated
    assert not reader.truncated and reader.topics["/plant/pose"].message_count > 0
