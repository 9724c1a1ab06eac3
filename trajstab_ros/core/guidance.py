"""Guidance laws: path + measured state -> motion setpoint (world frame, SI units).

The three laws of the seed, exactly:
- Q1 velocity field: v̄ = u_s + u_e, u_s = R(θ) J⁻¹(q) [ṡ_d, 0]ᵀ, J = [[φ_y, -φ_x], [φ_x, φ_y]],
  u_e = -k_e φ ∇φ; v̄̇ = (∂v̄/∂q) q̇ analytically.
- Q2 task space: a = J⁻¹([u_s; u_e1; u_e2] - J̇ q̇) with J's rows t̂, ∇φ1/‖∇φ1‖, ∇φ2/‖∇φ2‖.
- Q3 passivity: v_d = J⁻¹[ṡ_des, 0, 0]ᵀ - K_φ(φ1∇φ1 + φ2∇φ2), v̇_d analytically.
The translational controller turns any of them into a force with ``translational_force``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trajstab_ros.core.paths import PlanarPath, SpaceCurve, evaluate

# Below this gradient norm (φ units per metre) the path's normal/tangent is undefined: the
# laws divide by max(‖∇φ‖², GRADIENT_EPS²) instead and report ``singular``.
GRADIENT_EPS = 1e-6
# Below this sine of the angle between ∇φ1 and ∇φ2 the surfaces are tangent, the space
# curve's tangent is undefined and J is not invertible: regularised, ``singular``.
SINE_EPS = 1e-6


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



# --------------------------------------------------------------------------- helpers

def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (np.cross is ~10x slower on tiny arrays)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _all_finite(*values: float | np.ndarray) -> bool:
    return all(np.isfinite(v).all() for v in values)


def _unusable(phi1: float = 0.0, phi2: float = 0.0) -> MotionSetpoint:
    """Zero command for non-finite input or a field evaluated outside its domain."""
    phi1 = phi1 if math.isfinite(phi1) else 0.0
    phi2 = phi2 if math.isfinite(phi2) else 0.0
    return MotionSetpoint(np.zeros(3), np.zeros(3), phi1, phi2, 0.0, True)


def saturate_velocity(velocity: np.ndarray, velocity_rate: np.ndarray,
                      max_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Scale ``velocity`` to at most ``max_speed`` (0 = off) and return the consistent time
    derivative: for ‖v‖ > max, d/dt(v max/‖v‖) = (I - v̂v̂ᵀ) v̇ max/‖v‖."""
    if max_speed <= 0.0:
        return velocity, velocity_rate
    norm = math.sqrt(float(velocity @ velocity))
    if norm <= max_speed:
        return velocity, velocity_rate
    unit = velocity / norm
    scale = max_speed / norm
    return unit * max_speed, (velocity_rate - unit * float(unit @ velocity_rate)) * scale


def _as3(planar: np.ndarray) -> np.ndarray:
    return np.array([planar[0], planar[1], 0.0])


# --------------------------------------------------------------------------- Q1


def field_setpoint(path: PlanarPath, position: np.ndarray, velocity: np.ndarray,
                   gains: FieldGains) -> MotionSetpoint:
    """Q1. ``position``/``velocity`` shape (3,) world; z components are ignored, outputs have z = 0.

    v̄ = u_s + u_e with u_s = R(θ) J⁻¹ [ṡ_d, 0]ᵀ = ṡ_d R(θ) τ/‖∇φ‖² (J⁻¹ = Jᵀ/‖∇φ‖², τ = J's
    first row = (φ_y, -φ_x)) and u_e = -k_e φ ∇φ (or -k_e φ ∇φ/‖∇φ‖² when ``normalized``);
    ``acceleration`` = v̄̇ = (∂v̄/∂q) q̇ from the Hessian. ``speed_error`` = ṡ_d - τ·q̇ (the
    seed's ṡ: J's first row times q̇, not normalised). Because J is a scaled rotation it
    commutes with R(θ): on the path τ·q̇ → ṡ_d cos θ and the loop settles at
    φ* = -ṡ_d sin θ / (k_e ‖∇φ‖²), the seed's behaviour for θ ≠ 0.
    """
    q = np.asarray(position, dtype=float)[:2]
    q_dot = np.asarray(velocity, dtype=float)[:2]
    if not _all_finite(q, q_dot):
        return _unusable()
    phi, grad, hess = evaluate(path.phi, q)
    if not _all_finite(phi, grad, hess):
        return _unusable(phi)
    gx, gy = float(grad[0]), float(grad[1])
    grad_sq = gx * gx + gy * gy
    # At a critical point of φ (e.g. a circle's centre) J is not invertible, the tangent and
    # the normalised field are undefined: drop u_s, use the plain field, report it.
    singular = grad_sq < GRADIENT_EPS * GRADIENT_EPS
    d_grad_sq = 2.0 * (hess.T @ grad)  # ∂(‖∇φ‖²)/∂q

    cos_t, sin_t = math.cos(gains.theta), math.sin(gains.theta)
    rot = np.array([[cos_t, sin_t], [-sin_t, cos_t]])
    tangent = np.array([gy, -gx])
    d_tangent = np.array([hess[1], -hess[0]])  # ∂τ/∂q
    if singular:
        u_s, du_s = np.zeros(2), np.zeros((2, 2))
    else:
        u_s = (gains.speed / grad_sq) * (rot @ tangent)
        du_s = (gains.speed / grad_sq) * (rot @ (d_tangent - np.outer(tangent, d_grad_sq)
                                                 / grad_sq))
    if gains.normalized and not singular:
        u_e = (-gains.k_e * phi / grad_sq) * grad
        du_e = -gains.k_e / grad_sq * (np.outer(grad, grad) + phi * hess
                                       - phi * np.outer(grad, d_grad_sq) / grad_sq)
    else:
        u_e = (-gains.k_e * phi) * grad
        du_e = -gains.k_e * (np.outer(grad, grad) + phi * hess)
    v_bar = u_s + u_e
    v_bar_dot = (du_s + du_e) @ q_dot
    v_bar, v_bar_dot = saturate_velocity(v_bar, v_bar_dot, gains.max_speed)
    speed_error = gains.speed - float(tangent @ q_dot)
    return MotionSetpoint(_as3(v_bar), _as3(v_bar_dot), float(phi), 0.0, speed_error, singular)


