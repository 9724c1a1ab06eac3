"""Node parameters -> frozen configuration objects the controllers and the plant use.

Input: one node's parameters as a flat mapping with dotted names, exactly as ROS flattens a
nested yaml (``'phi1.shape'``, ``'curve.surface1.radius'``). Every value is validated by
``schema.validate_node`` first. Output: frozen dataclasses; a node that changes a
parameter at run time merges the new value into its dict and builds the config again
(paths are cached, so that is cheap), then hands it to the logic (``TrajectoryLogic.
reconfigure`` keeps the schedule's state). Errors are ``ConfigError`` naming the node, the
parameter and the problem.
"""
from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from dataclasses import dataclass
from dataclasses import field as derived
from typing import Any

import numpy as np

from trajstab_ros.core import attitude, schema
from trajstab_ros.core.guidance import FieldGains, PassivityGains, TaskSpaceGains
from trajstab_ros.core.paths import Path, PathError, path_from_spec
from trajstab_ros.core.plant import (
    RigidBodyParams,
    RigidBodyState,
    dt_ns,
    make_state,
    seconds,
)
from trajstab_ros.core.schedule import Segment
from trajstab_ros.core.schema import (
    ATTITUDE_CONTROLLER,
    PLANT,
    TRAJECTORY_MANAGER,
    TRANSLATIONAL_CONTROLLER,
    ParameterError,
)
from trajstab_ros.core.validation import Envelope
from trajstab_ros.core.vec3 import xyz


class ConfigError(ValueError):
    """A node's parameters cannot be used: names the node, the parameter and the problem."""

    def __init__(self, node: str, parameter: str, problem: str) -> None:
        super().__init__(f"{node}: parameter '{parameter}': {problem}")
        self.node = node
        self.parameter = parameter
        self.problem = problem


@dataclass(frozen=True, eq=False)
class PlantConfig:
    """The plant node: body, initial state, stepping, command limits and envelope.

    ``dt`` is ``seconds(dt_ns)``: the step length the integrator uses, in s, derived from the
    integer-nanosecond step so it matches the stamps exactly. ``max_force`` (N) and
    ``max_torque`` (N·m) bound the accepted commands, ``invalid_command`` ('hold' | 'zero')
    says what replaces a rejected one (``validation.CommandGate``); leaving ``envelope``
    (``validation.check_envelope``) is a divergence. ``diagnostics_period``: throttle (s).
    """

    params: RigidBodyParams
    initial_state: RigidBodyState
    dt: float
    dt_ns: int
    mode: str
    rate: float
    command_timeout: float
    expect_torque: bool
    duration: float
    wait_for_subscribers: int
    frame_id: str
    max_force: float
    max_torque: float
    invalid_command: str
    envelope: Envelope
    diagnostics_period: float

    @property
    def steps(self) -> int:
        """Number of steps in ``duration`` (0 when the run is unbounded)."""
        return int(round(self.duration / self.dt))


@dataclass(frozen=True, eq=False)
class TrajectoryConfig:
    """The trajectory manager: law, the gains of every law, the segments in order."""

    law: str
    field: FieldGains
    task_space: TaskSpaceGains
    passivity: PassivityGains
    segments: tuple[Segment, ...]
    diagnostics_period: float = 1.0

    @property
    def dim(self) -> int:
        return schema.law_dim(self.law)

    @property
    def gains(self) -> FieldGains | TaskSpaceGains | PassivityGains:
        """The gains of the active law."""
        return {"field": self.field, "task_space": self.task_space,
                "passivity": self.passivity}[self.law]


@dataclass(frozen=True, eq=False)
class TranslationalConfig:
    """F = m (a_ff - k_q (v - v_d)): mass (kg), k_q (1/s); diagnostics throttle (s)."""

    mass: float
    k_q: float
    diagnostics_period: float = 1.0


@dataclass(frozen=True, eq=False)
class AttitudeConfig:
    """Attitude law ('q2' | 'q3'), inertia (3x3, body, kg·m²), the gains of both laws, and the
    default target as Euler vector (rad, body→world) and matrix; diagnostics throttle (s)."""

    law: str
    inertia: np.ndarray
    q2: attitude.Q2AttitudeGains
    q3: attitude.Q3AttitudeGains
    target_rotvec: np.ndarray
    target_rotation: np.ndarray
    diagnostics_period: float = 1.0
    # The same as floats for the laws (computed once; not constructor arguments):
    # inertia and target_rotation row-major; the Euler vector of target_rotation as a
    # 3-tuple (what the law computes from an attitude/setpoint of that matrix, see below).
    inertia_rows: attitude.Rows = derived(init=False, repr=False)
    target_rows: attitude.Rows = derived(init=False, repr=False)
    target_vector: tuple[float, float, float] = derived(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "inertia_rows", attitude.rows(self.inertia))
        object.__setattr__(self, "target_rows", attitude.rows(self.target_rotation))
        object.__setattr__(self, "target_vector",
                           xyz(attitude.matrix_to_rotvec(self.target_rotation)))


