"""SO(3) helpers and the Q2/Q3 attitude laws: the seed's matrices, conversions against scipy,
analytic rates against central differences, and closed-loop behaviour under Euler's
equations with the seed's R_init, J = 1.7 I and gains."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from trajstab_ros.core.attitude import (
    Q2AttitudeGains,
    Q3AttitudeGains,
    geodesic_angle,
    hat,
    inertia_matrix,
    matrix_to_quat,
    matrix_to_rotvec,
    q2_rotation_error,
    q2_torque,
    q3_desired_rate,
    q3_torque,
    quat_to_matrix,
    quat_to_rotvec,
    right_jacobian_inverse,
    rotvec_to_matrix,
    rotvec_to_quat,
    vee,
    vee_seed,
)

RNG_SEED = 20240505
INERTIA = 1.7 * np.eye(3)
N_INIT = np.array([0.0, 1.0, 0.0])
N_DES = np.ones(3) / math.sqrt(3.0)
R_INIT = rotvec_to_matrix(N_INIT)
R_DES = rotvec_to_matrix(N_DES)
STEP = 1e-6


def random_rotvecs(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    """Random Euler vectors with angles spread over (0, π), plus tiny and near-π ones."""
    vectors = []
    for angle in [*rng.uniform(0.0, math.pi, count), 1e-9, 3e-5, 2e-3, math.pi - 1e-4,
                  math.pi - 5e-3]:
        axis = rng.normal(size=3)
        vectors.append(axis / np.linalg.norm(axis) * angle)
    return vectors


# --------------------------------------------------------------------------- helpers


def test_the_seeds_rotation_matrices() -> None:
    np.testing.assert_allclose(R_INIT, [[0.5403, 0.0, 0.8415], [0.0, 1.0, 0.0],
                                        [-0.8415, 0.0, 0.5403]], atol=5e-5)
    np.testing.assert_allclose(R_DES, [[0.6935, -0.3326, 0.6391], [0.6391, 0.6935, -0.3326],
                                       [-0.3326, 0.6391, 0.6935]], atol=5e-5)


def test_hat_vee_and_the_seeds_vee() -> None:
    rng = np.random.default_rng(RNG_SEED)
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(hat(a) @ b, np.cross(a, b))
    np.testing.assert_allclose(vee(hat(a)), a)
    np.testing.assert_allclose(vee_seed(hat(a)), -a)
    m = np.arange(9.0).reshape(3, 3)
    np.testing.assert_array_equal(vee_seed(m), [m[1, 2], m[2, 0], m[0, 1]])  # [A23, A31, A12]


def test_conversions_agree_with_scipy_and_round_trip() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for n in random_rotvecs(rng, 20):
        reference = Rotation.from_rotvec(n)
        matrix = rotvec_to_matrix(n)
        np.testing.assert_allclose(matrix, reference.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(matrix_to_rotvec(matrix), n, atol=1e-9)
        quat = rotvec_to_quat(n)
        expected_quat = reference.as_quat()
        expected_quat *= np.sign(expected_quat[3]) or 1.0
        np.testing.assert_allclose(quat, expected_quat, atol=1e-12)
        np.testing.assert_allclose(matrix_to_quat(matrix), expected_quat, atol=1e-9)
        np.testing.assert_allclose(quat_to_matrix(quat), matrix, atol=1e-12)
        np.testing.assert_allclose(quat_to_rotvec(quat), n, atol=1e-9)
        np.testing.assert_allclose(quat_to_rotvec(-3.0 * quat), n, atol=1e-9)  # sign, scale


def test_bad_quaternions_raise() -> None:
    for quat in ([0.0, 0.0, 0.0, 0.0], [math.nan, 0.0, 0.0, 1.0]):
        with pytest.raises(ValueError, match="zero or not finite"):
            quat_to_matrix(quat)
        with pytest.raises(ValueError, match="zero or not finite"):
            quat_to_rotvec(np.array(quat))


def test_geodesic_angle() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for n in random_rotvecs(rng, 10):
        base = rotvec_to_matrix(rng.normal(size=3))
        assert geodesic_angle(base, base @ rotvec_to_matrix(n)) == pytest.approx(
            np.linalg.norm(n), abs=1e-9)
    assert geodesic_angle(R_INIT, R_DES) == pytest.approx(
        Rotation.from_matrix(R_INIT.T @ R_DES).magnitude())


def test_right_jacobian_inverse_is_the_rate_of_the_log() -> None:
    """For R(t) = R exp(S(ω t)): d/dt log(R(t)) = J_r⁻¹(n) ω."""
    rng = np.random.default_rng(RNG_SEED)
    for angle in (1e-6, 5e-4, 0.3, 1.0, 2.0, 3.0):
        axis = rng.normal(size=3)
        n = axis / np.linalg.norm(axis) * angle
        omega = rng.normal(size=3)
        base = rotvec_to_matrix(n)
        numeric = (matrix_to_rotvec(base @ rotvec_to_matrix(STEP * omega))
                   - matrix_to_rotvec(base @ rotvec_to_matrix(-STEP * omega))) / (2 * STEP)
        np.testing.assert_allclose(right_jacobian_inverse(n) @ omega, numeric, rtol=1e-6,
                                   atol=1e-8)


def test_inertia_shapes() -> None:
    np.testing.assert_array_equal(inertia_matrix([1.0, 2.0, 3.0]), np.diag([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(inertia_matrix(np.arange(9.0)),
                                  np.arange(9.0).reshape(3, 3))
    with pytest.raises(ValueError, match="3, 9 or 3x3"):
        inertia_matrix([1.0, 2.0])


# --------------------------------------------------------------------------- closed loop


def simulate(torque, start: np.ndarray, duration: float, omega0=(0.0, 0.0, 0.0)):
    """Euler's equations J ω̇ = M - ω×Jω and Ṙ = R S(ω_b) (body frame), tight tolerances."""
    def rhs(_t, state):
        rotation, omega = state[:9].reshape(3, 3), state[9:]
        moment = torque(rotation, omega)
        omega_dot = np.linalg.solve(INERTIA, moment - np.cross(omega, INERTIA @ omega))
        return np.concatenate([(rotation @ hat(omega)).ravel(), omega_dot])

    state0 = np.concatenate([start.ravel(), omega0])
    sol = solve_ivp(rhs, (0.0, duration), state0, method="DOP853", rtol=1e-10, atol=1e-12,
                    dense_output=True)
    assert sol.success
    return lambda t: sol.sol(t)[:9].reshape(3, 3)


