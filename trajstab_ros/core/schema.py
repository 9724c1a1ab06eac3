"""Parameter schema of the four nodes: names, types, defaults, units, ranges, and validation.

One ``ParamSpec`` per ROS parameter. Nodes build their ``ParameterDescriptor`` from it (range
-> FloatingPointRange/IntegerRange, ``read_only``) and run ``validate`` on every change, so a
bad value is rejected with the same reason string everywhere (file load, ``ros2 param set``,
tests). Ranges are inclusive ``[low, high]``; ``None`` means unbounded on that side. Array
ranges apply to every element (ROS descriptors cannot express that, ``validate`` does).
Constraints a range cannot express (mass > 0, inertia positive definite) are in ``check``.

Names are flat and dotted, as ROS flattens nested yaml: ``phi1.shape``,
``curve.surface1.radius``. The trajectory manager's segment parameters are dynamic: the
names depend on the segment names and shapes (see ``segment_specs``).

A spec with ``default=None`` is required: it has no default and must come from the
parameter file.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajstab_ros.core.attitude import inertia_matrix
from trajstab_ros.core.paths import PLANAR_SHAPES, SURFACE_SHAPES, expression_problem
from trajstab_ros.core.validation import INVALID_COMMAND_POLICIES

TYPES = ("double", "integer", "bool", "string", "double_array", "string_array")

PLANT = "plant"
TRAJECTORY_MANAGER = "trajectory_manager"
TRANSLATIONAL_CONTROLLER = "translational_controller"
ATTITUDE_CONTROLLER = "attitude_controller"
NODE_NAMES = (PLANT, TRAJECTORY_MANAGER, TRANSLATIONAL_CONTROLLER, ATTITUDE_CONTROLLER)

# Parameters every rclpy node may carry that are not ours; accepted and ignored.
ROS_BUILTIN_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})
ROS_BUILTIN_PREFIXES = ("qos_overrides.",)

LAWS = ("field", "task_space", "passivity")
SWITCHES = ("time", "event")


class ParameterError(ValueError):
    """A parameter value that cannot be used. ``name`` is the parameter, ``reason`` why."""

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"parameter '{name}': {reason}")
        self.name = name
        self.reason = reason


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: name (dotted), type (one of TYPES), default (None = required),
    description (what, frame, unit), unit, inclusive range low/high (per element for arrays),
    allowed string choices, allowed array lengths (empty = any), ``check`` for what a range
    cannot express (returns a reason or None), ``read_only`` (no change at run time)."""

    name: str
    type: str
    default: Any
    description: str
    unit: str = ""
    low: float | int | None = None
    high: float | int | None = None
    choices: tuple[str, ...] = ()
    lengths: tuple[int, ...] = ()
    check: Callable[[Any], str | None] | None = field(default=None, compare=False)
    read_only: bool = False

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f"ParamSpec '{self.name}': unknown type '{self.type}'")

    @property
    def required(self) -> bool:
        return self.default is None


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_))