@dataclass(frozen=True, eq=False)
class LoopConfig:
    """The whole closed loop; ``attitude`` is None when no attitude controller runs (Q1)."""

    plant: PlantConfig
    trajectory: TrajectoryConfig
    translational: TranslationalConfig
    attitude: AttitudeConfig | None


def _validated(node: str, params: Mapping[str, Any]) -> dict[str, Any]:
    try:
        return schema.validate_node(node, params)
    except ParameterError as exc:
        raise ConfigError(node, exc.name, exc.reason) from None


def plant_config_from_parameters(params: Mapping[str, Any]) -> PlantConfig:
    """The plant's config from its flat parameters. Raises ConfigError."""
    values = _validated(PLANT, params)
    step_ns = dt_ns(values["dt"])
    if step_ns < 1:
        raise ConfigError(PLANT, "dt", f"must be at least 1 ns (got {values['dt']:g} s)")
    try:
        body = RigidBodyParams(values["mass"], attitude.inertia_matrix(values["inertia"]))
    except ValueError as exc:
        raise ConfigError(PLANT, "inertia", str(exc)) from None
    state = make_state(values["initial_position"], values["initial_velocity"],
                       attitude.rotvec_to_quat(np.array(values["initial_rotvec"])),
                       values["initial_angular_velocity"])
    return PlantConfig(
        params=body, initial_state=state, dt=seconds(step_ns), dt_ns=step_ns,
        mode=values["mode"], rate=values["rate"], command_timeout=values["command_timeout"],
        expect_torque=values["expect_torque"], duration=values["duration"],
        wait_for_subscribers=values["wait_for_subscribers"], frame_id=values["frame_id"],
        max_force=values["max_force"], max_torque=values["max_torque"],
        invalid_command=values["invalid_command"],
        envelope=Envelope(values["envelope_position"], values["envelope_speed"],
                          values["envelope_angular_rate"]),
        diagnostics_period=values["diagnostics_period"])


@functools.lru_cache(maxsize=256)
def _cached_path(name: str, spec_json: str, dim: int) -> Path:
    # Keyed on the spec's JSON text (floats round-trip exactly), so a rebuilt config with
    # unchanged geometry reuses the path (and its compiled sympy expression).
    return path_from_spec(name, json.loads(spec_json), dim)


def segment_path_spec(values: Mapping[str, Any], segment: str, dim: int) -> dict[str, Any]:
    """The path part of a segment's validated parameters, as ``paths.path_from_spec`` wants
    it: planar: {'shape': ..., <keys>}; space: {'surface1': {...}, 'surface2': {...}}."""
    prefix = segment + "."
    own = {name[len(prefix):]: value for name, value in values.items()
           if name.startswith(prefix)}
    for key in ("switch", "duration", "tolerance"):
        own.pop(key, None)
    if dim == 2:
        return own
    spec: dict[str, Any] = {}
    for name, value in own.items():
        surface, key = name.split(".", 1)
        spec.setdefault(surface, {})[key] = value
    return spec


def trajectory_config_from_parameters(params: Mapping[str, Any]) -> TrajectoryConfig:
    """The trajectory manager's config. Raises ConfigError (also for a path that paths.py
    rejects, naming the segment)."""
    values = _validated(TRAJECTORY_MANAGER, params)
    dim = schema.law_dim(values["law"])
    segments = []
    for name in values["segments"]:
        spec = segment_path_spec(values, name, dim)
        try:
            path = _cached_path(name, json.dumps(spec, sort_keys=True), dim)
        except PathError as exc:
            raise ConfigError(TRAJECTORY_MANAGER, f"{name}.*", str(exc)) from None
        duration = values[f"{name}.duration"]
        segments.append(Segment(
            name=name, path=path, switch=values[f"{name}.switch"],
            duration=duration if duration > 0.0 else float("inf"),
            tolerance=values[f"{name}.tolerance"]))
    return TrajectoryConfig(
        law=values["law"],
        field=FieldGains(speed=values["speed"], k_e=values["k_e"], theta=values["theta"],
                         normalized=values["normalized"], max_speed=values["max_speed"]),
        task_space=TaskSpaceGains(speed=values["speed"], k_s=values["k_s"],
                                  k1_e1=values["k1_e1"], k2_e1=values["k2_e1"],
                                  k1_e2=values["k1_e2"], k2_e2=values["k2_e2"]),
        passivity=PassivityGains(speed=values["speed"], k_phi=tuple(values["k_phi"]),
                                 max_speed=values["max_speed"]),
        segments=tuple(segments), diagnostics_period=values["diagnostics_period"])


