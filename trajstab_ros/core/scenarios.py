"""The seed's presets (q1, q1_fast, q2, q3) as per-node ROS parameter sets, and their yaml.

A ``Scenario`` holds, for each node, the flat (dotted) parameters of that node; the yaml
file ``config/<name>.yaml`` is generated from it (``write_params_file``) and a test keeps the
committed files equal to what the presets generate. ``load_params_file`` reads any
``--params-file``-style yaml back into the same structure.

Every gain is the seed's. What the seed leaves out is chosen here and justified next to
the value (see the module-level notes below and each preset's description).

Control rate (all presets): dt = 1 ms (1 kHz). The sampled loops have fast modes
λ ≈ k_e‖∇φ‖² = 10·12² = 1440 s⁻¹ on φ3 of Q1 and K_φ‖∇φ1‖² = 1·40² = 1600 s⁻¹ in Q3; under
zero-order hold such a mode stays stable only for λ·dt below ~2. Measured (test_reference):
at 2 ms both loops diverge within 0.2 s, at 1.5 ms they survive but ring at ~10³ m/s, at 1 ms
they converge; 1 kHz is the slowest round rate with margin. The presets were run through
their whole duration (including Q1's two switches) at this rate.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from trajstab_ros.core.schema import (
    ATTITUDE_CONTROLLER,
    NODE_NAMES,
    PLANT,
    TRAJECTORY_MANAGER,
    TRANSLATIONAL_CONTROLLER,
    node_specs,
)

CONTROL_DT = 0.001  # s; see the module docstring
# Robustness parameters: the schema's defaults, written out in every preset so the files
# show them. The defaults are >= 30x above the peaks of every preset's full run at 1 kHz
# (see parameters.PLANT_SPECS; test_scenarios re-measures them on shortened runs).
PLANT_LIMITS = ("max_force", "max_torque", "invalid_command", "envelope_position",
                "envelope_speed", "envelope_angular_rate")
DIAGNOSTICS_PERIOD = node_specs(PLANT)["diagnostics_period"].default  # s, wall clock
ONE_OVER_SQRT3 = 1.0 / math.sqrt(3.0)


class ScenarioError(ValueError):
    """An unknown scenario name or a malformed parameter file (the message says which)."""


@dataclass(frozen=True)
class Scenario:
    """A named closed loop: ``parameters`` = {node_name: {flat parameter name: value}};
    ``duration`` (s simulated) is also the plant's ``duration``."""

    name: str
    description: str
    duration: float
    parameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def with_parameters(self, overrides: Mapping[str, Mapping[str, Any]]) -> Scenario:
        """A copy with some parameters replaced ({node: {name: value}})."""
        merged = {node: dict(values) for node, values in self.parameters.items()}
        for node, values in overrides.items():
            merged.setdefault(node, {}).update(values)
        duration = merged.get(PLANT, {}).get("duration", self.duration)
        return Scenario(self.name, self.description, float(duration), merged)


def _plant(mass: float, inertia: list[float], position: list[float], velocity: list[float],
           rotvec: list[float], duration: float, expect_torque: bool) -> dict[str, Any]:
    return {
        "mass": mass,
        "inertia": inertia,
        "initial_position": position,
        "initial_velocity": velocity,
        "initial_rotvec": rotvec,
        "initial_angular_velocity": [0.0, 0.0, 0.0],
        "dt": CONTROL_DT,
        "mode": "lockstep",
        "rate": 1.0 / CONTROL_DT,
        "command_timeout": 1.0,
        "expect_torque": expect_torque,
        "duration": duration,
        "wait_for_subscribers": 1,
        "frame_id": "world",
        **{name: node_specs(PLANT)[name].default for name in PLANT_LIMITS},
        "diagnostics_period": DIAGNOSTICS_PERIOD,
    }


