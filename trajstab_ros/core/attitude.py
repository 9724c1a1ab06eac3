"""SO(3) helpers and the attitude laws (torques in the body frame, N·m).

Conventions: quaternions (x, y, z, w) and rotation matrices are body→world; angular
velocity ``omega_body`` is in the body frame (Euler's equations J ω̇ + ω×Jω = M, kinematics
Ṙ = R S(ω_b)), topics carry it in world. The seed's vee is A^∨ = [A23, A31, A12] (the
negative of the usual vee). The helpers are hand-written (no scipy) because the attitude
controller and the plant call them every step.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from trajstab_ros.core.plant import cross3


@dataclass(frozen=True)
class Q2AttitudeGains:
    """M = ω×Jω - K_w ω - k_r e_r: ``k_omega`` = K_w (20), ``k_r`` (50)."""

    k_r: float = 50.0
    k_omega: float = 20.0


@dataclass(frozen=True)
class Q3AttitudeGains:
    """ω_d = -S(n_c) n k_w (1 - nᵀn_c); M = ω×Jω + J ω̇_d - K_ω (ω - ω_d).
    ``k_w`` (3), ``k_omega`` = K_ω (10)."""

    k_w: float = 3.0
    k_omega: float = 10.0


@dataclass(frozen=True)
class AttitudeCommand:
    """Torque (body, N·m), the attitude error angle to the target (rad, geodesic), the law's
    own error signal (Q2: e_r, Q3: [1 - nᵀn_c, 0, 0]) and ``singular``."""

    torque: np.ndarray
    angle_error: float
    error: np.ndarray
    singular: bool = False


# --------------------------------------------------------------------------- SO(3) helpers

# Below this angle (rad) the trigonometric coefficients use their Taylor series.
_SMALL_ANGLE = 1e-4
# Within this of π the log map switches to the symmetric-part formula.
_NEAR_PI = 1e-3


def hat(v: np.ndarray) -> np.ndarray:
    """S(v), the skew matrix with S(v) b = v × b."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vee(matrix: np.ndarray) -> np.ndarray:
    """The usual vee: vee(hat(v)) = v, i.e. [A32, A13, A21] (1-based)."""
    return np.array([matrix[2, 1], matrix[0, 2], matrix[1, 0]])


def vee_seed(matrix: np.ndarray) -> np.ndarray:
    """The seed's vee A^∨ = [A23, A31, A12] (1-based) = -vee(A) for a skew A."""
    return np.array([matrix[1, 2], matrix[2, 0], matrix[0, 1]])


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """exp(S(n)) by Rodrigues: the rotation by ‖n‖ rad about n/‖n‖."""
    n = np.asarray(rotvec, dtype=float)
    theta_sq = float(n @ n)
    theta = math.sqrt(theta_sq)
    if theta < _SMALL_ANGLE:
        a = 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0
        b = 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / theta_sq
    skew = hat(n)
    return np.eye(3) + a * skew + b * (skew @ skew)


