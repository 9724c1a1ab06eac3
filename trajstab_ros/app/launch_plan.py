"""What ``launch/sim.launch.py`` starts, decided from its arguments without launch or rclpy.

The launch file only turns a ``SimPlan`` into launch_ros ``Node`` actions; every decision
(which params file, which nodes, which parameters on top of the files, how many plant/pose
subscribers the plant waits for) is made here, so it is unit-tested without the ROS tools.
A bad argument raises ``LaunchArgumentError`` with one line saying what is wrong.
"""
from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajstab_ros.core import schema
from trajstab_ros.core.scenarios import SCENARIOS

PRESETS = tuple(SCENARIOS)  # config/<name>.yaml in the package's share
NODES = schema.NODE_NAMES  # plant, trajectory_manager, translational_controller, attitude_...

# An `overrides` item starts where a `[node.]name:=` begins, so a value may hold spaces
# (a list such as `[18.0, 0.0, 0.0]`).
_OVERRIDE_START = re.compile(r"\s+(?=[A-Za-z_][\w.]*:=)")


class LaunchArgumentError(ValueError):
    """A launch argument that cannot be used; ``str()`` is the one line to show."""


@dataclass(frozen=True)
class NodeSpec:
    """One process: ``parameters`` are params-file paths and dicts, later ones win (as
    launch_ros passes them, one ``--params-file`` each); ``arguments`` its own options."""

    executable: str
    parameters: list[str | dict[str, Any]] = field(default_factory=list)
    arguments: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class SimPlan:
    """The processes of a run, plant first."""

    scenario_file: Path
    nodes: list[NodeSpec]

    def node(self, executable: str) -> NodeSpec | None:
        return next((n for n in self.nodes if n.executable == executable), None)


def resolve_scenario(scenario: str, config_dir: Path) -> Path:
    """A preset name (``config_dir/<name>.yaml``) or the path of a params file."""
    scenario = scenario.strip()
    if scenario in PRESETS:
        return config_dir / f"{scenario}.yaml"
    path = Path(scenario).expanduser()
    if path.is_file():
        return path.resolve()
    raise LaunchArgumentError(
        f"scenario '{scenario}': expected one of {', '.join(PRESETS)} or a params file "
        "(no such file)")


def parse_overrides(text: str) -> dict[str, dict[str, Any]]:
    """``overrides``: items ``node.name:=value`` separated by spaces -> {node: {name: value}}.

    Values are read as ``-p name:=value`` reads them (yaml: 20, 2.5, true, [1.0, 2.0]);
    ``name`` may be dotted (``trajectory_manager.curve.surface1.radius:=25.0``)."""
    from trajstab_ros.app.overrides import parse_value

    result: dict[str, dict[str, Any]] = {}
    for item in _OVERRIDE_START.split(text.strip()) if text.strip() else []:
        name, sep, raw = item.partition(":=")
        node, _, parameter = name.partition(".")
        if not sep or not parameter:
            raise LaunchArgumentError(
                f"overrides: '{item}': expected node.name:=value (node: {', '.join(NODES)})")
        if node not in NODES:
            raise LaunchArgumentError(
                f"overrides: '{item}': unknown node '{node}' (nodes: {', '.join(NODES)})")
        result.setdefault(node, {})[parameter] = parse_value(raw)
    return result


def _number(name: str, text: str, convert: type, valid, expected: str):
    """``text`` as a number (``convert``) for which ``valid`` holds; empty = None."""
    if not text.strip():
        return None
    try:
        value = convert(text)
    except ValueError:
        value = None
    if value is None or not valid(value):  # (a NaN is not valid either)
        raise LaunchArgumentError(f"{name} '{text}': expected {expected}")
    return value


def parse_duration(text: str) -> float | None:
    """``duration``: simulated seconds (> 0, or 0 = forever); empty = the scenario's."""
    return _number("duration", text, float, lambda v: v >= 0.0, "simulated seconds >= 0")


def parse_bool(name: str, text: str) -> bool:
    """A launch boolean as launch's conditions read it (true/false, 1/0, case-insensitive)."""
    value = text.strip().lower()
    if value in ("true", "1"):
        return True
    if value in ("false", "0"):
        return False
    raise LaunchArgumentError(f"{name} '{text}': expected true or false")


def parse_port(text: str) -> int | None:
    """``live``: a TCP port (0 = any free one) for the live view; empty = no live view."""
    return _number("live", text, int, lambda v: 0 <= v <= 65535,
                   "a TCP port 0..65535 (empty = no live view)")


