"""Checks of what enters the loop: commands, measurements, and the state envelope.

Pure functions with explicit results, shared by the nodes and ``reference.run_discrete``:
- ``*_problem(...)`` returns None when the input is usable, else a one-line reason naming
  the field and the value (for /diagnostics and the log);
- ``check_envelope`` returns a ``Divergence`` naming the quantity and the parameter whose
  limit it left (the plant stops integrating then, the run ends non-zero);
- ``CommandGate`` applies the plant's policy for a rejected command ('hold' the last valid
  one, or 'zero') and counts rejections.

Every comparison is written so that NaN fails it (``not norm <= limit``): a non-finite value
is always rejected, never mistaken for a small one. Limits are Euclidean norms in SI units.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, cast

import numpy as np

from trajstab_ros.core import vec3
from trajstab_ros.core.plant import Measurement, RigidBodyState
from trajstab_ros.core.vec3 import Vec3, xyz

# Largest accepted | ‖q‖ - 1 | of an incoming orientation. The plant renormalises every step
# (‖q‖ = 1 to ~1e-16) and a float32 round trip stays within ~1e-7; a quaternion further off
# is not something we silently renormalise: it was produced by a bug or a foreign source.
QUATERNION_NORM_TOLERANCE = 1e-6

HOLD = "hold"
ZERO = "zero"
INVALID_COMMAND_POLICIES = (HOLD, ZERO)

FORCE = "force"
TORQUE = "torque"
# kind -> (unit, name of the plant parameter that limits it)
_COMMAND_LIMITS = {FORCE: ("N", "max_force"), TORQUE: ("N*m", "max_torque")}


def _norm(values: Sequence[float] | np.ndarray) -> float:
    # math.hypot: no overflow for large finite components (1e200 stays finite); NaN/inf
    # propagate (hypot(inf, nan) is inf: still rejected).
    return math.hypot(*(values.tolist() if isinstance(values, np.ndarray) else values))


_FLOAT64 = np.dtype(float)


def _finite_values(values: Sequence[float] | np.ndarray, size: int) -> list[float] | None:
    """The hot path of a vector check: the values of a (size,) float64 array when all are
    finite (one sum: it is finite only if every term is), else None = 'look closer'."""
    if isinstance(values, np.ndarray) and values.dtype is _FLOAT64 and values.shape == (size,):
        listed = values.tolist()
        if math.isfinite(sum(listed)):
            return listed
    return None


def _accepted_norm(values: Sequence[float] | np.ndarray, limit: float) -> bool:
    """The hot path of a command check: True if ``values`` is a (3,) float64 array or a
    tuple of three floats (what the codec decodes) whose norm is finite and ≤ ``limit`` (a
    finite norm means every value is finite). False means 'look closer' (the full check
    names the problem), never 'rejected'."""
    if type(values) is tuple:
        if not (len(values) == 3
                and type(values[0]) is type(values[1]) is type(values[2]) is float):
            return False
        norm = math.hypot(*values)
    elif (isinstance(values, np.ndarray) and values.dtype is _FLOAT64
          and values.shape == (3,)):
        norm = math.hypot(*values.tolist())
    else:
        return False
    return norm <= limit and norm != math.inf


def _as_vector(values: Sequence[float] | np.ndarray, what: str, size: int
               ) -> tuple[np.ndarray | None, str | None]:
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return None, f"{what} is not numeric: {values!r}"
    if array.shape != (size,):
        return None, f"{what} must have {size} values, got shape {array.shape}"
    # math.isfinite over the values: same test as np.isfinite, ~5x faster on 3-vectors
    # (this runs on every message field of every step).
    if not all(map(math.isfinite, array.tolist())):
        return None, f"{what} is not finite: {array.tolist()}"
    return array, None


def vector_problem(values: Sequence[float] | np.ndarray, what: str, size: int = 3
                   ) -> str | None:
    """None if ``values`` are ``size`` finite numbers, else why not (naming ``what``)."""
    if _finite_values(values, size) is not None:
        return None
    return _as_vector(values, what, size)[1]


# --- commands ------------------------------------------------------------------------------


def command_problem(kind: str, command: Sequence[float] | np.ndarray, limit: float
                    ) -> str | None:
    """None if the ``kind`` ('force', N, world | 'torque', N·m, body) command is 3 finite
    values with norm ≤ ``limit``; else the reason, naming the limit parameter."""
    if _accepted_norm(command, limit):
        return None
    unit, parameter = _COMMAND_LIMITS[kind]
    array, problem = _as_vector(command, kind, 3)
    if array is None:
        return problem
    norm = _norm(array)
    if not norm <= limit:
        return f"{kind} |{kind}| = {norm:.6g} {unit} exceeds {parameter} = {limit:g} {unit}"
    return None


def force_problem(force: Sequence[float] | np.ndarray, max_force: float) -> str | None:
    """``command_problem('force', ...)``: finite, ‖F‖ ≤ max_force (N)."""
    return command_problem(FORCE, force, max_force)


def torque_problem(torque: Sequence[float] | np.ndarray, max_torque: float) -> str | None:
    """``command_problem('torque', ...)``: finite, ‖M‖ ≤ max_torque (N·m)."""
    return command_problem(TORQUE, torque, max_torque)


class CommandDecision(NamedTuple):
    """What the plant integrates after being offered a command: ``applied`` (N or N·m, a
    float 3-tuple; an accepted tuple of floats stays that tuple) and ``problem`` (None if
    the offered command was accepted and is ``applied``)."""

    applied: Vec3
    problem: str | None = None

    @property
    def accepted(self) -> bool:
        return self.problem is None


def _check_policy(policy: str) -> None:
    if policy not in INVALID_COMMAND_POLICIES:
        raise ValueError(f"policy must be one of {', '.join(INVALID_COMMAND_POLICIES)}, "
                         f"got {policy!r}")


def decide_command(kind: str, command: Sequence[float] | np.ndarray, last_valid: Vec3,
                   limit: float, policy: str) -> CommandDecision:
    """The command to integrate: ``command`` if it passes ``command_problem`` (a tuple of
    floats as it is, anything else as a float tuple), otherwise ``last_valid`` (policy
    'hold') or zero (policy 'zero')."""
    _check_policy(policy)
    if _accepted_norm(command, limit):
        if isinstance(command, np.ndarray):
            return CommandDecision(xyz(command))
        return CommandDecision(cast(Vec3, command))  # a float 3-tuple, checked
    problem = command_problem(kind, command, limit)
    if problem is None:
        return CommandDecision(xyz(np.asarray(command, dtype=float)))
    return CommandDecision(last_valid if policy == HOLD else vec3.ZERO, problem)


class CommandGate:
    """One command input of the plant ('force' or 'torque'): its limit (N or N·m), the
    policy for a rejected command, the last valid command and a rejection counter.

    ``applied`` is what the plant integrates now (zero before the first command); a
    command timeout keeps ``applied`` as it is (the held command).
    """

    def __init__(self, kind: str, limit: float, policy: str = HOLD) -> None:
        if kind not in _COMMAND_LIMITS:
            raise ValueError(f"kind must be 'force' or 'torque', got {kind!r}")
        self.kind = kind
        self.limit = float(limit)
        self.policy = policy
        self.applied: Vec3 = vec3.ZERO
        self.last_valid: Vec3 = vec3.ZERO
        self.rejected = 0
        _check_policy(policy)

    def reconfigure(self, limit: float, policy: str) -> None:
        """New limit/policy from the next offer on (run-time parameter change)."""
        _check_policy(policy)
        self.limit, self.policy = float(limit), policy

    def offer(self, command: Sequence[float] | np.ndarray) -> CommandDecision:
        """Check ``command``; accepted -> it becomes ``applied`` and ``last_valid``;
        rejected -> ``applied`` per the policy, ``rejected`` counts it."""
        decision = decide_command(self.kind, command, self.last_valid, self.limit, self.policy)
        if decision.accepted:
            self.last_valid = decision.applied
        else:
            self.rejected += 1
        self.applied = decision.applied
        return decision


# --- measurements --------------------------------------------------------------------------


def quaternion_problem(quaternion: Sequence[float] | np.ndarray, what: str = "orientation",
                       tolerance: float = QUATERNION_NORM_TOLERANCE) -> str | None:
    """None if ``quaternion`` (x, y, z, w) is finite with | ‖q‖ - 1 | ≤ ``tolerance``."""
    listed = _finite_values(quaternion, 4)
    if listed is not None and abs(math.hypot(*listed) - 1.0) <= tolerance:
        return None
    array, problem = _as_vector(quaternion, what, 4)
    if array is None:
        return problem
    norm = _norm(array)
    if not abs(norm - 1.0) <= tolerance:
        return (f"{what} is not a unit quaternion: |q| = {norm:.9g} "
                f"(tolerance {tolerance:g})")
    return None


def measurement_problem(measurement: Measurement,
                        tolerance: float = QUATERNION_NORM_TOLERANCE) -> str | None:
    """None if a measured state is usable by the controllers: position (m), linear velocity
    (m/s) and angular velocity (rad/s) finite, quaternion finite and unit within
    ``tolerance``. The reason names the first bad field (of whatever the fields hold:
    arrays, a wrong size)."""
    position, quaternion, linear, angular = _fields(measurement)
    return (vector_problem(position, "position")
            or quaternion_problem(quaternion, "quaternion", tolerance)
            or vector_problem(linear, "linear_velocity")
            or vector_problem(angular, "angular_velocity"))


def _fields(values: RigidBodyState | Measurement) -> tuple[Any, Any, Any, Any]:
    """The four fields as they are. The checks judge a state or measurement built from
    anything; read through their declared float-tuple types, the compiled build would
    raise TypeError on an array or a wrong size instead."""
    return cast("tuple[Any, Any, Any, Any]", values)


# --- envelope ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Envelope:
    """The region the plant's state must stay in: ‖position‖ ≤ ``position`` (m, from the
    world origin), ‖velocity‖ ≤ ``speed`` (m/s), ‖ω‖ ≤ ``angular_rate`` (rad/s; the norm is
    the same in body and world)."""

    position: float
    speed: float
    angular_rate: float

    def __post_init__(self) -> None:
        for name in ("position", "speed", "angular_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"envelope {name} must be finite and > 0, got {value}")


@dataclass(frozen=True)
class Divergence:
    """The state left the envelope: ``quantity`` ('position' | 'speed' | 'angular_rate' |
    'quaternion'), its norm ``value`` (may be inf or NaN), the ``limit`` and ``unit``, and
    the plant ``parameter`` that sets the limit ('' for a non-finite quaternion)."""

    quantity: str
    value: float
    limit: float
    unit: str
    parameter: str

    @property
    def message(self) -> str:
        if not math.isfinite(self.value):
            return f"{self.quantity} is not finite ({self.value})"
        return (f"{self.quantity} {self.value:.6g} {self.unit} beyond {self.parameter} = "
                f"{self.limit:g} {self.unit}")

    def __str__(self) -> str:
        return self.message


def divergence_message(t: float, divergence: Divergence) -> str:
    """How a run that left the envelope at t (s) is reported, the same by the reference
    loop (``LoopDiverged``) and the plant node."""
    return (f"closed loop diverged at t = {t:.6g} s: {divergence}; a faster rate (smaller dt) "
            "or a speed limit may help")


def _all_finite(values: list[float]) -> bool:
    # a sum is finite only if every term is; the exact test only when it is not
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def check_envelope(state: RigidBodyState | Measurement, envelope: Envelope
                   ) -> Divergence | None:
    """None while ``state`` (the plant's state or a measurement) is inside ``envelope``;
    else the first quantity outside (position, speed, angular rate, then a non-finite
    quaternion)."""
    if isinstance(state, RigidBodyState):
        position_values, velocity, quaternion, angular_velocity = _fields(state)
    else:
        position_values, quaternion, velocity, angular_velocity = _fields(state)
    # Three norms and comparisons on the hot path; a Divergence only when one fails.
    position = _norm(position_values)
    if not position <= envelope.position:
        return Divergence("position", position, envelope.position, "m", "envelope_position")
    speed = _norm(velocity)
    if not speed <= envelope.speed:
        return Divergence("speed", speed, envelope.speed, "m/s", "envelope_speed")
    rate = _norm(angular_velocity)
    if not rate <= envelope.angular_rate:
        return Divergence("angular_rate", rate, envelope.angular_rate, "rad/s",
                          "envelope_angular_rate")
    if not _all_finite(quaternion.tolist() if isinstance(quaternion, np.ndarray)
                       else [float(v) for v in quaternion]):
        return Divergence("quaternion", math.nan, 1.0, "", "")
    return None


def first_outside_envelope(position: np.ndarray, velocity: np.ndarray,
                           angular_velocity: np.ndarray, envelope: Envelope
                           ) -> tuple[int, Divergence] | None:
    """The first sample (index, Divergence) of a recorded run outside ``envelope``, or None.
    Arrays (N, 3): position (m), linear velocity (m/s), angular velocity (rad/s; body or
    world); the same quantities and limits as ``check_envelope``, vectorised."""
    checks = (("position", position, envelope.position, "m", "envelope_position"),
              ("speed", velocity, envelope.speed, "m/s", "envelope_speed"),
              ("angular_rate", angular_velocity, envelope.angular_rate, "rad/s",
               "envelope_angular_rate"))
    norms = [np.linalg.norm(np.asarray(values, dtype=float).reshape(-1, 3), axis=1)
             for _, values, _, _, _ in checks]
    outside = np.zeros(len(norms[0]), dtype=bool)
    for norm, (_, _, limit, _, _) in zip(norms, checks, strict=True):
        outside |= ~(norm <= limit)
    if not outside.any():
        return None
    k = int(np.argmax(outside))
    for norm, (quantity, _, limit, unit, parameter) in zip(norms, checks, strict=True):
        if not norm[k] <= limit:
            return k, Divergence(quantity, float(norm[k]), limit, unit, parameter)
    raise AssertionError("unreachable")