def _is_integer(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _range_reason(spec: ParamSpec, x: float) -> str | None:
    if spec.low is not None and x < spec.low:
        return f"must be >= {spec.low:g} (got {x:g})"
    if spec.high is not None and x > spec.high:
        return f"must be <= {spec.high:g} (got {x:g})"
    return None


def _check_double(spec: ParamSpec, value: Any, what: str = "") -> float:
    if not _is_number(value):
        raise ParameterError(spec.name, f"{what}expected a number, got {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(spec.name, f"{what}must be finite (got {x})")
    reason = _range_reason(spec, x)
    if reason:
        raise ParameterError(spec.name, what + reason)
    return x


def _check_string(spec: ParamSpec, value: Any, what: str = "") -> str:
    if not isinstance(value, str):
        raise ParameterError(spec.name, f"{what}expected a string, got {type(value).__name__}")
    if spec.choices and value not in spec.choices:
        raise ParameterError(
            spec.name, f"{what}'{value}' is not one of {', '.join(spec.choices)}")
    return value


def _as_sequence(spec: ParamSpec, value: Any) -> list[Any]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ParameterError(spec.name, f"expected an array, got {type(value).__name__}")
    if spec.lengths and len(value) not in spec.lengths:
        allowed = " or ".join(str(n) for n in spec.lengths)
        raise ParameterError(spec.name, f"expected {allowed} values, got {len(value)}")
    return list(value)


def validate(spec: ParamSpec, value: Any) -> Any:
    """The value in canonical form (float, int, bool, str, tuple) or raise ParameterError.

    Integers are accepted for doubles (yaml ``2`` for ``2.0``); bools are never numbers.
    """
    if value is None:
        raise ParameterError(spec.name, "is required (no default) but was not given")
    if spec.type == "double":
        result: Any = _check_double(spec, value)
    elif spec.type == "integer":
        if not _is_integer(value):
            raise ParameterError(spec.name, f"expected an integer, got {type(value).__name__}")
        result = int(value)
        reason = _range_reason(spec, result)
        if reason:
            raise ParameterError(spec.name, reason)
    elif spec.type == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise ParameterError(spec.name, f"expected true or false, got {value!r}")
        result = bool(value)
    elif spec.type == "string":
        result = _check_string(spec, value)
    elif spec.type == "double_array":
        items = _as_sequence(spec, value)
        result = tuple(_check_double(spec, x, f"element {i}: ") for i, x in enumerate(items))
    else:  # string_array
        items = _as_sequence(spec, value)
        result = tuple(_check_string(spec, x, f"element {i}: ") for i, x in enumerate(items))
    if spec.check is not None:
        reason = spec.check(result)
        if reason:
            raise ParameterError(spec.name, reason)
    return result


# --- checks a range cannot express ---------------------------------------------------------


def _positive(x: float) -> str | None:
    return None if x > 0.0 else f"must be > 0 (got {x:g})"


def _non_empty(text: str) -> str | None:
    return None if text.strip() else "must not be empty"


def _all_positive(values: tuple[float, ...]) -> str | None:
    return None if all(v > 0.0 for v in values) else "every element must be > 0"


def _inertia_check(values: tuple[float, ...]) -> str | None:
    matrix = inertia_matrix(values)
    if not np.allclose(matrix, matrix.T, rtol=0.0, atol=1e-12 * np.abs(matrix).max(initial=1)):
        return "inertia must be symmetric"
    if np.linalg.eigvalsh(matrix).min() <= 0.0:
        return "inertia must be positive definite"
    return None


def _non_zero_vector(values: tuple[float, ...]) -> str | None:
    return None if any(v != 0.0 for v in values) else "must not be the zero vector"


def _expression_check(dim: int) -> Callable[[str], str | None]:
    """The field's own load-time checks (syntax, symbols, smoothness, finite at a probe), so
    a malformed φ is rejected as this parameter, at start and at run time alike."""
    def check(text: str) -> str | None:
        return _non_empty(text) or expression_problem(text, dim)
    return check


# Every node has it (the same spec): its DiagnosticsReporter's throttle.
DIAGNOSTICS_PERIOD = ParamSpec(
    "diagnostics_period", "double", 1.0,
    "a fault that persists is re-published on /diagnostics at most once per period "
    "(s, wall clock); a new fault, or a change of its level, is published and logged at "
    "once", "s",
    low=0.0, high=3600.0, check=_positive)


# The trajectory manager and the controllers (the same spec): when a (re)started node may
# publish its first answer (nodes/lockstep.OutputGate), so a recorder in another process
# misses none of its messages.
OUTPUT_SUBSCRIBERS = ParamSpec(
    "wait_for_subscribers", "integer", 0,
    "hold the first answer until every subscription the graph shows on the node's command "
    "or setpoint topics is matched, and at least this many are (e.g. 2: the plant or the "
    "translational controller, and a recorder in another process; trajectory/error, which "
    "no node reads, needs one less)", low=0, high=1000, read_only=True)
# What the held inputs get once the gate opens: in lockstep the newest (the plant awaits one
# stamp; an answer to a state it moved past would be recorded but never applied); replaying
# recorded states, every one (launch/replay.launch.py sets it).
ANSWER_EVERY_HELD = ParamSpec(
    "answer_every_held_state", "bool", False,
    "while the first answer is held (wait_for_subscribers), keep every state received and "
    "answer each, in order, once the outputs are matched (replay of recorded states); false: "
    "only the newest (lockstep, where the plant awaits one state at a time)",
    read_only=True)


# --- the static parameters of each node ----------------------------------------------------

_INERTIA = dict(
    type="double_array", unit="kg*m^2", lengths=(3, 9), check=_inertia_check,
)

PLANT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("mass", "double", 2.3, "rigid-body mass (kg)", "kg", low=0.0, check=_positive),
    ParamSpec("inertia", default=(1.7, 1.7, 1.7), description=(
        "inertia in the body frame (kg*m^2): 3 values = diagonal, 9 = row-major 3x3"),
        **_INERTIA),
    ParamSpec("initial_position", "double_array", (0.0, 0.0, 0.0),
              "initial position, world frame (m)", "m", lengths=(3,)),
    ParamSpec("initial_velocity", "double_array", (0.0, 0.0, 0.0),
              "initial linear velocity, world frame (m/s)", "m/s", lengths=(3,)),
    ParamSpec("initial_rotvec", "double_array", (0.0, 0.0, 0.0),
              "initial attitude as Euler (rotation) vector, body->world (rad)", "rad",
              lengths=(3,)),
    ParamSpec("initial_angular_velocity", "double_array", (0.0, 0.0, 0.0),
              "initial angular velocity, body frame (rad/s)", "rad/s", lengths=(3,)),
    ParamSpec("dt", "double", 0.001, "integration step = control period, simulated (s)", "s",
              low=0.0, high=1.0, check=_positive, read_only=True),
    ParamSpec("mode", "string", "lockstep",
              "lockstep: step when every command for the current stamp arrived; "
              "realtime: step on a wall timer at 'rate'", choices=("lockstep", "realtime"),
              read_only=True),
    ParamSpec("rate", "double", 1000.0, "wall-clock step rate in realtime mode (Hz)", "Hz",
              low=0.0, high=100000.0, check=_positive, read_only=True),
    ParamSpec("command_timeout", "double", 1.0,
              "lockstep: wall time to wait for the commands of a stamp before stepping with "
              "the last ones held; realtime: a command whose stamp lags the state by more "
              "than this is reported stale (s, wall clock)", "s", low=0.0, check=_positive),
    ParamSpec("expect_torque", "bool", True,
              "wait for control/torque in lockstep (false when no attitude controller runs)",
              read_only=True),
    ParamSpec("duration", "double", 0.0, "simulated time to run (s); 0 = forever", "s",
              low=0.0),
    ParamSpec("wait_for_subscribers", "integer", 1,
              "lockstep: publish the first state only when plant/pose and plant/twist each "
              "have at least this many subscriptions", low=0, high=1000, read_only=True),
    ParamSpec("frame_id", "string", "world", "frame of pose and twist", check=_non_empty,
              read_only=True),
    ParamSpec("publish_odometry", "bool", False,
              "also publish the state as nav_msgs/Odometry on plant/odometry (pose in "
              "frame_id, twist in the body frame base_link), for odometry displays; off: no "
              "publisher, no cost", read_only=True),
    # Command limits and the envelope: sanity bounds, not actuator models. The defaults are
    # >= 30x above the peaks of every preset's full run (measured at 1 kHz: force 2.9e4 N
    # in q1_fast, torque 39 N*m, |p| 64 m in q1_fast, speed 21 m/s in q2, rate 1.5 rad/s
    # in q2), so they trip only on a fault or a diverging loop.
    ParamSpec("max_force", "double", 1.0e6,
              "largest accepted |control/force| (N); a larger or non-finite force is rejected "
              "(see invalid_command) and reported", "N", low=0.0, check=_positive),
    ParamSpec("max_torque", "double", 1.0e4,
              "largest accepted |control/torque| (N*m); a larger or non-finite torque is "
              "rejected (see invalid_command) and reported", "N*m", low=0.0, check=_positive),
    ParamSpec("invalid_command", "string", "hold",
              "what a rejected command is replaced by: hold (the last valid one) or zero",
              choices=INVALID_COMMAND_POLICIES),
    ParamSpec("envelope_position", "double", 1.0e3,
              "divergence when |position| from the world origin exceeds this (m): the plant "
              "stops integrating and the run ends with an error", "m", low=0.0,
              check=_positive),
    ParamSpec("envelope_speed", "double", 1.0e3,
              "divergence when |linear velocity| exceeds this (m/s)", "m/s", low=0.0,
              check=_positive),
    ParamSpec("envelope_angular_rate", "double", 1.0e2,
              "divergence when |angular velocity| exceeds this (rad/s)", "rad/s", low=0.0,
              check=_positive),
    DIAGNOSTICS_PERIOD,
)

TRAJECTORY_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("law", "string", "field",
              "guidance law: field (seed Q1, planar), task_space (Q2), passivity (Q3)",
              choices=LAWS, read_only=True),
    ParamSpec("speed", "double", 2.0, "desired speed along the path s_dot_des (m/s)", "m/s",
              low=-1000.0, high=1000.0),
    ParamSpec("theta", "double", math.pi / 4,
              "field law: angle theta of R(theta) applied to u_s (rad)", "rad",
              low=-2 * math.pi, high=2 * math.pi),
    ParamSpec("k_e", "double", 10.0, "field law: path-error gain k_e (1/(s*m^2) for circles)",
              low=0.0),
    ParamSpec("normalized", "bool", False,
              "field law: distance-normalised u_e = -k_e (phi/|grad|) grad/|grad| "
              "(beyond the seed)"),
    ParamSpec("max_speed", "double", 0.0,
              "field/passivity: saturate the velocity setpoint (m/s); 0 = off", "m/s", low=0.0),
    ParamSpec("k_s", "double", 50.0, "task-space law: speed gain K_s (1/s)", "1/s", low=0.0),
    ParamSpec("k1_e1", "double", 1.0, "task-space law: K_1e1, gain on d(e1)/dt (1/s)", "1/s",
              low=0.0),
    ParamSpec("k2_e1", "double", 10.0, "task-space law: K_2e1, gain on e1 (1/s^2)", "1/s^2",
              low=0.0),
    ParamSpec("k1_e2", "double", 1.0, "task-space law: K_1e2, gain on d(e2)/dt (1/s)", "1/s",
              low=0.0),
    ParamSpec("k2_e2", "double", 10.0, "task-space law: K_2e2, gain on e2 (1/s^2)", "1/s^2",
              low=0.0),
    ParamSpec("k_phi", "double_array", (1.0, 1.0, 1.0),
              "passivity law: diagonal of K_phi, world axes", low=0.0, lengths=(3,)),
    ParamSpec("segments", "string_array", None,
              "names of the path segments, in the order they are followed; each is defined "
              "by parameters '<name>.*'", check=lambda names: None if names else
              "needs at least one segment"),
    DIAGNOSTICS_PERIOD,
    OUTPUT_SUBSCRIBERS,
    ANSWER_EVERY_HELD,
)

