"""sim.launch.py's decisions (trajstab_ros.app.launch_plan), without launch or rclpy."""
from __future__ import annotations

from pathlib import Path

import pytest

from trajstab_ros.app.launch_plan import (
    PRESETS,
    LaunchArgumentError,
    parse_bool,
    parse_duration,
    parse_overrides,
    replay_plan,
    resolve_scenario,
    sim_plan,
)

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"


def executables(plan) -> list[str]:
    return [node.executable for node in plan.nodes]


def plant_extra(plan) -> dict:
    return plan.node("plant").parameters[-1]


def test_every_preset_is_a_config_file() -> None:
    assert sorted(PRESETS) == sorted(p.stem for p in CONFIG.glob("*.yaml"))
    for name in PRESETS:
        assert resolve_scenario(name, CONFIG) == CONFIG / f"{name}.yaml"


def test_a_scenario_may_be_a_params_file(tmp_path) -> None:
    own = tmp_path / "mine.yaml"
    own.write_text((CONFIG / "q2.yaml").read_text())
    assert resolve_scenario(str(own), CONFIG) == own
    with pytest.raises(LaunchArgumentError, match="q1, q1_fast, q2, q3 or a params file"):
        resolve_scenario("q4", CONFIG)


@pytest.mark.parametrize(("scenario", "record", "nodes", "wait"), [
    ("q2", True, ["plant", "trajectory_manager", "translational_controller",
                  "attitude_controller", "recorder"], 3),
    ("q2", False, ["plant", "trajectory_manager", "translational_controller",
                   "attitude_controller"], 2),
    ("q3", True, ["plant", "trajectory_manager", "translational_controller",
                  "attitude_controller", "recorder"], 3),
    ("q1", True, ["plant", "trajectory_manager", "translational_controller", "recorder"], 2),
    ("q1_fast", False, ["plant", "trajectory_manager", "translational_controller"], 1),
])
def test_nodes_and_plant_pose_subscribers(scenario, record, nodes, wait) -> None:
    """No attitude controller when the plant expects no torque; the plant waits for every
    plant/pose subscriber: trajectory manager, attitude controller, recorder."""
    plan = sim_plan(scenario, CONFIG, record=record)
    assert executables(plan) == nodes
    assert plant_extra(plan)["wait_for_subscribers"] == wait
    for node in plan.nodes[:-1] if record else plan.nodes:
        assert node.parameters[0] == str(CONFIG / f"{scenario}.yaml")


def test_duration_bag_and_sim_time() -> None:
    plan = sim_plan("q2", CONFIG, duration="2.5", bag="runs/x", use_sim_time=True)
    assert plant_extra(plan)["duration"] == 2.5
    assert "duration" not in plant_extra(sim_plan("q2", CONFIG))
    recorder = plan.node("recorder")
    assert recorder.arguments == ["-o", "runs/x"]
    assert all(node.parameters[-1]["use_sim_time"] is True for node in plan.nodes)
    assert sim_plan("q2", CONFIG).node("recorder").arguments == []  # recorder's default name


@pytest.mark.parametrize("text", ["-1", "abc", "nan"])
def test_bad_duration_is_refused(text) -> None:
    with pytest.raises(LaunchArgumentError, match="duration"):
        parse_duration(text)


def test_overrides_per_node_with_lists_and_dotted_names() -> None:
    parsed = parse_overrides("trajectory_manager.k_s:=20  plant.initial_position:=[18.0, 0, 1] "
                             "trajectory_manager.curve.surface1.radius:=25.0 "
                             "plant.mode:=realtime")
    assert parsed == {"trajectory_manager": {"k_s": 20, "curve.surface1.radius": 25.0},
                      "plant": {"initial_position": [18.0, 0, 1], "mode": "realtime"}}
    assert parse_overrides("  ") == {}


@pytest.mark.parametrize(("text", "problem"), [
    ("k_s:=20", "expected node.name:=value"),
    ("trajectory_manager.k_s=20", "expected node.name:=value"),
    ("planner.k_s:=20", "unknown node 'planner'"),
])
def test_bad_overrides_are_refused(text, problem) -> None:
    with pytest.raises(LaunchArgumentError, match=problem):
        parse_overrides(text)


def test_overrides_and_params_file_come_after_the_scenario(tmp_path) -> None:
    extra = tmp_path / "gains.yaml"
    extra.write_text("/**/trajectory_manager:\n  ros__parameters:\n    k_s: 20.0\n")
    plan = sim_plan("q2", CONFIG, params=str(extra),
                    overrides="trajectory_manager.k2_e2:=20.0 plant.wait_for_subscribers:=5")
    manager = plan.node("trajectory_manager")
    assert manager.parameters[:2] == [str(CONFIG / "q2.yaml"), str(extra)]
    assert manager.parameters[2]["k2_e2"] == 20.0
    assert plant_extra(plan)["wait_for_subscribers"] == 5  # a larger wish is kept


def test_a_params_file_that_turns_torque_off_drops_the_attitude_controller(tmp_path) -> None:
    extra = tmp_path / "planar.yaml"
    extra.write_text("/**/plant:\n  ros__parameters:\n    expect_torque: false\n")
    assert "attitude_controller" not in executables(sim_plan("q2", CONFIG, params=str(extra)))
    assert "attitude_controller" not in executables(
        sim_plan("q2", CONFIG, overrides="plant.expect_torque:=false"))
    with pytest.raises(LaunchArgumentError, match="no attitude_controller"):
        sim_plan("q1", CONFIG, overrides="attitude_controller.k_r:=1.0")


