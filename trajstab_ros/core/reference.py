"""The closed loop without middleware.

(a) ``run_continuous``: the continuous-time closed loop (scipy solve_ivp, tight tolerances).
(b) ``run_discrete``: the same laws sampled every dt with zero-order hold: exactly the
    sequence of computations the ROS graph performs in lockstep (same functions, same order).

Per step k of ``run_discrete`` (t_k = seconds(k·dt_ns)):
    check_envelope(state, envelope)         # plant: outside -> LoopDiverged, no more steps
    m = measure(state)                      # what plant/pose + plant/twist carry
    index, sp = logic.setpoint(t_k, m)      # trajectory_manager
    F = translational_command(cfg, sp.velocity, sp.acceleration, m)   # translational
    M = attitude_command(cfg, m).torque     # attitude_controller (zero torque without one)
    F', M' = force_gate.offer(F), torque_gate.offer(M)   # plant: limits, hold/zero policy
    state = step(state, body, F', M', dt)   # plant
The last four lines are ``loop_step`` (``path_step`` on one path without gates is the map
that ``core.stability`` linearises). Messages carry float64, so a node sees exactly these
numbers; the lockstep ROS run must reproduce this loop to rounding. The envelope and the
command gates are the plant node's (``core.validation``, limits from the plant's
parameters), so both agree on divergence and on which commands are rejected.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from trajstab_ros.core.config import LoopConfig
from trajstab_ros.core.controllers import (
    TrajectoryLogic,
    attitude_command,
    law_setpoint,
    translational_command,
)
from trajstab_ros.core.errors import LoopDiverged
from trajstab_ros.core.guidance import MotionSetpoint
from trajstab_ros.core.paths import Path
from trajstab_ros.core.plant import (
    Measurement,
    RigidBodyState,
    angular_acceleration,
    measure,
    quaternion_rate,
    rotate,
    seconds,
    stamp_ns,
    step,
)
from trajstab_ros.core.schedule import Segment, path_distance
from trajstab_ros.core.validation import FORCE, TORQUE, CommandGate, check_envelope
from trajstab_ros.core.vec3 import ZERO, Vec3, xyz, xyzw


@dataclass
class Run:
    """One closed-loop run, one row per sample (N samples; all world frame unless noted).

    t (s); position (m), velocity (m/s), quaternion (x, y, z, w body→world), angular_velocity
    (rad/s, world); segment (index of the active segment); phi1, phi2 (path errors; phi2 = 0
    on planar paths), speed_error (ṡ_des − ṡ, m/s); velocity_setpoint (m/s),
    accel_setpoint (m/s²), force (N, world), torque (N·m, body) computed for that sample;
    attitude_error (rad, geodesic angle to the target; NaN without an attitude controller);
    singular (the state was at or near a singular point of a law: bounded command);
    command_rejected (the plant rejected that sample's force or torque and integrated the
    replacement of its ``invalid_command`` policy; always False in run_continuous).
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    angular_velocity: np.ndarray
    segment: np.ndarray
    phi1: np.ndarray
    phi2: np.ndarray
    speed_error: np.ndarray
    velocity_setpoint: np.ndarray
    accel_setpoint: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    attitude_error: np.ndarray
    singular: np.ndarray
    command_rejected: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def slice(self, selection: slice | np.ndarray) -> Run:
        """The samples selected (a slice or a boolean/index array)."""
        return Run(**{f.name: getattr(self, f.name)[selection] for f in fields(self)})