TRANSLATIONAL_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("mass", "double", 2.3, "mass the force is computed for (kg)", "kg", low=0.0,
              check=_positive),
    ParamSpec("k_q", "double", 7.0,
              "velocity-error gain k_q in F = m(a_ff - k_q (v - v_d)) (1/s); "
              "Q1: 7, Q2: 0, Q3: K_v/m", "1/s", low=0.0),
    DIAGNOSTICS_PERIOD,
    OUTPUT_SUBSCRIBERS,
    ANSWER_EVERY_HELD,
)

ATTITUDE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("law", "string", "q2", "attitude law: q2 (seed Q2) or q3 (passivity, seed Q3)",
              choices=("q2", "q3")),
    ParamSpec("inertia", default=(1.7, 1.7, 1.7), description=(
        "inertia the torque is computed for, body frame (kg*m^2): 3 = diagonal, "
        "9 = row-major"), **_INERTIA),
    ParamSpec("k_r", "double", 50.0, "q2: attitude-error gain k_r (N*m)", "N*m", low=0.0),
    ParamSpec("k_omega", "double", 20.0,
              "angular-velocity gain: K_w of q2 (20), K_omega of q3 (10) (N*m*s)", "N*m*s",
              low=0.0),
    ParamSpec("k_w", "double", 3.0, "q3: gain k_w of omega_d (1/s)", "1/s", low=0.0),
    ParamSpec("target_rotvec", "double_array", tuple([1.0 / math.sqrt(3.0)] * 3),
              "default desired attitude as Euler vector, body->world (rad); "
              "attitude/setpoint overrides it", "rad", lengths=(3,)),
    DIAGNOSTICS_PERIOD,
    OUTPUT_SUBSCRIBERS,
    ANSWER_EVERY_HELD,
)

