"""SO(3) helpers and the attitude laws (torques in the body frame, N·m).

Conventions: quaternions (x, y, z, w) and rotation matrices are body→world; angular
velocity ``omega_body`` is in the body frame (Euler's equations J ω̇ + ω×Jω = M, kinematics
Ṙ = R S(ω_b)), topics carry it in world. The seed's vee is A^∨ = [A23, A31, A12] (the
negative of the usual vee). The helpers are hand-written (no scipy) because the attitude
controller and the plant call them every step.

Hot path in floats: rotation matrices as row-major 9-tuples ``Rows`` (r00, r01, ..., r22),
vectors as 3-tuples (``core.vec3``); numpy's per-call cost on 3x3 matrices and 3-vectors is
larger than the arithmetic. The array functions wrap the same float kernels, and each law
returns its command as float tuples.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from trajstab_ros.core.vec3 import ZERO, Rows, Vec3, cross, dot, xyz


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


class AttitudeCommand(NamedTuple):
    """Torque (body, N·m), the attitude error angle to the target (rad, geodesic), the law's
    own error signal (Q2: e_r, Q3: [1 - nᵀn_c, 0, 0]) and ``singular``; vectors as float
    3-tuples."""

    torque: Vec3
    angle_error: float
    error: Vec3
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


def rows(matrix: np.ndarray) -> Rows:
    """A (3, 3) array as a row-major 9-tuple of floats."""
    return tuple(np.asarray(matrix, dtype=float).ravel().tolist())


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


def _log(r: Rows) -> Vec3:
    """log of a rotation matrix (rows) as an Euler vector n (‖n‖ in [0, π]); robust near 0
    and π."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    # sin θ times the axis
    ax, ay, az = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    sin_theta = math.sqrt(ax * ax + ay * ay + az * az)
    cos_theta = 0.5 * (r00 + r11 + r22 - 1.0)
    theta = math.atan2(sin_theta, cos_theta)
    if theta < _SMALL_ANGLE:
        k = 1.0 + theta * theta / 6.0
        return (ax * k, ay * k, az * k)
    if math.pi - theta > _NEAR_PI:
        k = theta / sin_theta
        return (ax * k, ay * k, az * k)
    # Near π: (R + Rᵀ)/2 - cos θ I = (1 - cos θ) a aᵀ; take the best-conditioned column.
    m = np.array(r).reshape(3, 3)
    outer = 0.5 * (m + m.T) - cos_theta * np.eye(3)
    col = int(np.argmax(np.diag(outer)))
    axis = outer[:, col] / math.sqrt(max(outer[col, col], 1e-300))
    axis /= math.sqrt(float(axis @ axis))
    if dot(xyz(axis), (ax, ay, az)) < 0.0:
        axis = -axis
    return xyz(axis * theta)


def matrix_to_rotvec(rotation: np.ndarray) -> np.ndarray:
    """log of a rotation matrix as an Euler vector n (‖n‖ in [0, π]); robust near 0 and π."""
    return np.array(_log(rows(rotation)))


def quat_rows(x: float, y: float, z: float, w: float) -> Rows:
    """Rotation matrix (rows) of a quaternion (x, y, z, w); normalises it. ValueError if
    zero or not finite."""
    norm_sq = x * x + y * y + z * z + w * w
    if not (math.isfinite(norm_sq) and norm_sq > 1e-12):
        raise ValueError(f"quaternion {(x, y, z, w)} is zero or not finite")
    s = 2.0 / norm_sq
    return (1.0 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
            s * (x * y + z * w), 1.0 - s * (x * x + z * z), s * (y * z - x * w),
            s * (x * z - y * w), s * (y * z + x * w), 1.0 - s * (x * x + y * y))


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w); normalises it. ValueError if zero."""
    x, y, z, w = (float(c) for c in quat_xyzw)
    return np.array(quat_rows(x, y, z, w)).reshape(3, 3)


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


def _relative(a: Rows, b: Rows) -> Rows:
    """aᵀ b of two rotation matrices (rows): the rotation from a to b, in a's frame."""
    return (a[0] * b[0] + a[3] * b[3] + a[6] * b[6], a[0] * b[1] + a[3] * b[4] + a[6] * b[7],
            a[0] * b[2] + a[3] * b[5] + a[6] * b[8], a[1] * b[0] + a[4] * b[3] + a[7] * b[6],
            a[1] * b[1] + a[4] * b[4] + a[7] * b[7], a[1] * b[2] + a[4] * b[5] + a[7] * b[8],
            a[2] * b[0] + a[5] * b[3] + a[8] * b[6], a[2] * b[1] + a[5] * b[4] + a[8] * b[7],
            a[2] * b[2] + a[5] * b[5] + a[8] * b[8])