def translational_config_from_parameters(params: Mapping[str, Any]) -> TranslationalConfig:
    """The translational controller's config. Raises ConfigError."""
    values = _validated(TRANSLATIONAL_CONTROLLER, params)
    return TranslationalConfig(mass=values["mass"], k_q=values["k_q"],
                               diagnostics_period=values["diagnostics_period"])


def attitude_config_from_parameters(params: Mapping[str, Any]) -> AttitudeConfig:
    """The attitude controller's config. Raises ConfigError."""
    values = _validated(ATTITUDE_CONTROLLER, params)
    target = np.array(values["target_rotvec"], dtype=float)
    # The parameter's target takes the route an attitude/setpoint of it takes (Euler vector
    # -> quaternion, as `trajstab run` publishes it -> matrix), so the law computes the same
    # torque bit for bit whether the parameter or that setpoint is in force (Rodrigues'
    # matrix differs from the quaternion's in the last bit: a run was not reproducible when
    # the setpoint raced the first state).
    return AttitudeConfig(
        law=values["law"], inertia=attitude.inertia_matrix(values["inertia"]),
        q2=attitude.Q2AttitudeGains(k_r=values["k_r"], k_omega=values["k_omega"]),
        q3=attitude.Q3AttitudeGains(k_w=values["k_w"], k_omega=values["k_omega"]),
        target_rotvec=target,
        target_rotation=attitude.quat_to_matrix(attitude.rotvec_to_quat(target)),
        diagnostics_period=values["diagnostics_period"])


CONFIG_BUILDERS = {
    PLANT: plant_config_from_parameters,
    TRAJECTORY_MANAGER: trajectory_config_from_parameters,
    TRANSLATIONAL_CONTROLLER: translational_config_from_parameters,
    ATTITUDE_CONTROLLER: attitude_config_from_parameters,
}


def config_from_parameters(node: str, params: Mapping[str, Any]) -> Any:
    """Dispatch on the node name (one of schema.NODE_NAMES)."""
    if node not in CONFIG_BUILDERS:
        raise ConfigError(node, "-", f"unknown node; expected one of "
                          f"{', '.join(schema.NODE_NAMES)}")
    return CONFIG_BUILDERS[node](params)


def loop_config_from_parameters(params_by_node: Mapping[str, Mapping[str, Any]]) -> LoopConfig:
    """The closed loop from {node_name: flat parameters}. plant, trajectory_manager and
    translational_controller are required; attitude_controller is optional and must be
    present exactly when the plant's expect_torque is true."""
    unknown = sorted(set(params_by_node) - set(schema.NODE_NAMES))
    if unknown:
        raise ConfigError(unknown[0], "-", "unknown node; expected one of "
                          f"{', '.join(schema.NODE_NAMES)}")
    for node in (PLANT, TRAJECTORY_MANAGER, TRANSLATIONAL_CONTROLLER):
        if node not in params_by_node:
            raise ConfigError(node, "-", "no parameters for this node (the loop needs it)")
    plant = plant_config_from_parameters(params_by_node[PLANT])
    has_attitude = ATTITUDE_CONTROLLER in params_by_node
    if plant.expect_torque != has_attitude:
        problem = ("true but there is no attitude_controller" if plant.expect_torque else
                   "false but an attitude_controller is configured")
        raise ConfigError(PLANT, "expect_torque", problem)
    return LoopConfig(
        plant=plant,
        trajectory=trajectory_config_from_parameters(params_by_node[TRAJECTORY_MANAGER]),
        translational=translational_config_from_parameters(
            params_by_node[TRANSLATIONAL_CONTROLLER]),
        attitude=(attitude_config_from_parameters(params_by_node[ATTITUDE_CONTROLLER])
                  if has_attitude else None))