NODE_SPECS: dict[str, tuple[ParamSpec, ...]] = {
    PLANT: PLANT_SPECS,
    TRAJECTORY_MANAGER: TRAJECTORY_SPECS,
    TRANSLATIONAL_CONTROLLER: TRANSLATIONAL_SPECS,
    ATTITUDE_CONTROLLER: ATTITUDE_SPECS,
}


def node_specs(node: str) -> dict[str, ParamSpec]:
    """The static parameters of a node by name (segment parameters: ``segment_specs``)."""
    try:
        return {spec.name: spec for spec in NODE_SPECS[node]}
    except KeyError:
        raise ParameterError(node, f"unknown node; expected one of {', '.join(NODE_NAMES)}") \
            from None


# --- the trajectory manager's segment parameters -------------------------------------------


def law_dim(law: str) -> int:
    """Path dimension a law works on: 2 (planar curve) or 3 (space curve)."""
    return 2 if law == "field" else 3


def shape_parameter_names(segment: str, dim: int) -> tuple[str, ...]:
    """The parameters that choose a segment's shape(s); read these first, then declare
    ``segment_specs`` with their values."""
    if dim == 2:
        return (f"{segment}.shape",)
    return (f"{segment}.surface1.shape", f"{segment}.surface2.shape")


def _shape_key_specs(prefix: str, shape: str, dim: int) -> list[ParamSpec]:
    """Keys of one field of the given shape, names prefixed (e.g. 'curve.surface1.')."""
    where = prefix.rstrip(".")
    if shape in ("circle", "cylinder"):
        axis = " (axis parallel to z)" if shape == "cylinder" else ""
        return [
            ParamSpec(prefix + "center", "double_array", None,
                      f"{where}: centre [x, y]{axis}, world frame (m)", "m", lengths=(2,)),
            ParamSpec(prefix + "radius", "double", None, f"{where}: radius (m)", "m", low=0.0,
                      check=_positive),
        ]
    if shape == "line":
        return [
            ParamSpec(prefix + "angle", "double", None,
                      f"{where}: direction angle a of phi = -sin(a) x + cos(a) y + c (rad)",
                      "rad", low=-2 * math.pi, high=2 * math.pi),
            ParamSpec(prefix + "offset", "double", None,
                      f"{where}: offset c of phi = -sin(a) x + cos(a) y + c (m)", "m"),
        ]
    if shape == "ellipse":
        return [
            ParamSpec(prefix + "center", "double_array", None,
                      f"{where}: centre [x, y], world frame (m)", "m", lengths=(2,)),
            ParamSpec(prefix + "semi_axes", "double_array", None,
                      f"{where}: semi-axes [a, b] (m)", "m", low=0.0, lengths=(2,),
                      check=_all_positive),
            ParamSpec(prefix + "rotation", "double", 0.0,
                      f"{where}: rotation of the a axis from world x (rad)", "rad",
                      low=-2 * math.pi, high=2 * math.pi),
        ]
    if shape == "plane":
        return [
            ParamSpec(prefix + "normal", "double_array", None,
                      f"{where}: normal [a, b, c] of phi = a x + b y + c z + d "
                      "(not normalised)", lengths=(3,), check=_non_zero_vector),
            ParamSpec(prefix + "offset", "double", None,
                      f"{where}: offset d of phi = a x + b y + c z + d (m)", "m"),
        ]
    if shape == "sphere":
        return [
            ParamSpec(prefix + "center", "double_array", None,
                      f"{where}: centre [x, y, z], world frame (m)", "m", lengths=(3,)),
            ParamSpec(prefix + "radius", "double", None, f"{where}: radius (m)", "m", low=0.0,
                      check=_positive),
        ]
    if shape == "expression":
        symbols = "x, y" if dim == 2 else "x, y, z"
        return [ParamSpec(prefix + "expression", "string", None,
                          f"{where}: phi as a formula in {symbols} (m), e.g. "
                          "'(x-10)**2 + (y-10)**2 - 36'", check=_expression_check(dim))]
    raise AssertionError(f"no keys for shape '{shape}'")  # shapes are validated before