# --- Q1 -----------------------------------------------------------------------------------
# Mass: the seed gives none; it cancels in the closed loop (q̈ = F/m = v̄̇ - k_q(q̇ - v̄)), so
# 1 kg is used (force numerically equal to the commanded acceleration). Inertia: the point
# mass has no attitude loop; identity, torque-free, at rest.
# Initial state: at rest, 0.5 m outside φ1 (3 m from its centre, at -25°). The seed switches
# by time, wherever the robot is: at 80 s it is on the line φ2, somewhere along a 5 m stretch
# that depends on its phase on φ1 at 60 s, i.e. on the initial state. From most starting
# points it is then up to 3.3 m outside φ3, where the cubic field -k_e φ3 ∇φ3 asks for
# ~10⁴ m/s and has a pole ~k_e(6ρ² - 72) ≈ 4500 s⁻¹, beyond what the 1 kHz sampled loop
# handles (some starts diverge there, others survive with a 10⁴ m/s spike). From this start
# the robot reaches the line ∩ φ3 crossing at 80 s (ρ = 6.02 m from φ3's centre) and joins
# φ3 at path speed, so the whole 450 s run is stable at 1 kHz without changing the law.
Q1_MASS = 1.0
Q1_INITIAL_POSITION = [-4.281, -6.268, 0.0]
# q1_fast (ṡ_d = 5): 20 s on the line carry the robot 71 m along it, ~45 m past φ3, for
# every initial state. Joining φ3 from there needs a pole of ~k_e·6ρ² ≈ 10⁵ s⁻¹ (a >100 kHz
# loop); at 1 kHz the seed's field diverges. The preset therefore enables the speed limit
# (max_speed, beyond the seed): v̄ is scaled to ≤ 20 m/s with its derivative consistent.
# 20 m/s is 4x the fastest on-path setpoint (5 m/s on the line), so the limit acts only
# during the approach at t = 0 and the return to φ3 after 80 s (~2 s); everywhere else the
# loop is the seed's.
Q1_FAST_MAX_SPEED = 20.0


def _q1_trajectory(speed: float, max_speed: float) -> dict[str, Any]:
    return {
        "law": "field",
        "speed": speed,
        "theta": math.pi / 4,
        "k_e": 10.0,
        "normalized": False,
        "max_speed": max_speed,
        "segments": ["phi1", "phi2", "phi3"],
        # φ1 = (x+7)² + (y+5)² - 6.25, for t < 60 s
        "phi1.shape": "circle", "phi1.center": [-7.0, -5.0], "phi1.radius": 2.5,
        "phi1.switch": "time", "phi1.duration": 60.0,
        # φ2 = -sin(π/3) x + cos(π/3) y + 1.4, for 60 s <= t < 80 s
        "phi2.shape": "line", "phi2.angle": math.pi / 3, "phi2.offset": 1.4,
        "phi2.switch": "time", "phi2.duration": 20.0,
        # φ3 = (x-10)² + (y-10)² - 36, from 80 s on
        "phi3.shape": "circle", "phi3.center": [10.0, 10.0], "phi3.radius": 6.0,
        "phi3.switch": "time", "phi3.duration": 0.0,
        "diagnostics_period": DIAGNOSTICS_PERIOD,
    }


def _q1(name: str, speed: float, duration: float, max_speed: float) -> Scenario:
    limit = (f" Speed limit max_speed = {max_speed:g} m/s (beyond the seed): without it the "
             "return to phi3 from 45 m past it at 80 s diverges at 1 kHz." if max_speed
             else "")
    return Scenario(
        name=name,
        description=(
            f"Seed Q1: point mass on phi1 (circle) -> phi2 (line) -> phi3 (circle), switched "
            f"at 60 s and 80 s; velocity field, s_dot_d = {speed:g} m/s, k_e = 10, k_q = 7, "
            f"theta = pi/4; {duration:g} s at 1 kHz. Mass 1 kg (cancels). Starts at rest at "
            f"{Q1_INITIAL_POSITION[:2]}, 0.5 m outside phi1, chosen so that with s_dot_d = 2 "
            "the 80 s switch finds the robot on phi3 (stable at 1 kHz, no jump)." + limit),
        duration=duration,
        parameters={
            PLANT: _plant(Q1_MASS, [1.0, 1.0, 1.0], Q1_INITIAL_POSITION, [0.0, 0.0, 0.0],
                          [0.0, 0.0, 0.0], duration, expect_torque=False),
            TRAJECTORY_MANAGER: _q1_trajectory(speed, max_speed),
            TRANSLATIONAL_CONTROLLER: {"mass": Q1_MASS, "k_q": 7.0,
                                       "diagnostics_period": DIAGNOSTICS_PERIOD},
        })


# --- Q2 / Q3: the space curve x² + y² = 400, z + y = 10 ------------------------------------
Q23_MASS = 2.3
Q23_INERTIA = [1.7, 1.7, 1.7]
Q23_INITIAL_ROTVEC = [0.0, 1.0, 0.0]  # the seed's n0
Q23_TARGET_ROTVEC = [ONE_OVER_SQRT3] * 3  # the seed's n_des
# Q2 starts at rest off both surfaces (path errors e1 = -76 m², e2 = -10 m to converge);
# 60 s = two laps of the 152 m curve at 5 m/s, the transients end within ~10 s.
Q2_INITIAL_POSITION = [18.0, 0.0, 0.0]
Q2_DURATION = 60.0
# Q3 starts at rest on the curve (see the q3 description for why); 160 s ≈ one lap at 1 m/s.
Q3_INITIAL_POSITION = [20.0, 0.0, 10.0]
Q3_DURATION = 160.0


