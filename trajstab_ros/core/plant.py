"""Rigid-body plant: state, one zero-order-hold step, and what the sensors (topics) see.

Equations (SI units):
    m p̈ = F                 (world frame, F held constant over the step)
    J ω̇ = M - ω × Jω        (body frame, M held constant over the step)
    Ṙ = R S(ω),  q̇ = ½ q ⊗ (ω, 0)   (R, q body→world, ω in body)

Integrator: one classical 4th-order Runge-Kutta step over (p, v, q, ω), then the quaternion
is renormalised. Under zero-order hold the translational part is a polynomial of degree 2
in time, which RK4 integrates exactly (to rounding); the rotational part has a local error
O(dt⁵) (global O(dt⁴)). The renormalisation keeps ‖q‖ = 1 to rounding, which keeps R
orthonormal.

Time: simulated time is an integer number of nanoseconds. Step k of length ``dt_ns`` has the
stamp ``k * dt_ns``, and a stamp becomes seconds only through ``seconds()``; the nodes and the
reference loop use these helpers so both see bit-identical times.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, cast

import numpy as np

from trajstab_ros.core import vec3

NANOSECONDS_PER_SECOND = 1_000_000_000
# (q, ω) as the integrator's 7 floats: a fixed-size tuple type, which the compiled build
# (setup.py) keeps unboxed.
Rotational = tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True)
class RigidBodyParams:
    """Mass (kg) and inertia (kg·m², 3x3, body frame, symmetric positive definite)."""

    mass: float
    inertia: np.ndarray
    # J⁻¹, computed once; not a constructor argument.
    inertia_inverse: np.ndarray = field(init=False, repr=False, compare=False)
    # row-major tuples of J and J⁻¹ for the scalar integrator
    inertia_flat: vec3.Rows = field(init=False, repr=False, compare=False)
    inertia_inverse_flat: vec3.Rows = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        inertia = np.array(self.inertia, dtype=float).reshape(3, 3)
        if not (np.isfinite(self.mass) and self.mass > 0.0):
            raise ValueError(f"mass must be a finite number > 0 kg (got {self.mass})")
        if not np.all(np.isfinite(inertia)):
            raise ValueError("inertia must be finite")
        if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12 * np.abs(inertia).max()):
            raise ValueError("inertia must be symmetric")
        if np.linalg.eigvalsh(inertia).min() <= 0.0:
            raise ValueError("inertia must be positive definite")
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "inertia", inertia)
        object.__setattr__(self, "inertia_inverse", np.linalg.inv(inertia))
        object.__setattr__(self, "inertia_flat", tuple(inertia.ravel().tolist()))
        object.__setattr__(self, "inertia_inverse_flat",
                           tuple(self.inertia_inverse.ravel().tolist()))


class RigidBodyState(NamedTuple):
    """position (m, world), velocity (m/s, world), quaternion (x, y, z, w, body→world, unit),
    angular_velocity (rad/s, body), each a tuple of floats (``make_state`` from array-likes;
    ``np.asarray`` for array arithmetic).

    Value objects made every step (this, Measurement and the laws' results) are NamedTuples
    of float tuples: immutable like a frozen dataclass, 3-4x cheaper to build (~0.3 µs vs
    ~1 µs), and no (3,) array to create and read back (~0.25 µs each)."""

    position: vec3.Vec3
    velocity: vec3.Vec3
    quaternion: vec3.Quat
    angular_velocity: vec3.Vec3


class Measurement(NamedTuple):
    """The state as the topics carry it: position (m), quaternion (body→world), linear
    (m/s) and angular (rad/s) velocity, all in world, as float tuples. Controllers take
    this, so the reference loop and the ROS graph see the same numbers: ``measure`` builds
    it from the state, the codec from the decoded plant/pose and plant/twist."""

    position: vec3.Vec3
    quaternion: vec3.Quat
    linear_velocity: vec3.Vec3
    angular_velocity: vec3.Vec3


# --- time helpers --------------------------------------------------------------------------


def dt_ns(dt: float) -> int:
    """Step length in integer nanoseconds (dt in s)."""
    return int(round(dt * NANOSECONDS_PER_SECOND))


def stamp_ns(k: int, step_ns: int) -> int:
    """Stamp (ns) of step k."""
    return k * step_ns


def seconds(t_ns: int) -> float:
    """A nanosecond stamp in seconds: the one conversion everybody uses."""
    return t_ns / NANOSECONDS_PER_SECOND


def split_ns(t_ns: int) -> tuple[int, int]:
    """A stamp (ns, ≥ 0) as (sec, nanosec), the fields of builtin_interfaces/Time."""
    return divmod(t_ns, NANOSECONDS_PER_SECOND)


def join_ns(sec: int, nanosec: int) -> int:
    """(sec, nanosec) of builtin_interfaces/Time as a stamp in ns."""
    return sec * NANOSECONDS_PER_SECOND + nanosec


# --- dynamics ------------------------------------------------------------------------------
# The integrator and the sensors run every step: their arithmetic is on Python floats (numpy
# costs ~0.3 µs per call on 3- and 4-vectors, more than the arithmetic). The array functions
# below are thin wrappers of the same float kernels, so each equation exists once.


def _rotated(qx: float, qy: float, qz: float, qw: float, vx: float, vy: float, vz: float
             ) -> vec3.Vec3:
    """v + w t + u × t with t = 2 u × v, u = (qx, qy, qz), w = qw: R(q) v for a unit q
    (pass -qw for R(q)ᵀ v)."""
    tx, ty, tz = 2.0 * (qy * vz - qz * vy), 2.0 * (qz * vx - qx * vz), 2.0 * (qx * vy - qy * vx)
    return (vx + qw * tx + (qy * tz - qz * ty), vy + qw * ty + (qz * tx - qx * tz),
            vz + qw * tz + (qx * ty - qy * tx))


def rotate(quaternion: vec3.Vector, vector: vec3.Vector) -> np.ndarray:
    """R(q) v for a unit quaternion (x, y, z, w): body vector -> world vector."""
    qx, qy, qz, qw = (float(c) for c in quaternion)
    return np.array(_rotated(qx, qy, qz, qw, *vec3.xyz(vector)))


def rotate_inverse(quaternion: vec3.Vector, vector: vec3.Vector) -> np.ndarray:
    """R(q)ᵀ v: world vector -> body vector."""
    qx, qy, qz, qw = (float(c) for c in quaternion)
    return np.array(_rotated(qx, qy, qz, -qw, *vec3.xyz(vector)))


def _quaternion_rate(qx: float, qy: float, qz: float, qw: float, wx: float, wy: float,
                     wz: float) -> tuple[float, float, float, float]:
    """q̇ = ½ q ⊗ (ω, 0) for q = (x, y, z, w) body→world, ω in body (rad/s)."""
    return (0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy + qz * wx - qx * wz),
            0.5 * (qw * wz + qx * wy - qy * wx),
            -0.5 * (qx * wx + qy * wy + qz * wz))


def _euler_rate(wx: float, wy: float, wz: float, j: vec3.Rows, j_inv: vec3.Rows, mx: float,
                my: float, mz: float) -> vec3.Vec3:
    """ω̇ = J⁻¹(M - ω × Jω) in body (rad/s²); ``j``, ``j_inv`` row-major 9-tuples."""
    hx = j[0] * wx + j[1] * wy + j[2] * wz
    hy = j[3] * wx + j[4] * wy + j[5] * wz
    hz = j[6] * wx + j[7] * wy + j[8] * wz
    rx = mx - (wy * hz - wz * hy)
    ry = my - (wz * hx - wx * hz)
    rz = mz - (wx * hy - wy * hx)
    return (j_inv[0] * rx + j_inv[1] * ry + j_inv[2] * rz,
            j_inv[3] * rx + j_inv[4] * ry + j_inv[5] * rz,
            j_inv[6] * rx + j_inv[7] * ry + j_inv[8] * rz)


def quaternion_rate(quaternion: vec3.Vector, omega_body: vec3.Vector) -> np.ndarray:
    """q̇ = ½ q ⊗ (ω, 0) for q = (x, y, z, w) body→world and ω in body (rad/s)."""
    qx, qy, qz, qw = (float(c) for c in quaternion)
    return np.array(_quaternion_rate(qx, qy, qz, qw, *vec3.xyz(omega_body)))


def angular_acceleration(params: RigidBodyParams, omega_body: vec3.Vector,
                         torque_body: vec3.Vector) -> np.ndarray:
    """ω̇ = J⁻¹(M - ω × Jω) in body (rad/s²)."""
    return np.array(_euler_rate(*vec3.xyz(omega_body), params.inertia_flat,
                                params.inertia_inverse_flat, *vec3.xyz(torque_body)))


def _rotation_rate(x: Rotational, j: vec3.Rows, j_inv: vec3.Rows, mx: float, my: float,
                   mz: float) -> Rotational:
    """(q̇, ω̇) as 7 floats of x = (q, ω) (7 floats)."""
    qx, qy, qz, qw, wx, wy, wz = x
    return (_quaternion_rate(qx, qy, qz, qw, wx, wy, wz)
            + _euler_rate(wx, wy, wz, j, j_inv, mx, my, mz))


def _advanced(x: Rotational, h: float, k: Rotational) -> Rotational:
    """x + h k on 7 floats (an RK4 stage's argument)."""
    return (x[0] + h * k[0], x[1] + h * k[1], x[2] + h * k[2], x[3] + h * k[3],
            x[4] + h * k[4], x[5] + h * k[5], x[6] + h * k[6])


def _rk4_sum(x: Rotational, k1: Rotational, k2: Rotational,
             k3: Rotational, k4: Rotational, h: float) -> Rotational:
    """x + h (k1 + 2 (k2 + k3) + k4) on 7 floats (h = dt/6)."""
    return (x[0] + h * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            x[1] + h * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            x[2] + h * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            x[3] + h * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
            x[4] + h * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
            x[5] + h * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            x[6] + h * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]))