def segment_specs(segment: str, dim: int, shapes: Sequence[str]) -> list[ParamSpec]:
    """Every parameter of one segment, given its shape (dim 2: one shape) or its two surface
    shapes (dim 3). Raises ParameterError for a shape that does not exist in that dim."""
    specs = [
        ParamSpec(f"{segment}.switch", "string", "time",
                  f"segment '{segment}': leave by simulated time or when within 'tolerance' "
                  "of the next segment's path (event)", choices=SWITCHES),
        ParamSpec(f"{segment}.duration", "double", 0.0,
                  f"segment '{segment}': time on this segment when switch = time (s); "
                  "0 = stay forever (the last segment is never left)", "s", low=0.0),
        ParamSpec(f"{segment}.tolerance", "double", 0.05,
                  f"segment '{segment}': distance |phi|/|grad phi| to the next path that "
                  "triggers an event switch (m)", "m", low=0.0),
    ]
    names = shape_parameter_names(segment, dim)
    allowed = PLANAR_SHAPES if dim == 2 else SURFACE_SHAPES
    if len(shapes) != len(names):
        raise ParameterError(names[0], f"expected {len(names)} shape(s), got {len(shapes)}")
    for name, shape in zip(names, shapes, strict=True):
        shape_spec = ParamSpec(name, "string", None,
                               f"segment '{segment}': shape of the "
                               f"{'curve' if dim == 2 else 'surface'}", choices=allowed,
                               read_only=True)
        validate(shape_spec, shape)
        specs.append(shape_spec)
        specs.extend(_shape_key_specs(name[: -len("shape")], shape, dim))
    return specs