def _curve(extra: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "segments": ["curve"],
        "curve.surface1.shape": "cylinder", "curve.surface1.center": [0.0, 0.0],
        "curve.surface1.radius": 20.0,
        "curve.surface2.shape": "plane", "curve.surface2.normal": [0.0, 1.0, 1.0],
        "curve.surface2.offset": -10.0,
        **extra,
        "diagnostics_period": DIAGNOSTICS_PERIOD,
    }


def _q2() -> Scenario:
    return Scenario(
        name="q2",
        description=(
            "Seed Q2: rigid body m = 2.3 kg, J = 1.7 I on the intersection of x^2+y^2 = 400 "
            "and z+y = 10; task-space law s_dot_des = 5, K_s = 50, K_1e1 = 1, K_2e1 = 10, "
            "K_1e2 = 1, K_2e2 = 10 (k_q = 0: pure acceleration law); attitude k_r = 50, "
            "K_w = 20 from n0 = [0,1,0] to n_des = [1,1,1]/sqrt(3). Starts at rest at "
            f"{Q2_INITIAL_POSITION}, 2 m inside the cylinder and 7.1 m off the plane, so both "
            f"path errors visibly converge; {Q2_DURATION:g} s = two laps of the 152 m curve."),
        duration=Q2_DURATION,
        parameters={
            PLANT: _plant(Q23_MASS, Q23_INERTIA, Q2_INITIAL_POSITION, [0.0, 0.0, 0.0],
                          Q23_INITIAL_ROTVEC, Q2_DURATION, expect_torque=True),
            TRAJECTORY_MANAGER: _curve({
                "law": "task_space", "speed": 5.0, "k_s": 50.0,
                "k1_e1": 1.0, "k2_e1": 10.0, "k1_e2": 1.0, "k2_e2": 10.0}),
            TRANSLATIONAL_CONTROLLER: {"mass": Q23_MASS, "k_q": 0.0,
                                       "diagnostics_period": DIAGNOSTICS_PERIOD},
            ATTITUDE_CONTROLLER: {
                "law": "q2", "inertia": Q23_INERTIA, "k_r": 50.0, "k_omega": 20.0,
                "target_rotvec": Q23_TARGET_ROTVEC, "diagnostics_period": DIAGNOSTICS_PERIOD},
        })


def _q3() -> Scenario:
    k_v = 1.0  # K = diag(1,1,1,10,10,10): K_v = 1 N·s/m, K_ω = 10 N·m·s
    return Scenario(
        name="q3",
        description=(
            "Seed Q3: the Q2 body and curve with passivity-based control, "
            "K = diag(1,1,1,10,10,10) (K_v = 1 -> k_q = K_v/m, K_omega = 10), K_phi = I, "
            "k_w = 3, s_dot_des = 1. Starts at rest on the curve at "
            f"{Q3_INITIAL_POSITION}: with K_v/m = 0.43/s the velocity error q_dot - v_d "
            "decays slowly while v_d = -K_phi(phi1 grad phi1 + ...) is ~1600/s per metre of "
            "distance, so a start off the path at rest races round the curve (from Q2's "
            "start (18, 0, 0): 2700 m/s peak, 40 m jump to the far side). On the curve the "
            "transients are the speed (0 -> 1 m/s) and the attitude (n0 -> n_des). "
            f"{Q3_DURATION:g} s = one lap at 1 m/s."),
        duration=Q3_DURATION,
        parameters={
            PLANT: _plant(Q23_MASS, Q23_INERTIA, Q3_INITIAL_POSITION, [0.0, 0.0, 0.0],
                          Q23_INITIAL_ROTVEC, Q3_DURATION, expect_torque=True),
            TRAJECTORY_MANAGER: _curve({
                "law": "passivity", "speed": 1.0, "k_phi": [1.0, 1.0, 1.0],
                "max_speed": 0.0}),
            TRANSLATIONAL_CONTROLLER: {"mass": Q23_MASS, "k_q": k_v / Q23_MASS,
                                       "diagnostics_period": DIAGNOSTICS_PERIOD},
            ATTITUDE_CONTROLLER: {
                "law": "q3", "inertia": Q23_INERTIA, "k_w": 3.0, "k_omega": 10.0,
                "target_rotvec": Q23_TARGET_ROTVEC, "diagnostics_period": DIAGNOSTICS_PERIOD},
        })