def test_q2_error_is_minus_the_sine_of_the_body_frame_correction() -> None:
    """R_δ = Rᵀ R_des = exp(S(ε)) ⇒ e_r = ½(R_δ - R_δᵀ)^∨ (seed vee) = -sin‖ε‖ ε/‖ε‖."""
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(5):
        correction = rng.normal(size=3)
        correction *= rng.uniform(0.1, 3.0) / np.linalg.norm(correction)
        rotation = R_DES @ rotvec_to_matrix(-correction)
        angle = np.linalg.norm(correction)
        np.testing.assert_allclose(q2_rotation_error(rotation, R_DES),
                                   -math.sin(angle) * correction / angle, atol=1e-12)


def test_q2_torque_formula() -> None:
    omega = np.array([0.3, -0.2, 0.5])
    inertia = np.diag([1.0, 2.0, 3.0])
    command = q2_torque(inertia, R_INIT, omega, R_DES, Q2AttitudeGains(k_r=50, k_omega=20))
    expected = (np.cross(omega, inertia @ omega) - 20 * omega
                - 50 * q2_rotation_error(R_INIT, R_DES))
    np.testing.assert_allclose(command.torque, expected)
    assert command.angle_error == pytest.approx(geodesic_angle(R_INIT, R_DES))
    assert not command.singular


def test_q2_converges_from_the_seeds_r_init_to_r_des_at_the_linear_rate() -> None:
    gains = Q2AttitudeGains(k_r=50.0, k_omega=20.0)
    rotation_at = simulate(lambda r, w: q2_torque(INERTIA, r, w, R_DES, gains).torque,
                           R_INIT, 6.0)
    assert geodesic_angle(rotation_at(0.0), R_DES) == pytest.approx(0.8889, abs=1e-4)
    assert geodesic_angle(rotation_at(6.0), R_DES) < 1e-6
    # Linearisation 1.7 s² + 20 s + 50: slowest pole (-20 + √(400 - 340))/3.4.
    slowest = (-20.0 + math.sqrt(400.0 - 4 * 1.7 * 50.0)) / (2 * 1.7)
    ratio = geodesic_angle(rotation_at(4.0), R_DES) / geodesic_angle(rotation_at(3.0), R_DES)
    assert ratio == pytest.approx(math.exp(slowest), rel=1e-2)