class _Samples:
    """A Run being recorded, sample after sample: the values go to flat Python lists (a
    list append costs a tenth of writing a row into an array) and become the Run's arrays
    once, in ``run()``."""

    # per sample: position 3, velocity 3, quaternion 4, angular velocity 3, velocity and
    # accel setpoints 3 + 3, force 3, torque 3 (floats); phi1, phi2, speed error, attitude
    # error (floats); segment (int); singular, rejected (bools)
    _VECTORS = 25

    def __init__(self) -> None:
        self.t: list[float] = []
        self.vectors: list[float] = []
        self.scalars: list[float] = []
        self.segment: list[int] = []
        self.flags: list[bool] = []

    def add(self, t: float, m: Measurement, index: int, sp: MotionSetpoint,
            force: Vec3, torque: Vec3, angle_error: float, rejected: bool = False) -> None:
        """Sample len(self) (t in s): the measured state, the setpoint, the commands
        computed for it (N world, N·m body), the attitude error (rad) and whether the
        plant rejected a command."""
        self.t.append(t)
        vectors = self.vectors
        vectors += m.position
        vectors += m.linear_velocity
        vectors += m.quaternion
        vectors += m.angular_velocity
        vectors += sp.velocity
        vectors += sp.acceleration
        vectors += force
        vectors += torque
        self.scalars += (sp.phi1, sp.phi2, sp.speed_error, angle_error)
        self.segment.append(index)
        self.flags += (sp.singular, rejected)

    def __len__(self) -> int:
        return len(self.t)

    def run(self) -> Run:
        """The samples so far as a Run."""
        n = len(self.t)
        v = np.array(self.vectors, dtype=float).reshape(n, self._VECTORS)
        s = np.array(self.scalars, dtype=float).reshape(n, 4)
        flags = np.array(self.flags, dtype=bool).reshape(n, 2)
        return Run(t=np.array(self.t, dtype=float), position=v[:, 0:3].copy(),
                   velocity=v[:, 3:6].copy(), quaternion=v[:, 6:10].copy(),
                   angular_velocity=v[:, 10:13].copy(),
                   segment=np.array(self.segment, dtype=int), phi1=s[:, 0].copy(),
                   phi2=s[:, 1].copy(), speed_error=s[:, 2].copy(),
                   velocity_setpoint=v[:, 13:16].copy(), accel_setpoint=v[:, 16:19].copy(),
                   force=v[:, 19:22].copy(), torque=v[:, 22:25].copy(),
                   attitude_error=s[:, 3].copy(), singular=flags[:, 0].copy(),
                   command_rejected=flags[:, 1].copy())


def _duration(loop: LoopConfig, duration: float | None) -> float:
    duration = loop.plant.duration if duration is None else float(duration)
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError("a reference run needs a finite duration > 0 s (the plant's "
                         "duration is 0 = forever; pass duration=...)")
    return duration


def _commands(loop: LoopConfig, m: Measurement, sp: MotionSetpoint
              ) -> tuple[Vec3, Vec3, float]:
    force = translational_command(loop.translational, sp.velocity, sp.acceleration, m)
    if loop.attitude is None:
        return force, ZERO, math.nan
    command = attitude_command(loop.attitude, m)
    return force, command.torque, command.angle_error


class LoopStep(NamedTuple):
    """One lockstep step: the commands computed for the state (force N world, torque N·m
    body, attitude error rad), whether a gate rejected one, and the next state (None when
    not advanced)."""

    force: Vec3
    torque: Vec3
    angle_error: float
    rejected: bool
    state: RigidBodyState | None


def loop_step(loop: LoopConfig, state: RigidBodyState, m: Measurement, sp: MotionSetpoint,
              dt: float, gates: tuple[CommandGate, CommandGate] | None = None,
              advance: bool = True) -> LoopStep:
    """The controllers' answer to the measured state ``m`` (setpoint ``sp`` already
    computed), the plant's gates (None: commands pass as computed) and one zero-order-hold
    plant step of ``dt`` s: the step ``run_discrete`` takes, and the one
    ``core.stability`` linearises."""
    force, torque, angle_error = _commands(loop, m, sp)
    rejected = False
    if gates is not None:
        applied_force, applied_torque = gates[0].offer(force), gates[1].offer(torque)
        rejected = not (applied_force.accepted and applied_torque.accepted)
        force_in, torque_in = applied_force.applied, applied_torque.applied
    else:
        force_in, torque_in = force, torque
    following = step(state, loop.plant.params, force_in, torque_in, dt) if advance else None
    return LoopStep(force, torque, angle_error, rejected, following)


def state_commands(loop: LoopConfig, path, state: RigidBodyState) -> tuple[Vec3, Vec3]:
    """(force N world, torque N·m body) the controllers answer to ``state`` with ``path``
    active: measure, the law's setpoint, the commands (as in ``loop_step``)."""
    m = measure(state)
    force, torque, _ = _commands(loop, m, law_setpoint(loop.trajectory, path, m))
    return force, torque


