"""Guidance laws: path + measured state -> motion setpoint (world frame, SI units).

The three laws of the seed, exactly:
- Q1 velocity field: v̄ = u_s + u_e, u_s = R(θ) J⁻¹(q) [ṡ_d, 0]ᵀ, J = [[φ_y, -φ_x], [φ_x, φ_y]],
  u_e = -k_e φ ∇φ; v̄̇ = (∂v̄/∂q) q̇ analytically.
- Q2 task space: a = J⁻¹([u_s; u_e1; u_e2] - J̇ q̇) with J's rows t̂, ∇φ1/‖∇φ1‖, ∇φ2/‖∇φ2‖.
- Q3 passivity: v_d = J⁻¹[ṡ_des, 0, 0]ᵀ - K_φ(φ1∇φ1 + φ2∇φ2), v̇_d analytically.
The translational controller turns any of them into a force with ``translational_force``.

The laws run every control step on 3-vectors, where numpy's per-call overhead is larger than
the arithmetic: they compute on tuples of floats (``core.vec3``) and return them as such.
``field_law``, ``task_space_law`` and ``passivity_law`` take the measured state as float
tuples (the step's hot path); ``*_setpoint`` take array-likes and call them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from trajstab_ros.core.paths import PlanarPath, SpaceCurve, field_at
from trajstab_ros.core.vec3 import ZERO, Vec3, Vector, cross, dot, scaled, xyz

# Below this gradient norm (φ units per metre) the path's normal and tangent are undefined
# and J is not invertible. Q1 then drops u_s (and uses the plain field); Q2/Q3 divide by
# the regularised norm, take the undefined direction's rate as zero and solve J by least
# squares. Either way the command stays bounded and ``singular`` is reported.
GRADIENT_EPS = 1e-6
# Below this sine of the angle between ∇φ1 and ∇φ2 the surfaces are tangent: the space
# curve's tangent is undefined and J is not invertible (handled as above).
SINE_EPS = 1e-6
# Near a singular point the seed's laws are exact but ill-conditioned: Q1's u_s = ṡ_d/‖∇φ‖
# in size, Q2's J⁻¹ and every normal's rate grow like 1/‖∇φ‖ or 1/sin. ``singular`` is
# reported there too (the nodes warn), not only where the fallback acts: within
# NEAR_CRITICAL_DISTANCE (m) of a critical point of a field, estimated as
# ‖∇φ‖/‖∇²φ‖∞ (exactly the distance to a circle's centre or a cylinder's axis; inf on lines
# and planes, scale-free in φ), and where the surfaces' normals are within NEAR_SINE of
# parallel (0.06°). At 1 cm from a circle's centre Q1 asks ~ṡ_d/(2·0.01) = 100 m/s.
NEAR_CRITICAL_DISTANCE = 0.01
NEAR_SINE = 1e-3
# Hard bounds on every setpoint (m/s, m/s²), a numerical guard rather than a physical
# limit (that is ``max_speed`` here and the plant's ``max_force``): between the fallback
# threshold and the near band the exact laws can ask for ~ṡ/GRADIENT_EPS and accelerations
# ~1/GRADIENT_EPS² larger still; beyond these bounds the setpoint is scaled down (velocity
# with its consistent derivative, see saturate_velocity) and ``singular`` is reported.
# Far above what the seed's fields ask anywhere in the presets' workspace (its cubic Q1
# field asks ~1e6 m/s 20 m off phi1; the preset runs peak at 21 m/s and 2.9e4 m/s²).
SETPOINT_SPEED_LIMIT = 1e8
SETPOINT_ACCEL_LIMIT = 1e12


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


class MotionSetpoint(NamedTuple):
    """What the trajectory manager publishes for one state (all world frame).

    ``velocity`` v_d (m/s) and ``acceleration`` feed-forward (m/s²), float 3-tuples;
    ``phi1``/``phi2`` the path errors (phi2 = 0 on planar paths); ``speed_error`` ṡ_des - ṡ;
    ``singular`` True when the state is at or near a singular point (a bounded fallback, the
    near band, a setpoint bound, or unusable input: see the module constants). Never
    contains NaN or inf; ‖velocity‖ ≤ SETPOINT_SPEED_LIMIT, ‖acceleration‖ ≤
    SETPOINT_ACCEL_LIMIT.
    """

    velocity: Vec3
    acceleration: Vec3
    phi1: float
    phi2: float
    speed_error: float
    singular: bool = False


# --------------------------------------------------------------------------- helpers


def _unusable(phi1: float = 0.0, phi2: float = 0.0) -> MotionSetpoint:
    """Zero command for non-finite input or a field evaluated outside its domain."""
    phi1 = phi1 if math.isfinite(phi1) else 0.0
    phi2 = phi2 if math.isfinite(phi2) else 0.0
    return MotionSetpoint(ZERO, ZERO, phi1, phi2, 0.0, True)


def _finite(values: tuple[float, ...]) -> bool:
    """All finite. Hot path in one comparison: a sum is finite only if every term is (the
    exact check runs only when it is not, which also covers large finite terms overflowing).
    The hottest callers write that sum out on their fixed-size tuples first: no tuple of all
    the values to build (compiled: no boxing)."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def _overflow_safe_unit(vector: Vec3) -> Vec3:
    """vector/‖vector‖ for finite components whose norm overflows float64."""
    largest = max(map(abs, vector))
    x, y, z = vector[0] / largest, vector[1] / largest, vector[2] / largest
    norm = math.hypot(x, y, z)
    return (x / norm, y / norm, z / norm)


