"""SO(3) helpers and the attitude laws (torques in the body frame, N·m).

Conventions: quaternions (x, y, z, w) and rotation matrices are body→world; angular
velocity ``omega_body`` is in the body frame (Euler's equations), topics carry it in world.
The seed's vee is A^∨ = [A23, A31, A12] (the negative of the usual vee).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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


# Helpers (names fixed, used by nodes and tests):
# hat(v) -> (3,3); vee(A) -> (3,) standard; vee_seed(A) -> [A23, A31, A12]
# rotvec_to_matrix(n), matrix_to_rotvec(R), quat_to_matrix(q_xyzw), matrix_to_quat(R) -> xyzw
# rotvec_to_quat(n), quat_to_rotvec(q), geodesic_angle(R_a, R_b) -> rad in [0, π]


def q2_torque(inertia: np.ndarray, rotation: np.ndarray, omega_body: np.ndarray,
              target_rotation: np.ndarray, gains: Q2AttitudeGains) -> AttitudeCommand:
    """Seed Q2 law with the reading under which it converges to the target (see module doc)."""
    raise NotImplementedError


def q3_torque(inertia: np.ndarray, rotation: np.ndarray, omega_body: np.ndarray,
              target_rotvec: np.ndarray, gains: Q3AttitudeGains) -> AttitudeCommand:
    """Seed Q3 passivity law, ω̇_d analytic."""
    raise NotImplementedError