def path_step(loop: LoopConfig, path, state: RigidBodyState, dt: float) -> RigidBodyState:
    """``loop_step`` with ``path`` active (no schedule) and no gates: the sampled closed
    loop's map state_k -> state_k+1 on one segment."""
    m = measure(state)
    following = loop_step(loop, state, m, law_setpoint(loop.trajectory, path, m), dt).state
    assert following is not None  # advance=True: always stepped
    return following


def run_discrete(loop: LoopConfig, duration: float | None = None) -> Run:
    """The sampled closed loop over ``duration`` s (default: the plant's duration).

    Samples k = 0 .. N with N = round(duration/dt); every sample's commands are computed
    (the controllers answer the last published state too) and recorded as computed, the
    state is stepped N times with the commands the plant's gates let through. Raises
    LoopDiverged when a state leaves the plant's envelope (it is neither recorded nor
    stepped further).
    """
    n_steps = int(round(_duration(loop, duration) / loop.plant.dt))
    logic = TrajectoryLogic(loop.trajectory)
    plant = loop.plant
    dt = plant.dt
    gates = (CommandGate(FORCE, plant.max_force, plant.invalid_command),
             CommandGate(TORQUE, plant.max_torque, plant.invalid_command))
    state = plant.initial_state
    samples = _Samples()
    for k in range(n_steps + 1):
        t = seconds(stamp_ns(k, plant.dt_ns))
        divergence = check_envelope(state, plant.envelope)
        if divergence is not None:
            raise LoopDiverged(t, samples.run(), divergence)
        m = measure(state)
        index, sp = logic.setpoint(t, m)
        answer = loop_step(loop, state, m, sp, dt, gates, advance=k < n_steps)
        samples.add(t, m, index, sp, answer.force, answer.torque, answer.angle_error,
                    answer.rejected)
        if answer.state is not None:
            state = answer.state
    return samples.run()


# --- continuous time ----------------------------------------------------------------------


def _unpack(x: np.ndarray) -> tuple[RigidBodyState, Measurement]:
    quaternion = x[6:10] / math.sqrt(float(x[6:10] @ x[6:10]))
    position, velocity, q = xyz(x[0:3]), xyz(x[3:6]), xyzw(quaternion)
    state = RigidBodyState(position, velocity, q, xyz(x[10:13]))
    return state, Measurement(position, q, velocity, xyz(rotate(quaternion, x[10:13])))


def _pack(state: RigidBodyState) -> np.ndarray:
    return np.concatenate([state.position, state.velocity, state.quaternion,
                           state.angular_velocity])


def _record_continuous(samples: _Samples, k: int, t: float, x: np.ndarray, loop: LoopConfig,
                       segment: Segment, index: int) -> None:
    if k != len(samples):  # samples are recorded in order, each once
        raise ValueError("t_eval must be increasing, from 0 s to the run's end")
    _, m = _unpack(x)
    sp = law_setpoint(loop.trajectory, segment.path, m)
    force, torque, angle_error = _commands(loop, m, sp)
    samples.add(t, m, index, sp, force, torque, angle_error)


class _Reached:
    """The terminal solve_ivp event of an event switch: the distance (m) to the next path
    falls to the tolerance (a class: solve_ivp reads ``terminal`` and ``direction`` from
    the event, and a compiled function takes no attributes)."""

    terminal = True
    direction = -1

    def __init__(self, path: Path, tolerance: float) -> None:
        self.path = path
        self.tolerance = tolerance

    def __call__(self, _t: float, y: np.ndarray) -> float:
        return path_distance(self.path, y[0:3]) - self.tolerance