SCENARIOS: dict[str, Scenario] = {
    "q1": _q1("q1", speed=2.0, duration=450.0, max_speed=0.0),
    "q1_fast": _q1("q1_fast", speed=5.0, duration=300.0, max_speed=Q1_FAST_MAX_SPEED),
    "q2": _q2(),
    "q3": _q3(),
}


def get_scenario(name: str) -> Scenario:
    """The preset of that name. Raises ScenarioError listing the known names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario '{name}'; known: {', '.join(SCENARIOS)}") \
            from None


# --- parameter files ----------------------------------------------------------------------


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        *parents, leaf = name.split(".")
        node = nested
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = list(value) if isinstance(value, tuple) else value
    return nested


def params_yaml(scenario: Scenario) -> str:
    """The ROS parameter file text of a scenario (``node: ros__parameters: ...``)."""
    # "/**/<node>" matches the node in any namespace (-r __ns:=/robot1), plain "<node>" only
    # in the root namespace.
    document = {f"/**/{node}": {"ros__parameters": _nest(values)}
                for node, values in scenario.parameters.items()}
    header = "".join(f"# {line}\n" for line in _wrap(
        f"{scenario.name}: {scenario.description}"))
    header += "# Generated by trajstab_ros.core.scenarios.write_params_file; do not edit.\n"
    return header + yaml.dump(document, Dumper=_NoAliasDumper, sort_keys=False,
                              default_flow_style=False, width=100)


class _NoAliasDumper(yaml.SafeDumper):
    """rcl's params-file parser rejects yaml anchors/aliases ("Will not support aliasing"),
    which safe_dump emits for a list shared by two nodes (e.g. the inertia). Mappings are
    written as blocks, lists inline (``center: [-7.0, -5.0]``)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


_NoAliasDumper.add_representer(
    list, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data,
                                                         flow_style=True))


def _wrap(text: str, width: int = 96) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width)


def write_params_file(scenario: Scenario, directory: str | Path) -> Path:
    """Write ``<directory>/<scenario.name>.yaml``; returns its path."""
    path = Path(directory) / f"{scenario.name}.yaml"
    path.write_text(params_yaml(scenario))
    return path


def _flatten(prefix: str, value: Any, out: dict[str, Any], where: str) -> None:
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                raise ScenarioError(f"{where}: parameter names must be strings, got {key!r}")
            _flatten(f"{prefix}{key}.", item, out, where)
    else:
        out[prefix[:-1]] = value


def parse_params_yaml(text: str, source: str = "<string>") -> dict[str, dict[str, Any]]:
    """{node_name: {flat parameter: value}} from a ROS parameter file's text.

    Accepts ``node: {ros__parameters: ...}``, also namespaced (``/ns/node``,
    ``/**/node``: the node's own name counts) and the ``/**`` wildcard, whose parameters
    apply to every node of NODE_NAMES. Raises ScenarioError naming the file and the problem.
    """
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{source}: not valid yaml: {exc}") from None
    if not isinstance(document, Mapping) or not document:
        raise ScenarioError(f"{source}: expected a mapping 'node_name: ros__parameters: ...'")
    result: dict[str, dict[str, Any]] = {}
    wildcard: dict[str, Any] = {}
    for node, body in document.items():
        if not isinstance(node, str):
            raise ScenarioError(f"{source}: node names must be strings, got {node!r}")
        if not isinstance(body, Mapping) or "ros__parameters" not in body:
            raise ScenarioError(f"{source}: node '{node}' has no 'ros__parameters' mapping")
        params = body["ros__parameters"]
        if not isinstance(params, Mapping):
            raise ScenarioError(f"{source}: '{node}.ros__parameters' must be a mapping")
        flat: dict[str, Any] = {}
        _flatten("", params, flat, f"{source}: node '{node}'")
        if node == "/**":
            wildcard.update(flat)
            continue
        result.setdefault(node.rstrip("/").split("/")[-1], {}).update(flat)
    if wildcard:
        for node in NODE_NAMES:
            if node in result:
                result[node] = {**wildcard, **result[node]}
    return result


def load_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a ROS parameter file into {node_name: {flat parameter: value}}."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    return parse_params_yaml(text, str(path))