def _bounded_setpoint(velocity: Vec3, acceleration: Vec3, phi1: float, phi2: float,
                      speed_error: float, singular: bool) -> MotionSetpoint:
    """The last step of every law: a non-finite result (overflow for absurd states) becomes
    the zero command, a setpoint beyond the hard bounds is scaled to them; both singular."""
    if not (math.isfinite(velocity[0] + velocity[1] + velocity[2] + acceleration[0]
                          + acceleration[1] + acceleration[2] + phi1 + phi2 + speed_error)
            or _finite((*velocity, *acceleration, phi1, phi2, speed_error))):
        return _unusable(phi1, phi2)
    if dot(velocity, velocity) <= _SPEED_LIMIT_SQ and dot(acceleration,
                                                          acceleration) <= _ACCEL_LIMIT_SQ:
        return MotionSetpoint(velocity, acceleration, phi1, phi2, speed_error, singular)
    if math.hypot(*velocity) > SETPOINT_SPEED_LIMIT:
        velocity, acceleration = _saturated(velocity, acceleration, SETPOINT_SPEED_LIMIT)
    accel_norm = math.hypot(*acceleration)
    if accel_norm > SETPOINT_ACCEL_LIMIT:
        acceleration = (scaled(SETPOINT_ACCEL_LIMIT / accel_norm, acceleration)
                        if math.isfinite(accel_norm)
                        else scaled(SETPOINT_ACCEL_LIMIT, _overflow_safe_unit(acceleration)))
    if not all(map(math.isfinite, (*velocity, *acceleration))):
        return _unusable(phi1, phi2)  # the scaling itself overflowed (inf·0)
    return MotionSetpoint(velocity, acceleration, phi1, phi2, speed_error, True)


_SPEED_LIMIT_SQ = SETPOINT_SPEED_LIMIT * SETPOINT_SPEED_LIMIT
_ACCEL_LIMIT_SQ = SETPOINT_ACCEL_LIMIT * SETPOINT_ACCEL_LIMIT


def _near_critical(gradient_norm: float, hessian_inf_norm: float) -> bool:
    """‖∇φ‖/‖∇²φ‖∞ < NEAR_CRITICAL_DISTANCE, without dividing."""
    return gradient_norm < NEAR_CRITICAL_DISTANCE * hessian_inf_norm