def _angle(m: Rows) -> float:
    """The rotation angle (rad, in [0, π]) of a rotation matrix (rows)."""
    x, y, z = m[7] - m[5], m[2] - m[6], m[3] - m[1]  # 2 sin θ times the axis
    s = 0.5 * math.sqrt(x * x + y * y + z * z)
    c = 0.5 * (m[0] + m[4] + m[8] - 1.0)
    return math.atan2(s, c)


def geodesic_angle(rotation_a: np.ndarray, rotation_b: np.ndarray) -> float:
    """The angle (rad, in [0, π]) of the rotation taking ``rotation_a`` to ``rotation_b``."""
    return _angle(_relative(rows(rotation_a), rows(rotation_b)))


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


def _right_jacobian_inverse_times(n: Vec3, v: Vec3) -> Vec3:
    """J_r⁻¹(n) v = v + n×v/2 + c n×(n×v) without forming the matrix (hot path)."""
    n_cross_v = cross(n, v)
    c = _jr_inverse_coefficient(dot(n, n))
    n_n_v = cross(n, n_cross_v)
    return (v[0] + 0.5 * n_cross_v[0] + c * n_n_v[0], v[1] + 0.5 * n_cross_v[1] + c * n_n_v[1],
            v[2] + 0.5 * n_cross_v[2] + c * n_n_v[2])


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
    return AttitudeCommand(ZERO, 0.0, ZERO, True)


def _command(torque: Vec3, angle: float, error: Vec3, singular: bool) -> AttitudeCommand:
    """The command, or the zero (singular) command if anything in it overflowed
    (ω×Jω for absurd rates): a non-finite torque never leaves a law."""
    if not (math.isfinite(torque[0] + torque[1] + torque[2] + angle + error[0] + error[1]
                          + error[2]) or _finite_rows(torque, (angle,), error)):
        return _zero_command()
    return AttitudeCommand(torque, angle, error, singular)


def _finite_rows(*parts: tuple[float, ...]) -> bool:
    """Every value of every part finite (a sum is finite only if every term is; the exact
    test only when it is not). The hot callers first try the sum written out on their
    fixed-size tuples, which needs no tuple of the parts (compiled: no boxing)."""
    return math.isfinite(sum(map(sum, parts))) or all(
        math.isfinite(v) for part in parts for v in part)


def _sum(r: Rows) -> float:
    """The sum of a matrix's 9 values (for a finiteness test)."""
    return r[0] + r[1] + r[2] + r[3] + r[4] + r[5] + r[6] + r[7] + r[8]


def _times(m: Rows, v: Vec3) -> Vec3:
    """m v for a 3x3 matrix (rows) m."""
    x, y, z = v
    return (m[0] * x + m[1] * y + m[2] * z, m[3] * x + m[4] * y + m[5] * z,
            m[6] * x + m[7] * y + m[8] * z)


def body_rate(rotation: Rows, omega_world: Vec3) -> Vec3:
    """ω_b = Rᵀ ω_w (rad/s) for the body→world rotation (rows)."""
    x, y, z = omega_world
    r = rotation
    return (r[0] * x + r[3] * y + r[6] * z, r[1] * x + r[4] * y + r[7] * z,
            r[2] * x + r[5] * y + r[8] * z)


# Q3: ω_d = k_w (1 - nᵀn_c)(n_c × n) vanishes where n ∥ n_c or n ≈ 0 (the identity attitude)
# although the attitude is off the target: no desired rate, no restoring torque. Flagged
# singular when ‖n × n_c‖ < this (rad²) while ‖n - n_c‖ and |1 - nᵀn_c| exceed it.
_Q3_NO_RATE = 1e-3


# --------------------------------------------------------------------------- laws


def _q2_error(relative: Rows) -> Vec3:
    """e_r = ½(R_δ - R_δᵀ)^∨ (seed vee [A23, A31, A12]) of R_δ = ``relative`` (rows)."""
    m = relative
    return (0.5 * (m[5] - m[7]), 0.5 * (m[6] - m[2]), 0.5 * (m[1] - m[3]))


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
    return np.array(_q2_error(_relative(rows(rotation), rows(target_rotation))))


def q2_command(inertia: Rows, rotation: Rows, omega: Vec3, target: Rows,
               gains: Q2AttitudeGains) -> AttitudeCommand:
    """:func:`q2_torque` on floats: J, R, R_des as rows, ω_b (rad/s, body)."""
    if not (math.isfinite(_sum(rotation) + _sum(target) + omega[0] + omega[1] + omega[2])
            or _finite_rows(rotation, target, omega)):
        return _zero_command()
    relative = _relative(rotation, target)  # R_δ = Rᵀ R_des
    e_r = _q2_error(relative)
    w_cross_jw = cross(omega, _times(inertia, omega))
    k_w, k_r = gains.k_omega, gains.k_r
    # M = ω×Jω - K_w ω - k_r e_r
    torque = (w_cross_jw[0] - k_w * omega[0] - k_r * e_r[0],
              w_cross_jw[1] - k_w * omega[1] - k_r * e_r[1],
              w_cross_jw[2] - k_w * omega[2] - k_r * e_r[2])
    angle = _angle(relative)
    # At π from the target e_r = -sin(π)·axis = 0: no restoring torque (unstable equilibrium).
    return _command(torque, angle, e_r, math.pi - angle < _NEAR_PI)