def step(state: RigidBodyState, params: RigidBodyParams, force_world: vec3.Vec3,
         torque_body: vec3.Vec3, dt: float) -> RigidBodyState:
    """Advance by dt (s) under constant force (N, world) and torque (N·m, body): one RK4 step.

    Translation: the RK4 stages reproduce p + v dt + ½ a dt², v + a dt exactly (a = F/m), so
    that closed form is used. Rotation: RK4 on (q, ω), then q is renormalised.
    """
    mass = params.mass
    fx, fy, fz = force_world
    ax, ay, az = fx / mass, fy / mass, fz / mass
    px, py, pz = state.position
    vx, vy, vz = state.velocity
    half_dt_sq = 0.5 * dt * dt
    position: vec3.Vec3 = (px + dt * vx + half_dt_sq * ax, py + dt * vy + half_dt_sq * ay,
                           pz + dt * vz + half_dt_sq * az)
    velocity: vec3.Vec3 = (vx + dt * ax, vy + dt * ay, vz + dt * az)

    mx, my, mz = torque_body
    qx, qy, qz, qw = state.quaternion
    wx, wy, wz = state.angular_velocity
    x0: Rotational = (qx, qy, qz, qw, wx, wy, wz)
    # With ω = 0 and M = 0 every stage's rate is zero and (q, ω) stays as it is (Q1: no
    # attitude controller); otherwise the four stages.
    if not (wx == wy == wz == 0.0 and mx == my == mz == 0.0):
        j, j_inv = params.inertia_flat, params.inertia_inverse_flat
        half = 0.5 * dt
        k1 = _rotation_rate(x0, j, j_inv, mx, my, mz)
        k2 = _rotation_rate(_advanced(x0, half, k1), j, j_inv, mx, my, mz)
        k3 = _rotation_rate(_advanced(x0, half, k2), j, j_inv, mx, my, mz)
        k4 = _rotation_rate(_advanced(x0, dt, k3), j, j_inv, mx, my, mz)
        qx, qy, qz, qw, wx, wy, wz = _rk4_sum(x0, k1, k2, k3, k4, dt / 6.0)
    # x*x, not x**2: float ** raises OverflowError where * gives inf
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    return RigidBodyState(position, velocity,
                          (qx / norm, qy / norm, qz / norm, qw / norm), (wx, wy, wz))