def parse_rate(text: str) -> float:
    """``rate``: the player's positive playback factor."""
    speed = _number("rate", text, float, lambda v: 0.0 < v < float("inf"),
                    "a positive playback factor")
    if speed is None:
        raise LaunchArgumentError(f"rate '{text}': expected a positive playback factor")
    return speed


def _parameter_files(scenario: str, params: str, config_dir: Path) -> list[Path]:
    """The scenario's params file, then ``params`` (if given) on top of it."""
    files = [resolve_scenario(scenario, config_dir)]
    if params.strip():
        extra = Path(params.strip()).expanduser()
        if not extra.is_file():
            raise LaunchArgumentError(f"params '{params}': no such file")
        files.append(extra.resolve())
    return files


def _runs_attitude(files: list[Path], per_node: Mapping[str, Mapping[str, Any]]) -> bool:
    """Whether the attitude controller runs: the plant expects torque (false in the planar
    presets). Overrides for an attitude controller that does not run are refused."""
    plant = _merged(files, per_node).get(schema.PLANT, {})
    attitude = bool(plant.get("expect_torque",
                              schema.node_specs(schema.PLANT)["expect_torque"].default))
    if not attitude and schema.ATTITUDE_CONTROLLER in per_node:
        raise LaunchArgumentError("overrides: this scenario runs no attitude_controller "
                                  "(the plant's expect_torque is false)")
    return attitude


def _new_bag(name: str, text: str) -> str:
    """A bag directory the recorder is to create (empty = its default name)."""
    if text.strip() and Path(text.strip()).expanduser().exists():
        raise LaunchArgumentError(f"{name} '{text}': already exists (the recorder never "
                                  "overwrites a bag)")
    return text.strip()


def _merged(files: list[Path], overrides: Mapping[str, Mapping[str, Any]]
            ) -> dict[str, dict[str, Any]]:
    """The parameters each node ends up with from ``files`` then ``overrides``."""
    from trajstab_ros.core.scenarios import ScenarioError, load_params_file

    merged: dict[str, dict[str, Any]] = {}
    for path in files:
        try:
            for node, values in load_params_file(path).items():
                merged.setdefault(node, {}).update(values)
        except ScenarioError as error:
            raise LaunchArgumentError(str(error)) from None
    for node, values in overrides.items():
        merged.setdefault(node, {}).update(values)
    return merged


def sim_plan(scenario: str, config_dir: Path, *, params: str = "", overrides: str = "",
             duration: str = "", record: bool = True, bag: str = "",
             use_sim_time: bool = False, live: str = "") -> SimPlan:
    """The processes of ``sim.launch.py`` for these arguments (see its descriptions).

    The attitude controller runs when the plant expects torque (``expect_torque``, false in
    the planar presets). The plant's ``wait_for_subscribers`` is raised to the number of
    plant/pose subscribers of this launch (trajectory manager, attitude controller,
    recorder; plant/twist has those and the translational controller), so t_0 goes out
    only when all of them, the recorder included, are matched. With a recorder, the
    controllers' ``wait_for_subscribers`` is 2 (their downstream node and the recorder):
    each holds its first answer until the recorder's subscription is matched too, or the
    volatile chain would not deliver it (t_0 waits for them: the plant times out no t_0).
    ``live`` (a port) adds the live view, which nobody waits for (it reads best effort).
    """
    files = _parameter_files(scenario, params, config_dir)
    per_node = parse_overrides(overrides)
    seconds = parse_duration(duration)
    live_port = parse_port(live)
    plant = _merged(files, per_node).get(schema.PLANT, {})
    attitude = _runs_attitude(files, per_node)
    bag = _new_bag("bag", bag) if record else bag.strip()

    pose_listeners = 1 + attitude + record
    extra_plant: dict[str, Any] = {"wait_for_subscribers": max(
        pose_listeners, int(plant.get("wait_for_subscribers", 1)))}
    if seconds is not None:
        extra_plant["duration"] = seconds
    sim_time = {"use_sim_time": use_sim_time}
    names = [schema.PLANT, schema.TRAJECTORY_MANAGER, schema.TRANSLATIONAL_CONTROLLER]
    if attitude:
        names.append(schema.ATTITUDE_CONTROLLER)
    # Readers of each controller output in this launch: the downstream node, the recorder.
    extra_controller: dict[str, Any] = {"wait_for_subscribers": 1 + record}
    nodes = []
    for name in names:
        if name == schema.PLANT:  # (a smaller wish than the listeners is raised)
            extra = {**per_node.get(name, {}), **extra_plant, **sim_time}
        else:  # (a user's own value wins)
            extra = {**extra_controller, **per_node.get(name, {}), **sim_time}
        nodes.append(NodeSpec(name, [*map(str, files), extra]))
    if record:
        nodes.append(NodeSpec("recorder", [sim_time], ["-o", bag] if bag else []))
    if live_port is not None:
        nodes.append(NodeSpec("live_view", [{"port": live_port}]))
    return SimPlan(files[0], nodes)