def q2_torque(inertia: np.ndarray, rotation: np.ndarray, omega_body: np.ndarray,
              target_rotation: np.ndarray, gains: Q2AttitudeGains) -> AttitudeCommand:
    """Seed Q2 law M = ω×Jω - K_w ω - k_r e_r (body frame, N·m) with the reading under which
    it converges to the target (see :func:`q2_rotation_error`); e_ω = ω as the seed (no
    desired angular velocity)."""
    return q2_command(rows(inertia_matrix(inertia)), rows(rotation), xyz(omega_body),
                      rows(target_rotation), gains)


def _q3_rate(n: Vec3, n_c: Vec3, k_w: float, omega: Vec3) -> tuple[Vec3, Vec3]:
    """:func:`q3_desired_rate` on floats."""
    gap = 1.0 - dot(n, n_c)
    s_n = cross(n, n_c)  # the seed's S(n_c) n
    k = -k_w * gap
    omega_d = (k * s_n[0], k * s_n[1], k * s_n[2])
    n_dot = _right_jacobian_inverse_times(n, omega)
    # ∂ω_d/∂n ṅ = -k_w (gap S(n_c) ṅ - (S(n_c) n)(n_cᵀ ṅ))
    s_n_dot = cross(n_dot, n_c)
    along = dot(n_c, n_dot)
    omega_d_dot = (-k_w * (gap * s_n_dot[0] - s_n[0] * along),
                   -k_w * (gap * s_n_dot[1] - s_n[1] * along),
                   -k_w * (gap * s_n_dot[2] - s_n[2] * along))
    return omega_d, omega_d_dot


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
    omega_d, omega_d_dot = _q3_rate(xyz(rotvec), xyz(target_rotvec), k_w, xyz(omega_body))
    return np.array(omega_d), np.array(omega_d_dot)


@functools.lru_cache(maxsize=64)
def _target_rows(x: float, y: float, z: float) -> Rows:
    """exp(S(n_c)) as rows, cached: the target changes rarely, the law runs every step."""
    return rows(rotvec_to_matrix(np.array([x, y, z])))


def q3_command(inertia: Rows, rotation: Rows, omega: Vec3, n_c: Vec3,
               gains: Q3AttitudeGains) -> AttitudeCommand:
    """:func:`q3_torque` on floats: J, R as rows, ω_b (rad/s, body), n_c (rad)."""
    if not (math.isfinite(_sum(rotation) + omega[0] + omega[1] + omega[2] + n_c[0] + n_c[1]
                          + n_c[2]) or _finite_rows(rotation, omega, n_c)):
        return _zero_command()
    n = _log(rotation)
    # The log map (and so n and ṅ) jumps at π: flag it.
    singular = math.pi - math.sqrt(dot(n, n)) < _NEAR_PI
    gap = 1.0 - dot(n, n_c)
    n_cross_target = cross(n, n_c)
    offset = (n[0] - n_c[0], n[1] - n_c[1], n[2] - n_c[2])
    if (math.sqrt(dot(n_cross_target, n_cross_target)) < _Q3_NO_RATE
            and abs(gap) > _Q3_NO_RATE and math.sqrt(dot(offset, offset)) > _Q3_NO_RATE):
        singular = True
    omega_d, omega_d_dot = _q3_rate(n, n_c, gains.k_w, omega)
    w_cross_jw = cross(omega, _times(inertia, omega))
    j_omega_d_dot = _times(inertia, omega_d_dot)
    k = gains.k_omega
    # M = ω×Jω + J ω̇_d - K_ω (ω - ω_d)
    torque = (w_cross_jw[0] + j_omega_d_dot[0] - k * (omega[0] - omega_d[0]),
              w_cross_jw[1] + j_omega_d_dot[1] - k * (omega[1] - omega_d[1]),
              w_cross_jw[2] + j_omega_d_dot[2] - k * (omega[2] - omega_d[2]))
    angle = _angle(_relative(rotation, _target_rows(*n_c)))
    return _command(torque, angle, (gap, 0.0, 0.0), singular)


def q3_torque(inertia: np.ndarray, rotation: np.ndarray, omega_body: np.ndarray,
              target_rotvec: np.ndarray, gains: Q3AttitudeGains) -> AttitudeCommand:
    """Seed Q3 passivity law, ω̇_d analytic: M = ω×Jω + J ω̇_d - K_ω (ω - ω_d) (body, N·m)."""
    return q3_command(rows(inertia_matrix(inertia)), rows(rotation), xyz(omega_body),
                      xyz(target_rotvec), gains)
