"""Guidance laws: path + measured state -> motion setpoint (world frame, SI units).

The three laws of the seed, exactly:
- Q1 velocity field: v̄ = u_s + u_e, u_s = R(θ) J⁻¹(q) [ṡ_d, 0]ᵀ, J = [[φ_y, -φ_x], [φ_x, φ_y]],
  u_e = -k_e φ ∇φ; v̄̇ = (∂v̄/∂q) q̇ analytically.
- Q2 task space: a = J⁻¹([u_s; u_e1; u_e2] - J̇ q̇) with J's rows t̂, ∇φ1/‖∇φ1‖, ∇φ2/‖∇φ2‖.
- Q3 passivity: v_d = J⁻¹[ṡ_des, 0, 0]ᵀ - K_φ(φ1∇φ1 + φ2∇φ2), v̇_d analytically.
The translational controller turns any of them into a force with ``translational_force``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trajstab_ros.core.paths import PlanarPath, SpaceCurve


@dataclass(frozen=True)
class FieldGains:
    """Q1: ṡ_d (``speed``), k_e, θ of R(θ) (rad); options beyond the seed default off."""

    speed: float = 2.0
    k_e: float = 10.0
    theta: float = np.pi / 4
    normalized: bool = False  # u_e = -k_e (φ/‖∇φ‖) ∇φ/‖∇φ‖ (stable at 100 Hz)
    max_speed: float = 0.0  # m/s; 0 = no saturation


@dataclass(frozen=True)
class TaskSpaceGains:
    """Q2: ṡ_des (``speed``), K_s, K_1e1, K_2e1, K_1e2, K_2e2."""

    speed: float = 5.0
    k_s: float = 50.0
    k1_e1: float = 1.0
    k2_e1: float = 10.0
    k1_e2: float = 1.0
    k2_e2: float = 10.0


@dataclass(frozen=True)
class PassivityGains:
    """Q3: ṡ_des (``speed``), K_φ (diagonal, 3 values); ``max_speed`` 0 = off."""

    speed: float = 1.0
    k_phi: tuple[float, float, float] = (1.0, 1.0, 1.0)
    max_speed: float = 0.0


@dataclass(frozen=True)
class MotionSetpoint:
    """What the trajectory manager publishes for one state (all world frame).

    ``velocity`` v_d (m/s) and ``acceleration`` feed-forward (m/s²), shape (3,);
    ``phi1``/``phi2`` the path errors (phi2 = 0 on planar paths); ``speed_error`` ṡ_des - ṡ;
    ``singular`` True when the law hit a singular point and returned a bounded fallback.
    Never contains NaN or inf.
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    phi1: float
    phi2: float
    speed_error: float
    singular: bool = False


def field_setpoint(path: PlanarPath, position: np.ndarray, velocity: np.ndarray,
                   gains: FieldGains) -> MotionSetpoint:
    """Q1. ``position``/``velocity`` shape (3,) world; z components are ignored, outputs have z = 0."""
    raise NotImplementedError


def task_space_setpoint(path: SpaceCurve, position: np.ndarray, velocity: np.ndarray,
                        gains: TaskSpaceGains) -> MotionSetpoint:
    """Q2. ``acceleration`` = J⁻¹([u_s; u_e1; u_e2] - J̇ v); ``velocity`` = ṡ_des t̂ (informative;
    the Q2 preset uses k_q = 0 so only the acceleration acts)."""
    raise NotImplementedError


def passivity_setpoint(path: SpaceCurve, position: np.ndarray, velocity: np.ndarray,
                       gains: PassivityGains) -> MotionSetpoint:
    """Q3. ``velocity`` = v_d, ``acceleration`` = v̇_d."""
    raise NotImplementedError


def translational_force(mass: float, k_q: float, velocity_setpoint: np.ndarray,
                        accel_setpoint: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """F = m (a_ff - k_q (q̇ - v_d)) in N, world frame. Q1: k_q = 7; Q2: k_q = 0;
    Q3: k_q = K_v / m (F = m v̇_d - K_v (q̇ - v_d))."""
    raise NotImplementedError