def _saturated(velocity: Vec3, velocity_rate: Vec3, max_speed: float) -> tuple[Vec3, Vec3]:
    """``saturate_velocity`` on floats; returns its arguments themselves when unchanged."""
    if max_speed <= 0.0:
        return velocity, velocity_rate
    norm = math.hypot(*velocity)
    if norm <= max_speed or math.isnan(norm):  # (NaN, inf: left to the caller's guard)
        return velocity, velocity_rate
    if math.isinf(norm):
        if not all(map(math.isfinite, velocity)):
            return velocity, velocity_rate
        unit = _overflow_safe_unit(velocity)
    else:
        unit = (velocity[0] / norm, velocity[1] / norm, velocity[2] / norm)
    scale = max_speed / norm  # 0 if the norm overflowed: the rate term vanishes
    along = dot(unit, velocity_rate)
    return scaled(max_speed, unit), ((velocity_rate[0] - unit[0] * along) * scale,
                                     (velocity_rate[1] - unit[1] * along) * scale,
                                     (velocity_rate[2] - unit[2] * along) * scale)


def saturate_velocity(velocity: np.ndarray, velocity_rate: np.ndarray,
                      max_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Scale ``velocity`` to at most ``max_speed`` (0 = off) and return the consistent time
    derivative: for ‖v‖ > max, d/dt(v max/‖v‖) = (I - v̂v̂ᵀ) v̇ max/‖v‖. Unchanged inputs are
    returned as they are."""
    v, v_dot = xyz(velocity), xyz(velocity_rate)
    limited, limited_rate = _saturated(v, v_dot, max_speed)
    # Compare values, not identity: compiled, the tuples are unboxed and re-boxed. (A NaN
    # velocity, left unchanged, then comes back as a copy.)
    if limited == v and limited_rate == v_dot:
        return velocity, velocity_rate
    return np.array(limited), np.array(limited_rate)


# --------------------------------------------------------------------------- Q1


def field_setpoint(path: PlanarPath, position: Vector, velocity: Vector,
                   gains: FieldGains) -> MotionSetpoint:
    """:func:`field_law` of array-likes ``position``/``velocity`` (3 values, world)."""
    return field_law(path, xyz(position), xyz(velocity), gains)


def field_law(path: PlanarPath, position: Vec3, velocity: Vec3,
              gains: FieldGains) -> MotionSetpoint:
    """Q1. ``position``/``velocity`` (m, m/s, world); z components are ignored, outputs have z = 0.

    v̄ = u_s + u_e with u_s = R(θ) J⁻¹ [ṡ_d, 0]ᵀ = ṡ_d R(θ) τ/‖∇φ‖² (J⁻¹ = Jᵀ/‖∇φ‖², τ = J's
    first row = (φ_y, -φ_x)) and u_e = -k_e φ ∇φ (or -k_e φ ∇φ/‖∇φ‖² when ``normalized``);
    ``acceleration`` = v̄̇ = (∂v̄/∂q) q̇ from the Hessian. ``speed_error`` = ṡ_d - τ·q̇ (the
    seed's ṡ: J's first row times q̇, not normalised). Because J is a scaled rotation it
    commutes with R(θ): on the path τ·q̇ → ṡ_d cos θ and the loop settles at
    φ* = -ṡ_d sin θ / (k_e ‖∇φ‖²), the seed's behaviour for θ ≠ 0.
    """
    x, y, _ = position
    x_dot, y_dot, _ = velocity
    if not _finite((x, y, x_dot, y_dot)):
        return _unusable()
    phi, (gx, gy), ((hxx, hxy), (hyx, hyy)) = field_at(path.phi, x, y)
    if not _finite((phi, gx, gy, hxx, hxy, hyx, hyy)):
        return _unusable(phi)
    grad_sq = gx * gx + gy * gy
    # At a critical point of φ (e.g. a circle's centre) J is not invertible, the tangent and
    # the normalised field are undefined: drop u_s, use the plain field, report it.
    fallback = grad_sq < GRADIENT_EPS * GRADIENT_EPS
    singular = fallback or _near_critical(
        math.sqrt(grad_sq), max(abs(hxx) + abs(hxy), abs(hyx) + abs(hyy)))
    # Rates along the motion: ∇φ̇ = ∇²φ q̇, φ̇ = ∇φ·q̇, d‖∇φ‖²/dt = 2 ∇φ·∇φ̇, τ = (φ_y, -φ_x).
    gx_dot, gy_dot = hxx * x_dot + hxy * y_dot, hyx * x_dot + hyy * y_dot
    phi_dot = gx * x_dot + gy * y_dot
    grad_sq_dot = 2.0 * (gx * gx_dot + gy * gy_dot)
    tx, ty, tx_dot, ty_dot = gy, -gx, gy_dot, -gx_dot

    if fallback:
        usx = usy = usx_dot = usy_dot = 0.0
    else:
        # u_s = ṡ_d R(θ) τ/‖∇φ‖², R(θ) = [[cos θ, sin θ], [-sin θ, cos θ]].
        c, s = math.cos(gains.theta), math.sin(gains.theta)
        scale = gains.speed / grad_sq
        rx, ry = c * tx + s * ty, -s * tx + c * ty
        rx_dot, ry_dot = c * tx_dot + s * ty_dot, -s * tx_dot + c * ty_dot
        ratio = grad_sq_dot / grad_sq
        usx, usy = scale * rx, scale * ry
        usx_dot, usy_dot = scale * (rx_dot - rx * ratio), scale * (ry_dot - ry * ratio)
    if gains.normalized and not fallback:
        # u_e = -k_e φ ∇φ/‖∇φ‖²
        a = -gains.k_e * phi / grad_sq
        a_dot = -gains.k_e * (phi_dot - phi * grad_sq_dot / grad_sq) / grad_sq
    else:
        # u_e = -k_e φ ∇φ
        a = -gains.k_e * phi
        a_dot = -gains.k_e * phi_dot
    v_bar = (usx + a * gx, usy + a * gy, 0.0)
    v_bar_dot = (usx_dot + a_dot * gx + a * gx_dot, usy_dot + a_dot * gy + a * gy_dot, 0.0)
    v_bar, v_bar_dot = _saturated(v_bar, v_bar_dot, gains.max_speed)
    speed_error = gains.speed - (tx * x_dot + ty * y_dot)
    return _bounded_setpoint(v_bar, v_bar_dot, phi, 0.0, speed_error, singular)


# --------------------------------------------------------------------------- Q2 / Q3


def _unit_rate(unit: Vec3, rate: Vec3, norm: float) -> Vec3:
    """d/dt(w/‖w‖) = (I - ŵŵᵀ) ẇ/‖w‖ for ŵ = ``unit``, ẇ = ``rate``."""
    along = dot(unit, rate)
    return ((rate[0] - unit[0] * along) / norm, (rate[1] - unit[1] * along) / norm,
            (rate[2] - unit[2] * along) / norm)


class CurveFrame(NamedTuple):
    """The seed's task-space Jacobian of a space curve at one state (world frame).

    ``jacobian`` rows: t̂ = (∇φ1×∇φ2)/‖∇φ1×∇φ2‖, ∇φ1/‖∇φ1‖, ∇φ2/‖∇φ2‖; ``jacobian_rate`` J̇
    along the velocity (each row's d/dt via the Hessians: d/dt(w/‖w‖) = (I - ŵŵᵀ) ẇ/‖w‖).
    At singular points (``singular``) the norms are regularised and the rate of an
    undefined direction is taken as zero, so everything stays bounded; ``near_singular``
    also covers the near band, where the exact frame is used but is ill-conditioned.
    Tuples of floats: the laws run every control step and numpy is slow on 3-vectors.
    """

    phi1: float
    phi2: float
    grad1: Vec3
    grad2: Vec3
    hess1_v: Vec3  # ∇²φ1 q̇
    hess2_v: Vec3
    tangent: Vec3
    normal1: Vec3
    normal2: Vec3
    tangent_rate: Vec3
    normal1_rate: Vec3
    normal2_rate: Vec3
    singular: bool
    near_singular: bool = False  # singular, or within the near band (see NEAR_*)

    @property
    def jacobian(self) -> np.ndarray:
        return np.array([self.tangent, self.normal1, self.normal2])

    @property
    def jacobian_rate(self) -> np.ndarray:
        return np.array([self.tangent_rate, self.normal1_rate, self.normal2_rate])

    def rate_times(self, velocity: Vec3) -> Vec3:
        """J̇ q̇."""
        return (dot(self.tangent_rate, velocity), dot(self.normal1_rate, velocity),
                dot(self.normal2_rate, velocity))

    def solve(self, rhs: Vec3) -> Vec3:
        """J⁻¹ rhs. Closed form from the rows' cross products (t̂ ⊥ both normals gives
        J⁻¹e1 = t̂); least squares (pseudo-inverse) at singular points, so bounded."""
        if self.singular:
            solution = np.linalg.pinv(self.jacobian, rcond=SINE_EPS) @ np.asarray(rhs, float)
            return xyz(solution)
        t, n1, n2 = self.tangent, self.normal1, self.normal2
        # Columns of J⁻¹: (n1×n2)/det = t̂, (n2×t̂)/det, (t̂×n1)/det; det = t̂·(n1×n2) > 0.
        col1, col2 = cross(n2, t), cross(t, n1)
        det = dot(t, cross(n1, n2))
        b0, b1, b2 = rhs[0], rhs[1] / det, rhs[2] / det
        return (t[0] * b0 + col1[0] * b1 + col2[0] * b2,
                t[1] * b0 + col1[1] * b1 + col2[1] * b2,
                t[2] * b0 + col1[2] * b1 + col2[2] * b2)


def _field_at(phi, q: Vec3, velocity: Vec3) -> tuple[float, Vec3, Vec3, float]:
    """φ, ∇φ, ∇²φ q̇ and ‖∇²φ‖∞ at q."""
    value, (gx, gy, gz), (h0, h1, h2) = field_at(phi, *q)
    hv = (dot((h0[0], h0[1], h0[2]), velocity), dot((h1[0], h1[1], h1[2]), velocity),
          dot((h2[0], h2[1], h2[2]), velocity))
    h_inf = max(abs(h0[0]) + abs(h0[1]) + abs(h0[2]), abs(h1[0]) + abs(h1[1]) + abs(h1[2]),
                abs(h2[0]) + abs(h2[1]) + abs(h2[2]))
    return value, (gx, gy, gz), hv, h_inf


def curve_frame(path: SpaceCurve, position: Vector, velocity: Vector) -> CurveFrame | None:
    """J(q), J̇(q, q̇) and the fields of a space curve; None if a field is not finite there."""
    return _curve_frame(path, xyz(position), xyz(velocity))


def _curve_frame(path: SpaceCurve, q: Vec3, v: Vec3) -> CurveFrame | None:
    phi1, grad1, hess1_v, h1_inf = _field_at(path.phi1, q, v)
    phi2, grad2, hess2_v, h2_inf = _field_at(path.phi2, q, v)
    norm1 = math.sqrt(dot(grad1, grad1))
    norm2 = math.sqrt(dot(grad2, grad2))
    normal_cross = cross(grad1, grad2)
    norm_c = math.sqrt(dot(normal_cross, normal_cross))
    # (the norms overflow to inf for absurd states: no usable frame there either)
    if not (math.isfinite(phi1 + phi2 + grad1[0] + grad1[1] + grad1[2] + grad2[0] + grad2[1]
                          + grad2[2] + hess1_v[0] + hess1_v[1] + hess1_v[2] + hess2_v[0]
                          + hess2_v[1] + hess2_v[2] + h1_inf + h2_inf + norm1 + norm2 + norm_c)
            or _finite((phi1, phi2, *grad1, *grad2, *hess1_v, *hess2_v, h1_inf, h2_inf, norm1,
                        norm2, norm_c))):
        return None
    # ‖∇φ1×∇φ2‖ = ‖∇φ1‖‖∇φ2‖ sin(angle): compare the sine, not the raw product.
    sine_floor = SINE_EPS * max(norm1, GRADIENT_EPS) * max(norm2, GRADIENT_EPS)
    singular = norm1 < GRADIENT_EPS or norm2 < GRADIENT_EPS or norm_c < sine_floor
    near_singular = (_near_critical(norm1, h1_inf) or _near_critical(norm2, h2_inf)
                     or norm_c < NEAR_SINE * norm1 * norm2)
    tangent = scaled(1.0 / max(norm_c, sine_floor), normal_cross)
    normal1 = scaled(1.0 / max(norm1, GRADIENT_EPS), grad1)
    normal2 = scaled(1.0 / max(norm2, GRADIENT_EPS), grad2)
    c1, c2 = cross(hess1_v, grad2), cross(grad1, hess2_v)
    cross_rate = (c1[0] + c2[0], c1[1] + c2[1], c1[2] + c2[2])
    # Where a direction is undefined (regularised norm) its rate is taken as zero: the
    # feed-forward then stays bounded instead of scaling with 1/eps.
    tangent_rate = ZERO if norm_c < sine_floor else _unit_rate(tangent, cross_rate, norm_c)
    normal1_rate = ZERO if norm1 < GRADIENT_EPS else _unit_rate(normal1, hess1_v, norm1)
    normal2_rate = ZERO if norm2 < GRADIENT_EPS else _unit_rate(normal2, hess2_v, norm2)
    return CurveFrame(phi1, phi2, grad1, grad2, hess1_v, hess2_v, tangent, normal1, normal2,
                      tangent_rate, normal1_rate, normal2_rate, singular,
                      singular or near_singular)


def task_space_setpoint(path: SpaceCurve, position: Vector, velocity: Vector,
                        gains: TaskSpaceGains) -> MotionSetpoint:
    """:func:`task_space_law` of array-likes ``position``/``velocity`` (3 values, world)."""
    return task_space_law(path, xyz(position), xyz(velocity), gains)


def task_space_law(path: SpaceCurve, q: Vec3, v: Vec3,
                   gains: TaskSpaceGains) -> MotionSetpoint:
    """Q2 at position ``q`` (m) and velocity ``v`` (m/s), world. ``acceleration`` =
    J⁻¹([u_s; u_e1; u_e2] - J̇ v); ``velocity`` = ṡ_des t̂ (informative; the Q2 preset uses
    k_q = 0 so only the acceleration acts).

    u_s = K_s(ṡ_des - ṡ), ṡ = t̂·q̇; u_ei = -K_1ei ėi - K_2ei ei with ei = φi, ėi = ∇φi·q̇
    (not normalised, as in the seed).
    """
    if not (math.isfinite(q[0] + q[1] + q[2] + v[0] + v[1] + v[2]) or _finite((*q, *v))):
        return _unusable()
    frame = _curve_frame(path, q, v)
    if frame is None:
        return _unusable()
    speed_along = dot(frame.tangent, v)
    u_s = gains.k_s * (gains.speed - speed_along)
    u_e1 = -gains.k1_e1 * dot(frame.grad1, v) - gains.k2_e1 * frame.phi1
    u_e2 = -gains.k1_e2 * dot(frame.grad2, v) - gains.k2_e2 * frame.phi2
    rate = frame.rate_times(v)
    rhs = (u_s - rate[0], u_e1 - rate[1], u_e2 - rate[2])
    if not (math.isfinite(rhs[0] + rhs[1] + rhs[2]) or _finite(rhs)):  # overflow for absurd states
        return _unusable(frame.phi1, frame.phi2)
    return _bounded_setpoint(scaled(gains.speed, frame.tangent), frame.solve(rhs),
                             frame.phi1, frame.phi2, gains.speed - speed_along,
                             frame.near_singular)


def passivity_setpoint(path: SpaceCurve, position: Vector, velocity: Vector,
                       gains: PassivityGains) -> MotionSetpoint:
    """:func:`passivity_law` of array-likes ``position``/``velocity`` (3 values, world)."""
    return passivity_law(path, xyz(position), xyz(velocity), gains)


def passivity_law(path: SpaceCurve, q: Vec3, v: Vec3,
                  gains: PassivityGains) -> MotionSetpoint:
    """Q3 at position ``q`` (m) and velocity ``v`` (m/s), world. ``velocity`` = v_d,
    ``acceleration`` = v̇_d.

    v_d = J⁻¹[ṡ_des, 0, 0]ᵀ - K_φ(φ1∇φ1 + φ2∇φ2) with J⁻¹e1 = t̂ (t̂ ⊥ both normals);
    v̇_d = ṡ_des dt̂/dt - K_φ((∇φ1·q̇)∇φ1 + φ1∇²φ1 q̇ + (∇φ2·q̇)∇φ2 + φ2∇²φ2 q̇), K_φ diagonal.
    """
    if not (math.isfinite(q[0] + q[1] + q[2] + v[0] + v[1] + v[2]) or _finite((*q, *v))):
        return _unusable()
    frame = _curve_frame(path, q, v)
    if frame is None:
        return _unusable()
    k_phi = gains.k_phi
    speed = gains.speed
    phi1, phi2, g1, g2 = frame.phi1, frame.phi2, frame.grad1, frame.grad2
    e1_dot, e2_dot = dot(g1, v), dot(g2, v)
    t, t_dot, h1v, h2v = frame.tangent, frame.tangent_rate, frame.hess1_v, frame.hess2_v
    # v_d = ṡ_des t̂ - K_φ(φ1∇φ1 + φ2∇φ2), per component (K_φ diagonal)
    v_d = (speed * t[0] - k_phi[0] * (phi1 * g1[0] + phi2 * g2[0]),
           speed * t[1] - k_phi[1] * (phi1 * g1[1] + phi2 * g2[1]),
           speed * t[2] - k_phi[2] * (phi1 * g1[2] + phi2 * g2[2]))
    # v̇_d = ṡ_des dt̂/dt - K_φ(ė1 ∇φ1 + φ1 ∇²φ1 q̇ + ė2 ∇φ2 + φ2 ∇²φ2 q̇)
    v_d_dot = (
        speed * t_dot[0] - k_phi[0] * (e1_dot * g1[0] + phi1 * h1v[0] + e2_dot * g2[0]
                                       + phi2 * h2v[0]),
        speed * t_dot[1] - k_phi[1] * (e1_dot * g1[1] + phi1 * h1v[1] + e2_dot * g2[1]
                                       + phi2 * h2v[1]),
        speed * t_dot[2] - k_phi[2] * (e1_dot * g1[2] + phi1 * h1v[2] + e2_dot * g2[2]
                                       + phi2 * h2v[2]))
    v_d, v_d_dot = _saturated(v_d, v_d_dot, gains.max_speed)
    return _bounded_setpoint(v_d, v_d_dot, phi1, phi2, speed - dot(t, v),
                             frame.near_singular)


def translational_force(mass: float, k_q: float, velocity_setpoint: Vector,
                        accel_setpoint: Vector, velocity: Vector) -> Vec3:
    """:func:`translational_law` of array-likes (3 values each)."""
    return translational_law(mass, k_q, xyz(velocity_setpoint), xyz(accel_setpoint),
                             xyz(velocity))


def translational_law(mass: float, k_q: float, velocity_setpoint: Vec3, accel_setpoint: Vec3,
                      velocity: Vec3) -> Vec3:
    """F = m (a_ff - k_q (q̇ - v_d)) in N, world frame (v_d, q̇ in m/s, a_ff in m/s²).
    Q1: k_q = 7; Q2: k_q = 0; Q3: k_q = K_v / m (F = m v̇_d - K_v (q̇ - v_d)).

    Q3 departs from the seed's text, which writes F = u_pf + u_f with u_pf = v̇_d, no mass:
    for m q̈ = F that leaves q̇ - v_d forced by (1 - 1/m) v̇_d and the body off the path (the
    passivity form for a body of mass m is m v̇_d, as the seed's own u_pm = ω×Jω + J ω̇_d
    carries J). The literal form is this function with mass 1 and k_q = K_v
    (test_claims.py compares both)."""
    ax, ay, az = accel_setpoint
    vx, vy, vz = velocity
    dx, dy, dz = velocity_setpoint
    return (mass * (ax - k_q * (vx - dx)), mass * (ay - k_q * (vy - dy)),
            mass * (az - k_q * (vz - dz)))