def test_missing_files_and_an_existing_bag_are_refused(tmp_path) -> None:
    with pytest.raises(LaunchArgumentError, match="params .*no such file"):
        sim_plan("q2", CONFIG, params=str(tmp_path / "none.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant: [1, 2]\n")
    with pytest.raises(LaunchArgumentError, match="ros__parameters"):
        sim_plan("q2", CONFIG, params=str(bad))
    with pytest.raises(LaunchArgumentError, match="already exists"):
        sim_plan("q2", CONFIG, bag=str(tmp_path))
    sim_plan("q2", CONFIG, bag=str(tmp_path), record=False)  # no recorder, no conflict


def test_booleans() -> None:
    assert parse_bool("record", "True") and parse_bool("record", "1")
    assert not parse_bool("record", "false") and not parse_bool("record", "0")
    with pytest.raises(LaunchArgumentError, match="record 'yes'"):
        parse_bool("record", "yes")


def test_every_launched_executable_is_a_console_script() -> None:
    from importlib import metadata

    scripts = {entry.name for entry in metadata.distribution("trajstab_ros").entry_points
               if entry.group == "console_scripts"}
    assert set(executables(sim_plan("q2", CONFIG))) <= scripts


def _state_bag(directory: Path, last_pose: int, last_twist: int) -> Path:
    """A bag with plant/pose stamps 0..last_pose and plant/twist 0..last_twist (ms)."""
    from trajstab_ros.bag import BagWriter
    from trajstab_ros.contract import codec, topics

    path = directory / "states"
    with BagWriter(path) as writer:
        for topic, last in ((topics.PLANT_POSE, last_pose), (topics.PLANT_TWIST, last_twist)):
            writer.add_topic(topic.resolved(), topic.type)
            for k in range(last + 1):
                data = codec.encode(topic, k * 1_000_000, "world",
                                    (0.0,) * codec.doubles_of(topic))
                writer.write(topic.resolved(), data, k * 1_000_000)
    return path


@pytest.mark.parametrize(("scenario", "controllers", "pose", "twist", "answers"), [
    ("q2", ["trajectory_manager", "translational_controller", "attitude_controller"], 2, 3, 5),
    ("q1", ["trajectory_manager", "translational_controller"], 1, 2, 4),  # planar
])
def test_replay_plan_waits_for_every_reader_and_stops_at_the_last_state(
        tmp_path, scenario, controllers, pose, twist, answers) -> None:
    bag = _state_bag(tmp_path, last_pose=7, last_twist=5)  # the last whole state: 5 ms
    plan = replay_plan(str(bag), scenario, CONFIG, out=str(tmp_path / "out"), rate="2",
                       overrides="trajectory_manager.k_s:=20.0")
    assert executables(plan) == [*controllers, "recorder", "player"]
    extra = {node.executable: node.parameters[-1] for node in plan.nodes[:len(controllers)]}
    assert extra["trajectory_manager"] == {"wait_for_subscribers": 2, "k_s": 20.0,
                                           "answer_every_held_state": True}
    assert extra["translational_controller"] == {"wait_for_subscribers": 1,
                                                 "answer_every_held_state": True}
    recorder = plan.node("recorder").arguments
    assert recorder[-2:] == ["--until-stamp", "5000000"]
    assert len(recorder[recorder.index("--topics") + 1:recorder.index("--until-stamp")]) \
        == answers
    player = plan.node("player").arguments
    assert player[0] == str(bag) and player[player.index("--rate") + 1] == "2"
    assert player[-2:] == [f"/plant/pose:={pose}", f"/plant/twist:={twist}"]


@pytest.mark.parametrize(("arguments", "problem"), [
    ({"bag": "nowhere"}, "no such bag"),
    ({"rate": "0"}, "expected a positive playback factor"),
    ({"overrides": "plant.dt:=0.002"}, "runs no plant"),
])
def test_bad_replay_arguments_are_refused(tmp_path, arguments, problem) -> None:
    values = {"bag": str(_state_bag(tmp_path, 3, 3)), "rate": "1.0", "overrides": "",
              **arguments}
    with pytest.raises(LaunchArgumentError, match=problem):
        replay_plan(values.pop("bag"), "q2", CONFIG, **values)


def test_live_adds_the_live_view_on_its_port_and_nobody_waits_for_it() -> None:
    plain, live = sim_plan("q2", CONFIG), sim_plan("q2", CONFIG, live="8765")
    assert "live_view" not in executables(plain)
    assert executables(live) == [*executables(plain), "live_view"]
    assert live.node("live_view").parameters == [{"port": 8765}]
    assert plant_extra(live)["wait_for_subscribers"] == plant_extra(plain)["wait_for_subscribers"]
    assert sim_plan("q2", CONFIG, live=" 0 ").node("live_view").parameters == [{"port": 0}]


@pytest.mark.parametrize("text", ["x", "-1", "65536", "80.5"])
def test_bad_live_port_is_refused(text: str) -> None:
    with pytest.raises(LaunchArgumentError, match="live"):
        sim_plan("q2", CONFIG, live=text)