def last_state_stamp(bag: str) -> int:
    """The header stamp (ns) of the last state the bag holds both halves of (plant/pose and
    plant/twist, root namespace): what the replayed nodes answer last."""
    from trajstab_ros.bag import BagError, BagReader
    from trajstab_ros.contract import codec, topics

    path = Path(bag.strip()).expanduser()
    if not bag.strip() or not path.exists():
        raise LaunchArgumentError(f"bag '{bag}': no such bag (a directory with metadata.yaml "
                                  "or an .mcap file)")
    states = (topics.PLANT_POSE.resolved(), topics.PLANT_TWIST.resolved())
    last: dict[str, int] = {}
    try:
        for message in BagReader(path).messages(states):
            stamp = codec.decode_stamp(message.data)
            last[message.topic] = max(stamp, last.get(message.topic, stamp))
    except (BagError, codec.CdrError) as error:
        raise LaunchArgumentError(f"bag '{bag}': {error}") from None
    if len(last) < len(states):
        raise LaunchArgumentError(f"bag '{bag}': holds no {' and '.join(states)} to replay")
    return min(last.values())


def replay_plan(bag: str, scenario: str, config_dir: Path, *, params: str = "",
                overrides: str = "", out: str = "", rate: str = "1.0") -> SimPlan:
    """The processes of ``replay.launch.py``: the recorded states of ``bag`` played into a
    fresh trajectory manager and controllers (the scenario's gains, changed by ``params``
    and ``overrides``; no plant), and a recorder of what they answer into ``out``.

    Nothing is lost and the launch ends by itself: the player starts once every node that
    reads plant/pose and plant/twist is subscribed (``--wait-for``, per topic); each node
    holds its first answer until the recorder (and, for the trajectory manager, the
    translational controller) is matched on its outputs; the recorder finishes once every
    answer topic reached the bag's last state (``--until-stamp``), and its exit ends the
    launch.
    """
    from trajstab_ros.contract import topics

    speed = parse_rate(rate)
    out = _new_bag("out", out)
    last = last_state_stamp(bag)
    files = _parameter_files(scenario, params, config_dir)
    per_node = parse_overrides(overrides)
    if schema.PLANT in per_node:
        raise LaunchArgumentError("overrides: a replay runs no plant (the states come from "
                                  "the bag)")
    attitude = _runs_attitude(files, per_node)
    # Readers of each node's outputs here: the trajectory manager's setpoints go to the
    # translational controller and the recorder, the controllers' commands to the recorder.
    readers = {schema.TRAJECTORY_MANAGER: 2, schema.TRANSLATIONAL_CONTROLLER: 1,
               schema.ATTITUDE_CONTROLLER: 1}
    names = [schema.TRAJECTORY_MANAGER, schema.TRANSLATIONAL_CONTROLLER]
    answers = [topics.VELOCITY_SETPOINT, topics.ACCEL_SETPOINT, topics.PATH_ERROR,
               topics.FORCE]
    if attitude:
        names.append(schema.ATTITUDE_CONTROLLER)
        answers.append(topics.TORQUE)
    nodes = [NodeSpec(name, [*map(str, files),
                             {"wait_for_subscribers": readers[name],
                              "answer_every_held_state": True, **per_node.get(name, {})}])
             for name in names]
    recorder = ["--topics", *(topic.resolved() for topic in answers), "--until-stamp", str(last)]
    nodes.append(NodeSpec("recorder", [], (["-o", out] if out else []) + recorder))
    # plant/pose: trajectory manager (+ attitude controller); plant/twist: and the
    # translational controller
    pose, twist = topics.PLANT_POSE.resolved(), topics.PLANT_TWIST.resolved()
    nodes.append(NodeSpec("player", [], [
        str(Path(bag.strip()).expanduser()), "--topics", pose, twist, "--rate", f"{speed:g}",
        "--wait-for", f"{pose}:={1 + attitude}", f"{twist}:={2 + attitude}"]))
    return SimPlan(files[0], nodes)