def run_continuous(loop: LoopConfig, duration: float | None = None,
                   t_eval: np.ndarray | None = None, method: str = "DOP853",
                   rtol: float = 1e-10, atol: float = 1e-10) -> Run:
    """The continuous-time closed loop: same laws, no sampling, solve_ivp.

    Integrated piecewise, one piece per active segment: a time switch ends a piece at
    entry + duration, an event switch is a terminal solve_ivp event on
    distance(next path) = tolerance (use tolerance > 0). ``t_eval`` defaults to the
    discrete loop's sample times; commands in the result are evaluated at those samples.
    ``method``: DOP853 (default) or Radau/LSODA for long stiff horizons.
    """
    # scipy.integrate takes ~0.45 s to import: only the continuous loop needs it.
    from scipy.integrate import solve_ivp

    t_end = _duration(loop, duration)
    if t_eval is None:
        n_steps = int(round(t_end / loop.plant.dt))
        t_eval = np.array([seconds(stamp_ns(k, loop.plant.dt_ns)) for k in range(n_steps + 1)])
    t_eval = np.asarray(t_eval, dtype=float)
    t_end = max(t_end, float(t_eval[-1])) if len(t_eval) else t_end
    segments = loop.trajectory.segments
    body = loop.plant.params
    samples = _Samples()

    def derivative(path):
        def f(_t: float, x: np.ndarray) -> np.ndarray:
            state, m = _unpack(x)
            sp = law_setpoint(loop.trajectory, path, m)
            force, torque, _ = _commands(loop, m, sp)
            dx = np.empty(13)
            dx[0:3] = state.velocity
            dx[3:6] = np.array(force) / body.mass
            dx[6:10] = quaternion_rate(x[6:10], state.angular_velocity)
            dx[10:13] = angular_acceleration(body, state.angular_velocity, torque)
            return dx
        return f

    x = _pack(loop.plant.initial_state)
    t0 = 0.0
    index = 0
    last = len(segments) - 1
    while True:
        segment = segments[index]
        events: list[_Reached] | None = None
        t1 = t_end
        if index < last and segment.switch == "time":
            t1 = min(t_end, t0 + segment.duration)
        elif index < last:
            following = segments[index + 1].path
            if path_distance(following, x[0:3]) <= segment.tolerance:
                index += 1  # already within tolerance at entry: switch at once
                continue
            events = [_Reached(following, segment.tolerance)]
        if t1 <= t0:  # a zero-length piece (duration 0 or a switch exactly at the end)
            if index < last and t0 < t_end:
                index += 1
                continue
            inside = t_eval >= t0
            for k in np.flatnonzero(inside).tolist():
                _record_continuous(samples, k, float(t_eval[k]), x, loop, segment, index)
            break
        solution = solve_ivp(derivative(segment.path), (t0, t1), x, method=method,
                             rtol=rtol, atol=atol, events=events, dense_output=True)
        if not solution.success:
            raise RuntimeError(f"solve_ivp failed on segment '{segment.name}': "
                               f"{solution.message}")
        t_stop = float(solution.t[-1])
        fired = events is not None and solution.t_events[0].size > 0
        switches = fired or (events is None and index < last
                             and t0 + segment.duration <= t_end)
        # A piece owns [t0, t_stop); the sample at a switch belongs to the next segment
        # (the seed: φ1 for t < 60), the run's last sample to the last piece.
        inside = (t_eval >= t0) & ((t_eval < t_stop) if switches else (t_eval <= t_stop))
        for k in np.flatnonzero(inside).tolist():
            _record_continuous(samples, k, float(t_eval[k]), solution.sol(t_eval[k]), loop,
                               segment, index)
        if not switches:
            break
        x = solution.y[:, -1]
        t0 = t_stop
        index += 1
    return samples.run()


def state_difference(a: Run, b: Run) -> dict[str, float]:
    """Max over samples of ‖Δposition‖ (m), ‖Δvelocity‖ (m/s), the attitude angle between
    the runs (rad) and ‖Δangular velocity‖ (rad/s); the runs must share their sample times."""
    if len(a) != len(b) or not np.allclose(a.t, b.t, rtol=0.0, atol=1e-12):
        raise ValueError("runs have different sample times")
    dots = np.abs(np.sum(a.quaternion * b.quaternion, axis=1)).clip(0.0, 1.0)
    return {
        "position": float(np.linalg.norm(a.position - b.position, axis=1).max()),
        "velocity": float(np.linalg.norm(a.velocity - b.velocity, axis=1).max()),
        "attitude": float((2.0 * np.arccos(dots)).max()),
        "angular_velocity": float(np.linalg.norm(a.angular_velocity - b.angular_velocity,
                                                 axis=1).max()),
    }