# --------------------------------------------------------------------------- Q2 / Q3


@dataclass(frozen=True)
class CurveFrame:
    """The seed's task-space Jacobian of a space curve at one state (world frame).

    ``jacobian`` rows: t̂ = (∇φ1×∇φ2)/‖∇φ1×∇φ2‖, ∇φ1/‖∇φ1‖, ∇φ2/‖∇φ2‖; ``jacobian_rate`` J̇
    along the velocity (each row's d/dt via the Hessians: d/dt(w/‖w‖) = (I - ŵŵᵀ) ẇ/‖w‖).
    Singular points use regularised norms (``singular`` True).
    """

    phi1: float
    phi2: float
    grad1: np.ndarray
    grad2: np.ndarray
    hess1_v: np.ndarray  # ∇²φ1 q̇
    hess2_v: np.ndarray
    jacobian: np.ndarray
    jacobian_rate: np.ndarray
    singular: bool

    @property
    def tangent(self) -> np.ndarray:
        return self.jacobian[0]

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """J⁻¹ rhs. Closed form from the rows' cross products (t̂ ⊥ both normals gives
        J⁻¹e1 = t̂); least squares (pseudo-inverse) at singular points, so bounded."""
        if self.singular:
            return np.linalg.pinv(self.jacobian, rcond=SINE_EPS) @ rhs
        t, n1, n2 = self.jacobian
        # Columns of J⁻¹: (n1×n2)/det = t̂, (n2×t̂)/det, (t̂×n1)/det; det = t̂·(n1×n2) > 0.
        det = float(t @ _cross(n1, n2))
        return t * rhs[0] + (_cross(n2, t) * rhs[1] + _cross(t, n1) * rhs[2]) / det


def curve_frame(path: SpaceCurve, position: np.ndarray, velocity: np.ndarray) -> CurveFrame | None:
    """J(q), J̇(q, q̇) and the fields of a space curve; None if a field is not finite there."""
    phi1, grad1, hess1 = evaluate(path.phi1, position)
    phi2, grad2, hess2 = evaluate(path.phi2, position)
    if not _all_finite(phi1, grad1, hess1, phi2, grad2, hess2):
        return None
    norm1 = math.sqrt(float(grad1 @ grad1))
    norm2 = math.sqrt(float(grad2 @ grad2))
    cross = _cross(grad1, grad2)
    norm_c = math.sqrt(float(cross @ cross))
    sine_floor = SINE_EPS * max(norm1, GRADIENT_EPS) * max(norm2, GRADIENT_EPS)
    singular = norm1 < GRADIENT_EPS or norm2 < GRADIENT_EPS or norm_c < sine_floor
    norm1_reg = max(norm1, GRADIENT_EPS)
    norm2_reg = max(norm2, GRADIENT_EPS)
    norm_c_reg = max(norm_c, sine_floor)
    tangent = cross / norm_c_reg
    normal1 = grad1 / norm1_reg
    normal2 = grad2 / norm2_reg
    hess1_v = hess1 @ velocity
    hess2_v = hess2 @ velocity
    cross_rate = _cross(hess1_v, grad2) + _cross(grad1, hess2_v)
    # Where a direction is undefined (regularised norm) its rate is taken as zero: the
    # feed-forward then stays bounded instead of scaling with 1/eps.
    tangent_rate = (np.zeros(3) if norm_c < sine_floor
                    else (cross_rate - tangent * float(tangent @ cross_rate)) / norm_c)
    normal1_rate = (np.zeros(3) if norm1 < GRADIENT_EPS
                    else (hess1_v - normal1 * float(normal1 @ hess1_v)) / norm1)
    normal2_rate = (np.zeros(3) if norm2 < GRADIENT_EPS
                    else (hess2_v - normal2 * float(normal2 @ hess2_v)) / norm2)
    return CurveFrame(float(phi1), float(phi2), grad1, grad2, hess1_v, hess2_v,
                      np.array([tangent, normal1, normal2]),
                      np.array([tangent_rate, normal1_rate, normal2_rate]), singular)