def measure(state: RigidBodyState) -> Measurement:
    """What plant/pose and plant/twist carry for this state (angular velocity R ω in world).
    The state's tuples are immutable: shared, not copied."""
    qx, qy, qz, qw = state.quaternion
    wx, wy, wz = state.angular_velocity
    return Measurement(state.position, state.quaternion, state.velocity,
                       _rotated(qx, qy, qz, qw, wx, wy, wz))


def body_twist(state: RigidBodyState) -> tuple[vec3.Vec3, vec3.Vec3]:
    """(linear velocity Rᵀ v, angular velocity ω), both in the body frame (m/s, rad/s):
    what nav_msgs/Odometry's twist carries (it is expressed in ``child_frame_id``)."""
    qx, qy, qz, qw = state.quaternion
    vx, vy, vz = state.velocity
    return _rotated(qx, qy, qz, -qw, vx, vy, vz), state.angular_velocity


def _floats(values, size: int) -> tuple[float, ...]:
    """``size`` values of an array-like as a tuple of Python floats (float64 first, as an
    array of them would hold)."""
    return tuple(np.array(values, dtype=float).reshape(size).tolist())


def make_state(position, velocity, quaternion, angular_velocity_body) -> RigidBodyState:
    """A state from array-likes (as float tuples; quaternion normalised, must be non-zero)."""
    q = np.array(quaternion, dtype=float).reshape(4)
    norm = float(np.sqrt(q @ q))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError("quaternion must be finite and non-zero")
    return RigidBodyState(
        position=cast(vec3.Vec3, _floats(position, 3)),
        velocity=cast(vec3.Vec3, _floats(velocity, 3)),
        quaternion=cast(vec3.Quat, _floats(q / norm, 4)),
        angular_velocity=cast(vec3.Vec3, _floats(angular_velocity_body, 3)),
    )