def is_ros_builtin(name: str) -> bool:
    """Parameters of rclpy itself (use_sim_time, qos_overrides.*), not ours."""
    return name in ROS_BUILTIN_PARAMETERS or name.startswith(ROS_BUILTIN_PREFIXES)


def defined_segments(parameter_names: Iterable[str]) -> list[str]:
    """Segment names that have parameters ('<name>.<key>'), in first-seen order."""
    seen: dict[str, None] = {}
    for name in parameter_names:
        if "." in name and not is_ros_builtin(name):
            seen.setdefault(name.split(".", 1)[0], None)
    return list(seen)


def check_segments(segments: Sequence[str], defined: Iterable[str]) -> None:
    """Raise ParameterError('segments', "unknown segment 'x'") unless every name is defined."""
    defined = set(defined)
    for name in segments:
        if name not in defined:
            raise ParameterError("segments", f"unknown segment '{name}'")
    duplicates = sorted({name for name in segments if list(segments).count(name) > 1})
    if duplicates:
        raise ParameterError("segments", f"segment '{duplicates[0]}' listed twice")


def validate_node(node: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """All parameters of a node, validated and completed with defaults.

    ``values`` are the flat (dotted) parameters as given (file, overrides). Unknown
    parameters are errors (they are typos), ROS built-ins are ignored. For the trajectory
    manager every defined segment is validated, also those not in ``segments`` (so the list
    can be changed at run time), and ``segments`` must name defined segments only.
    Raises ParameterError naming the first bad parameter.
    """
    static = node_specs(node)
    given = {name: value for name, value in values.items() if not is_ros_builtin(name)}
    result: dict[str, Any] = {}
    for name, spec in static.items():
        result[name] = validate(spec, given.get(name, spec.default))
    rest = {name: value for name, value in given.items() if name not in static}
    if node == TRAJECTORY_MANAGER:
        dim = law_dim(result["law"])
        segments = defined_segments(rest)
        for segment in segments:
            shape_names = shape_parameter_names(segment, dim)
            for name in shape_names:
                if name not in rest:
                    raise ParameterError(name, "is required (no default) but was not given")
            specs = segment_specs(segment, dim, [rest[name] for name in shape_names])
            for spec in specs:
                result[spec.name] = validate(spec, rest.pop(spec.name, spec.default))
        check_segments(result["segments"], segments)
    for name in rest:
        raise ParameterError(name, f"unknown parameter of node '{node}'")
    return result