def task_space_setpoint(path: SpaceCurve, position: np.ndarray, velocity: np.ndarray,
                        gains: TaskSpaceGains) -> MotionSetpoint:
    """Q2. ``acceleration`` = J⁻¹([u_s; u_e1; u_e2] - J̇ v); ``velocity`` = ṡ_des t̂ (informative;
    the Q2 preset uses k_q = 0 so only the acceleration acts).

    u_s = K_s(ṡ_des - ṡ), ṡ = t̂·q̇; u_ei = -K_1ei ėi - K_2ei ei with ei = φi, ėi = ∇φi·q̇
    (not normalised, as in the seed).
    """
    q = np.asarray(position, dtype=float)
    v = np.asarray(velocity, dtype=float)
    if not _all_finite(q, v):
        return _unusable()
    frame = curve_frame(path, q, v)
    if frame is None:
        return _unusable()
    tangent = frame.tangent
    speed_along = float(tangent @ v)
    u_s = gains.k_s * (gains.speed - speed_along)
    u_e1 = -gains.k1_e1 * float(frame.grad1 @ v) - gains.k2_e1 * frame.phi1
    u_e2 = -gains.k1_e2 * float(frame.grad2 @ v) - gains.k2_e2 * frame.phi2
    rhs = np.array([u_s, u_e1, u_e2]) - frame.jacobian_rate @ v
    acceleration = frame.solve(rhs)
    return MotionSetpoint(gains.speed * tangent, acceleration, frame.phi1, frame.phi2,
                          gains.speed - speed_along, frame.singular)


def passivity_setpoint(path: SpaceCurve, position: np.ndarray, velocity: np.ndarray,
                       gains: PassivityGains) -> MotionSetpoint:
    """Q3. ``velocity`` = v_d, ``acceleration`` = v̇_d.

    v_d = J⁻¹[ṡ_des, 0, 0]ᵀ - K_φ(φ1∇φ1 + φ2∇φ2) with J⁻¹e1 = t̂ (t̂ ⊥ both normals);
    v̇_d = ṡ_des dt̂/dt - K_φ((∇φ1·q̇)∇φ1 + φ1∇²φ1 q̇ + (∇φ2·q̇)∇φ2 + φ2∇²φ2 q̇), K_φ diagonal.
    """
    q = np.asarray(position, dtype=float)
    v = np.asarray(velocity, dtype=float)
    if not _all_finite(q, v):
        return _unusable()
    frame = curve_frame(path, q, v)
    if frame is None:
        return _unusable()
    k_phi = np.asarray(gains.k_phi, dtype=float)
    tangent = frame.tangent
    v_d = gains.speed * tangent - k_phi * (frame.phi1 * frame.grad1 + frame.phi2 * frame.grad2)
    v_d_dot = gains.speed * frame.jacobian_rate[0] - k_phi * (
        float(frame.grad1 @ v) * frame.grad1 + frame.phi1 * frame.hess1_v
        + float(frame.grad2 @ v) * frame.grad2 + frame.phi2 * frame.hess2_v)
    v_d, v_d_dot = saturate_velocity(v_d, v_d_dot, gains.max_speed)
    return MotionSetpoint(v_d, v_d_dot, frame.phi1, frame.phi2,
                          gains.speed - float(tangent @ v), frame.singular)


def translational_force(mass: float, k_q: float, velocity_setpoint: np.ndarray,
                        accel_setpoint: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """F = m (a_ff - k_q (q̇ - v_d)) in N, world frame. Q1: k_q = 7; Q2: k_q = 0;
    Q3: k_q = K_v / m (F = m v̇_d - K_v (q̇ - v_d))."""
    return mass * (np.asarray(accel_setpoint, dtype=float)
                   - k_q * (np.asarray(velocity, dtype=float)
                            - np.asarray(velocity_setpoint, dtype=float)))
