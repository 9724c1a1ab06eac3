"""What each node computes for one message, shared by the nodes and reference.run_discrete.

- ``TrajectoryLogic``: the trajectory manager (schedule + law dispatch).
- ``translational_command``: the translational controller (force, world).
- ``attitude_command``: the attitude controller (torque, body).

Each takes a ``plant.Measurement`` (what plant/pose and plant/twist carry, angular velocity
in world), so the reference loop and the ROS graph compute the same numbers from the same
float64 values. Configs are frozen; a node that changes a parameter at run time builds a new
config and passes it on the next call (``TrajectoryLogic.reconfigure`` keeps the schedule).
"""
from __future__ import annotations

import numpy as np

from trajstab_ros.core import attitude, guidance
from trajstab_ros.core.config import AttitudeConfig, TrajectoryConfig, TranslationalConfig
from trajstab_ros.core.guidance import MotionSetpoint
from trajstab_ros.core.plant import Measurement
from trajstab_ros.core.schedule import Schedule, Segment
from trajstab_ros.core.vec3 import Vec3, xyz


class TrajectoryLogic:
    """The trajectory manager's computation: the active segment (schedule) and its law."""

    def __init__(self, cfg: TrajectoryConfig, start_time: float = 0.0) -> None:
        self._cfg = cfg
        self._schedule = Schedule(cfg.segments, start_time)
        self._last_time = float(start_time)

    @property
    def config(self) -> TrajectoryConfig:
        return self._cfg

    @property
    def schedule(self) -> Schedule:
        return self._schedule

    @property
    def active_index(self) -> int:
        return self._schedule.index

    @property
    def active_segment(self) -> Segment:
        return self._schedule.active

    def reconfigure(self, cfg: TrajectoryConfig) -> None:
        """Use new gains/geometry from the next call on. With the same segment names in the
        same order the schedule state (active segment, its entry time) is kept; otherwise
        the new sequence starts at its first segment at the last time seen."""
        if cfg.law != self._cfg.law:
            raise ValueError("the law cannot change at run time (its paths differ in dim)")
        same = [s.name for s in cfg.segments] == [s.name for s in self._cfg.segments]
        if same:
            self._schedule = self._schedule.with_segments(cfg.segments)
        else:
            self._schedule = Schedule(cfg.segments, self._last_time)
        self._cfg = cfg

    def setpoint(self, t: float, measurement: Measurement) -> tuple[int, MotionSetpoint]:
        """(active segment index, setpoint) for the state measured at t (s)."""
        self._last_time = t
        index = self._schedule.update(t, measurement.position)
        path = self._cfg.segments[index].path
        return index, law_setpoint(self._cfg, path, measurement)


def law_setpoint(cfg: TrajectoryConfig, path, measurement: Measurement) -> MotionSetpoint:
    """The configured law on one path (no schedule): used by TrajectoryLogic and by the
    continuous-time reference."""
    position = measurement.position
    velocity = measurement.linear_velocity
    if cfg.law == "field":
        return guidance.field_law(path, position, velocity, cfg.field)
    if cfg.law == "task_space":
        return guidance.task_space_law(path, position, velocity, cfg.task_space)
    return guidance.passivity_law(path, position, velocity, cfg.passivity)


def translational_command(cfg: TranslationalConfig, velocity_setpoint: Vec3,
                          accel_setpoint: Vec3, measurement: Measurement) -> Vec3:
    """Force (N, world): F = m (a_ff - k_q (v - v_d)); v_d, v (m/s), a_ff (m/s²) world."""
    return guidance.translational_law(cfg.mass, cfg.k_q, velocity_setpoint, accel_setpoint,
                                      measurement.linear_velocity)


def attitude_command(cfg: AttitudeConfig, measurement: Measurement,
                     target_rotation: np.ndarray | None = None) -> attitude.AttitudeCommand:
    """Torque (N·m, body) of the configured law towards ``target_rotation`` (3x3, body→world;
    None = the configured default). The measured angular velocity (world) is rotated into
    the body frame here: ω_b = Rᵀ ω_w."""
    x, y, z, w = measurement.quaternion
    rotation = attitude.quat_rows(x, y, z, w)
    omega_body = attitude.body_rate(rotation, measurement.angular_velocity)
    if cfg.law == "q2":
        target = cfg.target_rows if target_rotation is None else attitude.rows(target_rotation)
        return attitude.q2_command(cfg.inertia_rows, rotation, omega_body, target, cfg.q2)
    target_rotvec = (cfg.target_vector if target_rotation is None
                     else xyz(attitude.matrix_to_rotvec(target_rotation)))
    return attitude.q3_command(cfg.inertia_rows, rotation, omega_body, target_rotvec, cfg.q3)