def test_q2_with_r_alpha_read_as_body_to_world_does_not_reach_r_des() -> None:
    """The other reading, R_δ = R R_desᵀ (world-frame error applied as a body torque), makes
    R_des unstable: from R_init the body ends at the attitude opposite R_des (angle π)."""
    def wrong_reading(rotation, omega):
        error_rotation = rotation @ R_DES.T
        e_r = 0.5 * vee_seed(error_rotation - error_rotation.T)
        return np.cross(omega, INERTIA @ omega) - 20.0 * omega - 50.0 * e_r

    rotation_at = simulate(wrong_reading, R_INIT, 10.0)
    assert geodesic_angle(rotation_at(10.0), R_DES) > 3.0
    assert geodesic_angle(rotation_at(10.0), R_DES) > geodesic_angle(R_INIT, R_DES) + 2.0


def test_q3_desired_rate_derivative_matches_central_differences() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for n in random_rotvecs(rng, 6)[:-2]:  # away from π, where the log map jumps
        omega = rng.normal(size=3)
        base = rotvec_to_matrix(n)
        _, rate = q3_desired_rate(n, N_DES, 3.0, omega)

        def desired(h, base=base, omega=omega):
            n_h = matrix_to_rotvec(base @ rotvec_to_matrix(h * omega))
            return q3_desired_rate(n_h, N_DES, 3.0, omega)[0]

        numeric = (desired(STEP) - desired(-STEP)) / (2 * STEP)
        np.testing.assert_allclose(rate, numeric, rtol=1e-6, atol=1e-8)


def test_q3_desired_rate_is_the_seeds_expression() -> None:
    """ω_d = -S(n_c) n k_w (1 - nᵀn_c) with the seed's listing S(a) = [[0, a3, -a2], ...]."""
    rng = np.random.default_rng(RNG_SEED)
    n, n_c = rng.normal(size=3), rng.normal(size=3)
    seed_s = np.array([[0, n_c[2], -n_c[1]], [-n_c[2], 0, n_c[0]], [n_c[1], -n_c[0], 0]])
    omega_d, _ = q3_desired_rate(n, n_c, 3.0, np.zeros(3))
    np.testing.assert_allclose(omega_d, -seed_s @ n * 3.0 * (1 - n @ n_c))


def test_q3_torque_formula_and_error() -> None:
    omega = np.array([0.3, -0.2, 0.5])
    inertia = np.diag([1.0, 2.0, 3.0])
    gains = Q3AttitudeGains(k_w=3.0, k_omega=10.0)
    command = q3_torque(inertia, R_INIT, omega, N_DES, gains)
    omega_d, omega_d_dot = q3_desired_rate(N_INIT, N_DES, 3.0, omega)
    expected = (np.cross(omega, inertia @ omega) + inertia @ omega_d_dot
                - 10.0 * (omega - omega_d))
    np.testing.assert_allclose(command.torque, expected, atol=1e-12)
    np.testing.assert_allclose(command.error, [1 - N_INIT @ N_DES, 0.0, 0.0], atol=1e-12)
    assert command.angle_error == pytest.approx(geodesic_angle(R_INIT, R_DES))


def test_q3_error_decreases_monotonically_from_r_init_and_the_other_sign_diverges() -> None:
    gains = Q3AttitudeGains(k_w=3.0, k_omega=10.0)
    times = np.linspace(0.0, 20.0, 201)
    rotation_at = simulate(lambda r, w: q3_torque(INERTIA, r, w, N_DES, gains).torque,
                           R_INIT, 20.0)
    angles = np.array([geodesic_angle(rotation_at(t), R_DES) for t in times])
    assert np.all(np.diff(angles) < 0.0)
    assert angles[-1] < 0.2 * angles[0]
    # S(a) = hat(a) (S(a)b = a × b) is the same law with k_w negated: it turns away.
    flipped = Q3AttitudeGains(k_w=-3.0, k_omega=10.0)
    rotation_at = simulate(lambda r, w: q3_torque(INERTIA, r, w, N_DES, flipped).torque,
                           R_INIT, 5.0)
    assert geodesic_angle(rotation_at(5.0), R_DES) > angles[0] + 1.0