def matrix_to_rotvec(rotation: np.ndarray) -> np.ndarray:
    """log of a rotation matrix as an Euler vector n (‖n‖ in [0, π]); robust near 0 and π."""
    r = np.asarray(rotation, dtype=float)
    axis_sin = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    sin_theta = math.sqrt(float(axis_sin @ axis_sin))
    cos_theta = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    theta = math.atan2(sin_theta, cos_theta)
    if theta < _SMALL_ANGLE:
        return axis_sin * (1.0 + theta * theta / 6.0)
    if math.pi - theta > _NEAR_PI:
        return axis_sin * (theta / sin_theta)
    # Near π: (R + Rᵀ)/2 - cos θ I = (1 - cos θ) a aᵀ; take the best-conditioned column.
    outer = 0.5 * (r + r.T) - cos_theta * np.eye(3)
    k = int(np.argmax(np.diag(outer)))
    axis = outer[:, k] / math.sqrt(max(outer[k, k], 1e-300))
    axis /= math.sqrt(float(axis @ axis))
    if float(axis @ axis_sin) < 0.0:
        axis = -axis
    return axis * theta


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w); normalises it. ValueError if zero."""
    x, y, z, w = (float(c) for c in quat_xyzw)
    norm_sq = x * x + y * y + z * z + w * w
    if not (math.isfinite(norm_sq) and norm_sq > 1e-12):
        raise ValueError(f"quaternion {tuple(quat_xyzw)} is zero or not finite")
    s = 2.0 / norm_sq
    return np.array([
        [1.0 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1.0 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1.0 - s * (x * x + y * y)],
    ])


def matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) with w >= 0 of a rotation matrix (Shepperd's method)."""
    r = np.asarray(rotation, dtype=float)
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    candidates = (trace, r[0, 0], r[1, 1], r[2, 2])
    k = int(np.argmax(candidates))
    if k == 0:
        w = 0.5 * math.sqrt(max(1.0 + trace, 0.0))
        f = 0.25 / w
        q = np.array([(r[2, 1] - r[1, 2]) * f, (r[0, 2] - r[2, 0]) * f,
                      (r[1, 0] - r[0, 1]) * f, w])
    elif k == 1:
        x = 0.5 * math.sqrt(max(1.0 + 2.0 * r[0, 0] - trace, 0.0))
        f = 0.25 / x
        q = np.array([x, (r[0, 1] + r[1, 0]) * f, (r[0, 2] + r[2, 0]) * f,
                      (r[2, 1] - r[1, 2]) * f])
    elif k == 2:
        y = 0.5 * math.sqrt(max(1.0 + 2.0 * r[1, 1] - trace, 0.0))
        f = 0.25 / y
        q = np.array([(r[0, 1] + r[1, 0]) * f, y, (r[1, 2] + r[2, 1]) * f,
                      (r[0, 2] - r[2, 0]) * f])
    else:
        z = 0.5 * math.sqrt(max(1.0 + 2.0 * r[2, 2] - trace, 0.0))
        f = 0.25 / z
        q = np.array([(r[0, 2] + r[2, 0]) * f, (r[1, 2] + r[2, 1]) * f, z,
                      (r[1, 0] - r[0, 1]) * f])
    if q[3] < 0.0:
        q = -q
    return q / math.sqrt(float(q @ q))


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of an Euler vector."""
    n = np.asarray(rotvec, dtype=float)
    theta_sq = float(n @ n)
    theta = math.sqrt(theta_sq)
    if theta < _SMALL_ANGLE:
        half_sinc = 0.5 - theta_sq / 48.0  # sin(θ/2)/θ
    else:
        half_sinc = math.sin(0.5 * theta) / theta
    return np.array([n[0] * half_sinc, n[1] * half_sinc, n[2] * half_sinc,
                     math.cos(0.5 * theta)])


def quat_to_rotvec(quat_xyzw: np.ndarray) -> np.ndarray:
    """Euler vector (‖n‖ in [0, π]) of a quaternion (x, y, z, w); normalises it."""
    q = np.asarray(quat_xyzw, dtype=float)
    norm = math.sqrt(float(q @ q))
    if not (math.isfinite(norm) and norm > 1e-6):
        raise ValueError(f"quaternion {tuple(q)} is zero or not finite")
    q = q / norm
    if q[3] < 0.0:
        q = -q
    vec = q[:3]
    sin_half = math.sqrt(float(vec @ vec))
    theta = 2.0 * math.atan2(sin_half, q[3])
    if sin_half < _SMALL_ANGLE:
        return vec * (2.0 / q[3]) * (1.0 + sin_half * sin_half / 6.0)
    return vec * (theta / sin_half)


def geodesic_angle(rotation_a: np.ndarray, rotation_b: np.ndarray) -> float:
    """The angle (rad, in [0, π]) of the rotation taking ``rotation_a`` to ``rotation_b``."""
    m = np.asarray(rotation_a, dtype=float).T @ np.asarray(rotation_b, dtype=float)
    s = 0.5 * math.sqrt((m[2, 1] - m[1, 2]) ** 2 + (m[0, 2] - m[2, 0]) ** 2
                        + (m[1, 0] - m[0, 1]) ** 2)
    c = 0.5 * (m[0, 0] + m[1, 1] + m[2, 2] - 1.0)
    return math.atan2(s, c)


def right_jacobian_inverse(rotvec: np.ndarray) -> np.ndarray:
    """J_r⁻¹(n) with ṅ = J_r⁻¹(n) ω_b for R = exp(S(n)), Ṙ = R S(ω_b):
    I + S(n)/2 + (1/θ² - (1 + cos θ)/(2θ sin θ)) S(n)². Singular at θ = π (the log map
    jumps); the coefficient is evaluated at most at π - 1e-3 there."""
    n = np.asarray(rotvec, dtype=float)
    skew = hat(n)
    return np.eye(3) + 0.5 * skew + _jr_inverse_coefficient(float(n @ n)) * (skew @ skew)


def _jr_inverse_coefficient(theta_sq: float) -> float:
    """The S(n)² coefficient of J_r⁻¹(n): 1/θ² - (1 + cos θ)/(2θ sin θ), series near 0."""
    theta = math.sqrt(theta_sq)
    if theta < 1e-3:
        return 1.0 / 12.0 + theta_sq / 720.0 + theta_sq * theta_sq / 30240.0
    t = min(theta, math.pi - _NEAR_PI)
    return 1.0 / (t * t) - (1.0 + math.cos(t)) / (2.0 * t * math.sin(t))


def _right_jacobian_inverse_times(rotvec: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """J_r⁻¹(n) v = v + n×v/2 + c n×(n×v) without forming the matrix (hot path)."""
    n_cross_v = cross3(rotvec, vector)
    coefficient = _jr_inverse_coefficient(float(rotvec @ rotvec))
    return vector + 0.5 * n_cross_v + coefficient * cross3(rotvec, n_cross_v)


def inertia_matrix(inertia: np.ndarray) -> np.ndarray:
    """A (3, 3) inertia from (3,) diagonal, (9,) row-major or (3, 3) values (kg·m²)."""
    values = np.asarray(inertia, dtype=float)
    if values.shape == (3,):
        return np.diag(values)
    if values.shape == (9,):
        return values.reshape(3, 3)
    if values.shape == (3, 3):
        return values
    raise ValueError(f"inertia must have 3, 9 or 3x3 values, got shape {values.shape}")


def _zero_command() -> AttitudeCommand:
    return AttitudeCommand(np.zeros(3), 0.0, np.zeros(3), True)


def _finite_command(command: AttitudeCommand) -> AttitudeCommand:
    """The command, or the zero (singular) command if anything in it overflowed (ω×Jω for
    absurd rates): a non-finite torque never leaves a law."""
    values = (*command.torque.tolist(), command.angle_error, *command.error.tolist())
    return command if all(map(math.isfinite, values)) else _zero_command()


# Q3: ω_d = k_w (1 - nᵀn_c)(n_c × n) vanishes where n ∥ n_c or n ≈ 0 (the identity attitude)
# although the attitude is off the target: no desired rate, no restoring torque. Flagged
# singular when ‖n × n_c‖ < this (rad²) while ‖n - n_c‖ and |1 - nᵀn_c| exceed it.
_Q3_NO_RATE = 1e-3


# --------------------------------------------------------------------------- laws


def q2_rotation_error(rotation: np.ndarray, target_rotation: np.ndarray) -> np.ndarray:
    """The seed's e_r = ½(R_δ - R_δᵀ)^∨ (seed vee) with R_δ = R(α) R(α_des)ᵀ, read as
    R(α) = world→body, i.e. R_δ = Rᵀ R_des for our body→world R, R_des.

    Why this reading: R_δ = Rᵀ R_des = exp(S(ε)) is the rotation still to do, in the body
    frame, and e_r = -sin‖ε‖ ε/‖ε‖, so M = -K_w ω_b - k_r e_r pushes towards R_des; the
    linearisation J ε̈ + K_w ε̇ + k_r ε = 0 (1.7 s² + 20 s + 50) is stable. Reading R(α) as
    body→world (R_δ = R R_desᵀ, a world-frame error applied as a body torque) makes R_des
    unstable along its own axis: the loop then settles on another attitude
    (test_attitude.py proves both).
    """
    error_rotation = rotation.T @ target_rotation
    return 0.5 * vee_seed(error_rotation - error_rotation.T)


def q2_torque(inertia: np.ndarray, rotation: np.ndarray, omega_body: np.ndarray,
              target_rotation: np.ndarray, gains: Q2AttitudeGains) -> AttitudeCommand:
    """Seed Q2 law M = ω×Jω - K_w ω - k_r e_r (body frame, N·m) with the reading under which
    it converges to the target (see :func:`q2_rotation_error`); e_ω = ω as the seed (no
    desired angular velocity)."""
    inertia = inertia_matrix(inertia)
    rotation = np.asarray(rotation, dtype=float)
    target = np.asarray(target_rotation, dtype=float)
    omega = np.asarray(omega_body, dtype=float)
    if not (np.isfinite(rotation).all() and np.isfinite(target).all()
            and np.isfinite(omega).all()):
        return _zero_command()
    error = q2_rotation_error(rotation, target)
    torque = cross3(omega, inertia @ omega) - gains.k_omega * omega - gains.k_r * error
    angle = geodesic_angle(rotation, target)
    # At π from the target e_r = -sin(π)·axis = 0: no restoring torque (unstable equilibrium).
    return _finite_command(AttitudeCommand(torque, angle, error, math.pi - angle < _NEAR_PI))


def q3_desired_rate(rotvec: np.ndarray, target_rotvec: np.ndarray, k_w: float,
                    omega_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ω_d = -S(n_c) n k_w (1 - nᵀn_c) (body frame, rad/s) and ω̇_d = (∂ω_d/∂n) ṅ with
    ṅ = J_r⁻¹(n) ω_b, for the Euler vector n of the body→world attitude.

    S is the seed's skew matrix S(a) = [[0, a3, -a2], [-a3, 0, a1], [a2, -a1, 0]] = -hat(a)
    (its listing; the inverse of its vee [A23, A31, A12]), so S(n_c) n = n × n_c and
    ω_d = k_w (1 - nᵀn_c) (n_c × n). With ω_b = ω_d this keeps ‖n‖ constant and gives
    d(nᵀn_c)/dt = ½ k_w (1 - nᵀn_c) ‖n × n_c‖² ≥ 0: n turns towards n_c. With the other sign
    (S = hat) the same expression turns n away from n_c (test_attitude.py shows both).
    """
    n = rotvec
    n_c = target_rotvec
    gap = 1.0 - float(n @ n_c)
    s_n = cross3(n, n_c)  # the seed's S(n_c) n
    omega_d = (-k_w * gap) * s_n
    n_dot = _right_jacobian_inverse_times(n, omega_body)
    # ∂ω_d/∂n ṅ = -k_w (gap S(n_c) ṅ - (S(n_c) n)(n_cᵀ ṅ))
    omega_d_dot = -k_w * (gap * cross3(n_dot, n_c) - s_n * float(n_c @ n_dot))
    return omega_d, omega_d_dot