def test_q3_ideal_kinematics_follow_the_derived_cubic_law() -> None:
    """With ω_b = ω_d exactly, ṅ = J_r⁻¹(n) ω_d keeps ‖n‖ and, for ‖n‖ = ‖n_c‖ = 1, the angle β
    between n and n_c obeys β̇ = -½ k_w (1 - cos β) sin β ≈ -k_w β³/4: very slow at the end."""
    k_w = 3.0

    def kinematics(_t, n):
        omega_d, _ = q3_desired_rate(n, N_DES, k_w, np.zeros(3))
        return right_jacobian_inverse(n) @ omega_d

    def angle_to_target(n):
        return math.acos(np.clip(n @ N_DES / np.linalg.norm(n), -1.0, 1.0))

    # Start at β0 = 0.6 on the unit sphere, rotated away from n_c about an arbitrary normal.
    normal = np.cross(N_DES, [1.0, 0.0, 0.0])
    n0 = Rotation.from_rotvec(0.6 * normal / np.linalg.norm(normal)).apply(N_DES)
    duration = 60.0
    sol = solve_ivp(kinematics, (0.0, duration), n0, method="DOP853", rtol=1e-11,
                    atol=1e-13, dense_output=True)
    law = solve_ivp(lambda _t, b: -0.5 * k_w * (1 - np.cos(b)) * np.sin(b), (0.0, duration),
                    [0.6], method="DOP853", rtol=1e-11, atol=1e-13, dense_output=True)
    for t in (5.0, 20.0, 60.0):
        n = sol.sol(t)
        assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-9)
        assert angle_to_target(n) == pytest.approx(law.sol(t)[0], rel=1e-6)
    # Asymptotically β⁻² grows at k_w/2 per second.
    slope = (angle_to_target(sol.sol(60.0)) ** -2 - angle_to_target(sol.sol(40.0)) ** -2) / 20
    assert slope == pytest.approx(k_w / 2, rel=0.02)


# --------------------------------------------------------------------------- robustness


def test_attitude_laws_are_finite_at_pi_and_for_bad_input() -> None:
    near_pi = rotvec_to_matrix(np.array([0.0, 0.0, math.pi - 1e-7]))
    at_pi = np.diag([1.0, -1.0, -1.0])
    omega = np.array([0.1, 0.2, 0.3])
    for rotation in (near_pi, at_pi):
        command = q3_torque(INERTIA, rotation, omega, N_DES, Q3AttitudeGains())
        assert command.singular
        assert np.isfinite(command.torque).all() and math.isfinite(command.angle_error)
        command = q2_torque(INERTIA, rotation, omega, np.eye(3), Q2AttitudeGains())
        assert command.singular  # π from the target: e_r = 0, no restoring torque
        assert np.isfinite(command.torque).all()
    assert not q2_torque(INERTIA, R_INIT, omega, R_DES, Q2AttitudeGains()).singular
    bad = np.full((3, 3), math.nan)
    for command in (q2_torque(INERTIA, bad, omega, R_DES, Q2AttitudeGains()),
                    q3_torque(INERTIA, R_INIT, np.array([math.inf, 0, 0]), N_DES,
                              Q3AttitudeGains())):
        assert command.singular and not np.any(command.torque)


@pytest.mark.parametrize("law", ["q2", "q3"])
@pytest.mark.parametrize("target", [(1 / math.sqrt(3),) * 3, (0.3, -2.0, 1.1), (0.0, 0.0, 0.0)])
def test_the_parameters_target_and_a_setpoint_of_it_give_the_same_torque_bit_for_bit(
        law: str, target: tuple[float, float, float]) -> None:
    """`trajstab run` publishes the parameter's target on attitude/setpoint; whether that
    setpoint or the parameter is in force when a state arrives must not change one bit of
    the torque (the setpoint raced the first state, and a run was not reproducible)."""
    from trajstab_ros.contract import codec
    from trajstab_ros.contract.topics import ATTITUDE_SETPOINT
    from trajstab_ros.core.config import attitude_config_from_parameters
    from trajstab_ros.core.controllers import attitude_command
    from trajstab_ros.core.plant import make_state, measure

    cfg = attitude_config_from_parameters({"law": law, "target_rotvec": list(target)})
    decoded = codec.decode(ATTITUDE_SETPOINT, codec.attitude_setpoint_to_cdr(
        rotvec_to_quat(np.array(target)), 0, "world"))
    from_setpoint = quat_to_matrix(codec.checked_quaternion(decoded.values, "quaternion"))
    rng = np.random.default_rng(7)
    for _ in range(20):
        m = measure(make_state(rng.normal(size=3), rng.normal(size=3), rng.normal(size=4),
                               rng.normal(size=3)))
        by_parameter = attitude_command(cfg, m)
        by_setpoint = attitude_command(cfg, m, from_setpoint)
        assert np.asarray(by_parameter.torque).tobytes() == \
            np.asarray(by_setpoint.torque).tobytes()
        assert by_parameter.angle_error == by_setpoint.angle_error