@functools.lru_cache(maxsize=64)
def _target_matrix(x: float, y: float, z: float) -> np.ndarray:
    """exp(S(n_c)), cached: the target changes rarely, the law runs every step."""
    matrix = rotvec_to_matrix(np.array([x, y, z]))
    matrix.flags.writeable = False
    return matrix


def q3_torque(inertia: np.ndarray, rotation: np.ndarray, omega_body: np.ndarray,
              target_rotvec: np.ndarray, gains: Q3AttitudeGains) -> AttitudeCommand:
    """Seed Q3 passivity law, ω̇_d analytic: M = ω×Jω + J ω̇_d - K_ω (ω - ω_d) (body, N·m)."""
    inertia = inertia_matrix(inertia)
    rotation = np.asarray(rotation, dtype=float)
    omega = np.asarray(omega_body, dtype=float)
    n_c = np.asarray(target_rotvec, dtype=float)
    if not (np.isfinite(rotation).all() and np.isfinite(omega).all()
            and np.isfinite(n_c).all()):
        return _zero_command()
    n = matrix_to_rotvec(rotation)
    # The log map (and so n and ṅ) jumps at π: flag it.
    singular = math.pi - math.sqrt(float(n @ n)) < _NEAR_PI
    gap = 1.0 - float(n @ n_c)
    n_cross_target = cross3(n, n_c)
    offset = n - n_c
    if (math.sqrt(float(n_cross_target @ n_cross_target)) < _Q3_NO_RATE
            and abs(gap) > _Q3_NO_RATE and math.sqrt(float(offset @ offset)) > _Q3_NO_RATE):
        singular = True
    omega_d, omega_d_dot = q3_desired_rate(n, n_c, gains.k_w, omega)
    torque = (cross3(omega, inertia @ omega) + inertia @ omega_d_dot
              - gains.k_omega * (omega - omega_d))
    angle = geodesic_angle(rotation, _target_matrix(float(n_c[0]), float(n_c[1]),
                                                     float(n_c[2])))
    return _finite_command(AttitudeCommand(torque, angle, np.array([gap, 0.0, 0.0]),
                                           singular))
