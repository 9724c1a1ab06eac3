"""Guidance laws Q1-Q3: the seed's closed forms, analytic derivatives against central
differences, facts derived from the laws checked by integrating the closed loop, and
bounded commands at singular points."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from trajstab_ros.core.guidance import (
    FieldGains,
    PassivityGains,
    TaskSpaceGains,
    curve_frame,
    field_setpoint,
    passivity_setpoint,
    saturate_velocity,
    task_space_setpoint,
    translational_force,
)
from trajstab_ros.core.paths import (
    Circle,
    Cylinder,
    Expression,
    Line,
    PlanarPath,
    Plane,
    SpaceCurve,
    Sphere,
)

RNG_SEED = 20240504
STEP = 1e-6
THETA = math.pi / 4

PHI1 = PlanarPath("phi1", Circle((-7.0, -5.0), 2.5))
PHI2 = PlanarPath("phi2", Line(math.pi / 3, 1.4))
PHI3 = PlanarPath("phi3", Circle((10.0, 10.0), 6.0))
ELLIPSE = SpaceCurve("q2", Cylinder((0.0, 0.0), 20.0), Plane((0.0, 1.0, 1.0), -10.0))


def planar(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], q[1], 0.0])


def seed_jacobian(q: np.ndarray) -> np.ndarray:
    """The seed's J(q) for the Q2/Q3 curve, typed from its matrix."""
    x, y, _ = q
    a, b = math.sqrt(2 * x * x + y * y), math.sqrt(x * x + y * y)
    return np.array([[y / a, -x / a, x / a], [x / b, y / b, 0.0],
                     [0.0, 1 / math.sqrt(2), 1 / math.sqrt(2)]])


def along(f, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
    """Central difference of f along the velocity: d/dt f(q(t)) at q̇."""
    return (np.asarray(f(q + STEP * q_dot)) - np.asarray(f(q - STEP * q_dot))) / (2 * STEP)


# --------------------------------------------------------------------------- Q1


def test_us2_of_the_seed_line_is_constant() -> None:
    rng = np.random.default_rng(RNG_SEED)
    gains = FieldGains(speed=2.0, k_e=0.0, theta=THETA)
    for _ in range(5):
        sp = field_setpoint(PHI2, planar(rng.uniform(-20, 20, 2)), np.zeros(3), gains)
        np.testing.assert_allclose(sp.velocity, [1.9319, 0.5176, 0.0], atol=5e-5)


def test_us1_and_us3_equal_the_seeds_closed_forms() -> None:
    rng = np.random.default_rng(RNG_SEED)
    gains = FieldGains(speed=2.0, k_e=0.0, theta=THETA)
    for _ in range(10):
        x, y = rng.uniform(-20, 20, 2)
        us1 = -math.sqrt(2) / (2 * (x * x + 14 * x + y * y + 10 * y + 74)) * np.array(
            [x - y + 2, x + y + 12, 0.0])
        us3 = -math.sqrt(2) / (2 * (x * x - 20 * x + y * y - 20 * y + 200)) * np.array(
            [x - y, x + y - 20, 0.0])
        q = np.array([x, y, 0.0])
        np.testing.assert_allclose(field_setpoint(PHI1, q, np.zeros(3), gains).velocity, us1,
                                   rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(field_setpoint(PHI3, q, np.zeros(3), gains).velocity, us3,
                                   rtol=1e-12, atol=1e-14)


def test_ue_is_the_seeds_field_term() -> None:
    rng = np.random.default_rng(RNG_SEED)
    gains = FieldGains(speed=0.0, k_e=10.0)
    for _ in range(5):
        x, y = rng.uniform(-20, 20, 2)
        phi = (x + 7) ** 2 + (y + 5) ** 2 - 6.25
        expected = -10.0 * phi * np.array([2 * (x + 7), 2 * (y + 5), 0.0])
        sp = field_setpoint(PHI1, np.array([x, y, 0.0]), np.zeros(3), gains)
        np.testing.assert_allclose(sp.velocity, expected, rtol=1e-12)
        assert sp.phi1 == pytest.approx(phi) and sp.phi2 == 0.0


def test_j_us_is_the_rotated_speed_command() -> None:
    """J is a scaled rotation, so it commutes with R(θ): J u_s = R(θ) [ṡ_d, 0]ᵀ; the tangent
    rate of u_s is ṡ_d cos θ and its normal rate ∇φ·u_s = -ṡ_d sin θ everywhere."""
    rng = np.random.default_rng(RNG_SEED)
    speed = 2.0
    gains = FieldGains(speed=speed, k_e=0.0, theta=THETA)
    for path in (PHI1, PHI2, PHI3):
        for _ in range(5):
            q = rng.uniform(-20, 20, 2)
            g = path.phi.gradient(q)
            u_s = field_setpoint(path, planar(q), np.zeros(3), gains).velocity[:2]
            assert np.array([g[1], -g[0]]) @ u_s == pytest.approx(speed * math.cos(THETA))
            assert g @ u_s == pytest.approx(-speed * math.sin(THETA))


@pytest.mark.parametrize("options", [
    {},
    {"normalized": True},
    {"max_speed": 1.0},
    {"normalized": True, "max_speed": 3.0},
], ids=["seed", "normalized", "saturated", "normalized+saturated"])
def test_field_acceleration_is_the_time_derivative_of_the_field(options) -> None:
    rng = np.random.default_rng(RNG_SEED)
    gains = FieldGains(speed=2.0, k_e=10.0, theta=THETA, **options)
    paths = (PHI1, PHI2, PHI3,
             PlanarPath("e", Expression("sin(x) + y**3 / 10 - x*y / 5", 2, "e")))
    for path in paths:
        for _ in range(5):
            q, q_dot = planar(rng.uniform(-8, 8, 2)), planar(rng.normal(size=2))
            sp = field_setpoint(path, q, q_dot, gains)
            assert not sp.singular
            expected = along(lambda p, path=path, q_dot=q_dot:
                             field_setpoint(path, p, q_dot, gains).velocity,
                             q, q_dot)
            np.testing.assert_allclose(sp.acceleration, expected, rtol=1e-6,
                                       atol=1e-6 * (1 + np.abs(expected).max()))
            if gains.max_speed:
                assert np.linalg.norm(sp.velocity) <= gains.max_speed * (1 + 1e-12)


def _flow(path: PlanarPath, gains: FieldGains, start, duration: float):
    """Integrate the kinematic flow q̇ = v̄(q)."""
    def rhs(_t, q):
        return field_setpoint(path, planar(q), np.zeros(3), gains).velocity[:2]
    return solve_ivp(rhs, (0.0, duration), start, method="LSODA", rtol=1e-10, atol=1e-12)


def test_flow_on_the_line_settles_at_the_predicted_offset() -> None:
    """φ̇ = ∇φ·v̄ = -ṡ_d sin θ - k_e ‖∇φ‖² φ, so φ* = -ṡ_d sin θ/(k_e‖∇φ‖²) = -0.1414 on the
    seed's line at ṡ_d = 2, and ṡ = τ·q̇ → ṡ_d cos θ (speed_error ṡ_d(1 - cos θ))."""
    speed, k_e = 2.0, 10.0
    gains = FieldGains(speed=speed, k_e=k_e, theta=THETA)
    end = _flow(PHI2, gains, [3.0, -4.0], 5.0).y[:, -1]
    q = planar(end)
    sp = field_setpoint(PHI2, q, field_setpoint(PHI2, q, np.zeros(3), gains).velocity, gains)
    predicted = -speed * math.sin(THETA) / k_e
    assert predicted == pytest.approx(-0.1414, abs=5e-5)
    assert sp.phi1 == pytest.approx(predicted, rel=1e-6)
    assert sp.speed_error == pytest.approx(speed * (1 - math.cos(THETA)), rel=1e-6)


def test_flow_on_a_circle_settles_where_the_offset_equation_holds() -> None:
    """On a circle ‖∇φ‖² = 4(r² + φ): the offset solves 4 k_e φ (r² + φ) = -ṡ_d sin θ."""
    speed, k_e, radius = 2.0, 10.0, 6.0
    gains = FieldGains(speed=speed, k_e=k_e, theta=THETA)
    end = _flow(PHI3, gains, [17.0, 9.0], 3.0).y[:, -1]
    q = planar(end)
    sp = field_setpoint(PHI3, q, field_setpoint(PHI3, q, np.zeros(3), gains).velocity, gains)
    c = speed * math.sin(THETA) / (4 * k_e)
    predicted = (-radius ** 2 + math.sqrt(radius ** 4 - 4 * c)) / 2  # root near 0
    assert sp.phi1 == pytest.approx(predicted, rel=1e-6)
    assert sp.speed_error == pytest.approx(speed * (1 - math.cos(THETA)), rel=1e-6)


def test_flow_with_theta_zero_converges_to_the_path_at_the_desired_rate() -> None:
    gains = FieldGains(speed=2.0, k_e=10.0, theta=0.0)
    end = _flow(PHI1, gains, [-3.0, -2.0], 3.0).y[:, -1]
    q = planar(end)
    sp = field_setpoint(PHI1, q, field_setpoint(PHI1, q, np.zeros(3), gains).velocity, gains)
    assert abs(sp.phi1) < 1e-9
    assert abs(sp.speed_error) < 1e-8


def test_q1_velocity_error_decays_at_k_q_under_the_seeds_force() -> None:
    """With F = m(v̄̇ - k_q(q̇ - v̄)) and m q̈ = F, d/dt(q̇ - v̄) = -k_q(q̇ - v̄) exactly iff the
    acceleration output is the true time derivative of v̄ along the motion."""
    mass, k_q = 1.5, 7.0
    gains = FieldGains(speed=2.0, k_e=10.0, theta=THETA)

    def rhs(_t, state):
        q, q_dot = planar(state[:2]), planar(state[2:])
        sp = field_setpoint(PHI1, q, q_dot, gains)
        force = translational_force(mass, k_q, sp.velocity, sp.acceleration, q_dot)
        return np.concatenate([state[2:], np.asarray(force[:2]) / mass])

    start = np.array([-4.0, -6.0, 0.0, 0.0])
    sol = solve_ivp(rhs, (0.0, 1.0), start, method="LSODA", rtol=1e-11, atol=1e-12,
                    dense_output=True)

    def error(t):
        s = sol.sol(t)
        return s[2:] - field_setpoint(PHI1, planar(s[:2]), np.zeros(3), gains).velocity[:2]

    for t in (0.2, 0.5, 1.0):
        np.testing.assert_allclose(error(t), error(0.0) * math.exp(-k_q * t), rtol=1e-5,
                                   atol=1e-7 * np.abs(error(0.0)).max())


def test_saturation_keeps_direction_and_derivative_is_consistent() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(5):
        v, v_dot = rng.normal(size=3) * 5, rng.normal(size=3)
        limited, limited_rate = saturate_velocity(v, v_dot, 1.0)
        assert np.linalg.norm(limited) == pytest.approx(1.0)
        np.testing.assert_allclose(limited / np.linalg.norm(limited), v / np.linalg.norm(v))
        expected = along(lambda w, v_dot=v_dot: saturate_velocity(w, v_dot, 1.0)[0],
                         v, v_dot)
        np.testing.assert_allclose(limited_rate, expected, rtol=1e-6, atol=1e-9)
    small = np.array([0.1, 0.2, 0.0])
    assert saturate_velocity(small, small, 1.0)[0] is small
    assert saturate_velocity(small * 100, small, 0.0)[1] is small  # 0 = off


# --------------------------------------------------------------------------- Q2 / Q3


def test_task_space_jacobian_is_the_seeds_and_its_inverse_maps_e1_to_the_tangent() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(10):
        q, v = rng.uniform(-25, 25, 3), rng.normal(size=3)
        frame = curve_frame(ELLIPSE, q, v)
        np.testing.assert_allclose(frame.jacobian, seed_jacobian(q), atol=1e-14)
        inverse = np.linalg.inv(seed_jacobian(q))
        np.testing.assert_allclose(inverse[:, 0], frame.tangent, atol=1e-12)
        rhs = rng.normal(size=3)
        # solve works on float 3-tuples (Vec3; compiled, that is checked)
        np.testing.assert_allclose(frame.solve(tuple(rhs.tolist())), inverse @ rhs,
                                   rtol=1e-10, atol=1e-12)


def test_jacobian_rate_matches_central_differences() -> None:
    rng = np.random.default_rng(RNG_SEED)
    curves = (ELLIPSE,
              SpaceCurve("s", Sphere((1.0, 0.0, 0.0), 5.0), Cylinder((0.0, 1.0), 2.0)),
              SpaceCurve("e", Expression("x**2 + y*z - sin(z)", 3, "a"),
                         Expression("exp(x/4) + y - z**2/5", 3, "b")))
    for curve in curves:
        for _ in range(5):
            q, v = rng.uniform(-4, 4, 3), rng.normal(size=3)
            frame = curve_frame(curve, q, v)
            assert not frame.singular
            expected = along(lambda p, curve=curve, v=v: curve_frame(curve, p, v).jacobian,
                             q, v)
            np.testing.assert_allclose(frame.jacobian_rate, expected, rtol=1e-6, atol=1e-7)


def test_task_space_acceleration_solves_the_seeds_equation() -> None:
    """J a + J̇ q̇ = [K_s(ṡ_des - ṡ); -K_1e1 ė1 - K_2e1 e1; -K_1e2 ė2 - K_2e2 e2]."""
    rng = np.random.default_rng(RNG_SEED)
    gains = TaskSpaceGains()
    for _ in range(5):
        q, v = rng.uniform(-25, 25, 3), rng.normal(size=3) * 3
        x, y, z = q
        sp = task_space_setpoint(ELLIPSE, q, v, gains)
        jac = seed_jacobian(q)
        jac_rate = along(seed_jacobian, q, v)
        e1, e2 = x * x + y * y - 400, z + y - 10
        e1_dot, e2_dot = np.array([2 * x, 2 * y, 0]) @ v, np.array([0, 1, 1]) @ v
        s_dot = jac[0] @ v
        expected = [50 * (5 - s_dot), -e1_dot - 10 * e1, -e2_dot - 10 * e2]
        np.testing.assert_allclose(jac @ sp.acceleration + jac_rate @ v, expected,
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(sp.velocity, 5 * jac[0])
        assert (sp.phi1, sp.phi2) == (pytest.approx(e1), pytest.approx(e2))
        assert sp.speed_error == pytest.approx(5 - s_dot)


def test_q2_closed_loop_reaches_the_curve_at_the_desired_speed() -> None:
    """q̈ = a: d/dt ṡ = K_s(ṡ_des - ṡ) exactly, and both surface errors go to zero."""
    gains = TaskSpaceGains()

    def rhs(_t, state):
        sp = task_space_setpoint(ELLIPSE, state[:3], state[3:], gains)
        return np.concatenate([state[3:], sp.acceleration])

    start = np.array([19.0, 2.0, 9.0, 0.0, 0.0, 0.0])
    sol = solve_ivp(rhs, (0.0, 15.0), start, method="LSODA", rtol=1e-9, atol=1e-10,
                    dense_output=True)
    speed_error_0 = task_space_setpoint(ELLIPSE, start[:3], start[3:], gains).speed_error
    for t in (0.02, 0.05):
        s = sol.sol(t)
        got = task_space_setpoint(ELLIPSE, s[:3], s[3:], gains).speed_error
        assert got == pytest.approx(speed_error_0 * math.exp(-gains.k_s * t), rel=1e-4)
    final = task_space_setpoint(ELLIPSE, sol.y[:3, -1], sol.y[3:, -1], gains)
    assert abs(final.phi1) < 1e-3 and abs(final.phi2) < 1e-3
    assert abs(final.speed_error) < 1e-6


def test_passivity_field_is_the_seeds_u_phi_plus_speed_along_the_tangent() -> None:
    rng = np.random.default_rng(RNG_SEED)
    k_phi = (1.0, 2.0, 3.0)
    for _ in range(5):
        q = rng.uniform(-25, 25, 3)
        x, y, z = q
        u_phi = -np.array(k_phi) * np.array([2 * x * (x * x + y * y - 400),
                                             2 * y * (x * x + y * y - 400) + y + z - 10,
                                             y + z - 10])
        only_field = passivity_setpoint(ELLIPSE, q, np.zeros(3), PassivityGains(0.0, k_phi))
        np.testing.assert_allclose(only_field.velocity, u_phi, rtol=1e-12)
        full = passivity_setpoint(ELLIPSE, q, np.zeros(3), PassivityGains(1.5, k_phi))
        u_tau = np.linalg.inv(seed_jacobian(q)) @ np.array([1.5, 0.0, 0.0])
        np.testing.assert_allclose(full.velocity, u_tau + u_phi, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("max_speed", [0.0, 2.0])
def test_passivity_acceleration_is_the_time_derivative_of_v_d(max_speed: float) -> None:
    rng = np.random.default_rng(RNG_SEED)
    gains = PassivityGains(1.0, (1.0, 0.5, 2.0), max_speed)
    curves = (ELLIPSE,
              SpaceCurve("s", Sphere((0.0, 0.0, 0.0), 3.0), Plane((1.0, -1.0, 2.0), 0.5)),
              SpaceCurve("c", Plane((1.0, -1.0, 2.0), 0.5), Sphere((0.0, 0.0, 0.0), 3.0)),
              SpaceCurve("e", Expression("x*y + z**2 - 4", 3, "a"),
                         Expression("cos(x) + y*z", 3, "b")))
    for path in curves:
        for _ in range(5):
            q, v = rng.uniform(-4, 4, 3), rng.normal(size=3)
            sp = passivity_setpoint(path, q, v, gains)
            expected = along(lambda p, path=path, v=v:
                             passivity_setpoint(path, p, v, gains).velocity, q, v)
            np.testing.assert_allclose(sp.acceleration, expected, rtol=1e-6,
                                       atol=1e-6 * (1 + np.abs(expected).max()))


def test_q3_kinematic_flow_reaches_the_curve_at_the_desired_speed() -> None:
    gains = PassivityGains(1.0, (1.0, 1.0, 1.0))

    def rhs(_t, q):
        return passivity_setpoint(ELLIPSE, q, np.zeros(3), gains).velocity

    end = solve_ivp(rhs, (0.0, 10.0), [19.0, 2.0, 9.0], method="LSODA", rtol=1e-10,
                    atol=1e-12).y[:, -1]
    sp = passivity_setpoint(ELLIPSE, end, rhs(0, end), gains)
    assert abs(sp.phi1) < 1e-6 and abs(sp.phi2) < 1e-6
    assert abs(sp.speed_error) < 1e-6


def test_translational_force() -> None:
    force = translational_force(2.0, 7.0, np.array([1.0, 0.0, 0.0]),
                                np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(force, 2.0 * (np.array([0.0, 1.0, 0.0])
                                             - 7.0 * np.array([-1.0, 0.0, 1.0])))


# --------------------------------------------------------------------------- singularities

SPACE_CASES = [
    (ELLIPSE, [0.0, 0.0, 3.0]),  # ∇φ1 = 0 on the cylinder's axis: no normal, no tangent
    (SpaceCurve("tangent", Sphere((0.0, 0.0, 0.0), 1.0), Plane((0.0, 0.0, 1.0), -1.0)),
     [0.0, 0.0, 1.0]),  # the surfaces touch: ∇φ1 ∥ ∇φ2, J not invertible
    (SpaceCurve("tangent", Sphere((0.0, 0.0, 0.0), 1.0), Plane((0.0, 0.0, 1.0), -1.0)),
     [0.0, 0.0, 5.0]),
]


def _assert_bounded(sp, bound: float = 1e9) -> None:
    for value in (*sp.velocity, *sp.acceleration, sp.phi1, sp.phi2, sp.speed_error):
        assert math.isfinite(value) and abs(value) < bound, sp


@pytest.mark.parametrize(("curve", "point"), SPACE_CASES)
def test_space_singular_points_give_bounded_commands(curve, point) -> None:
    v = np.array([0.3, -0.2, 0.5])
    for law, gains in ((task_space_setpoint, TaskSpaceGains()),
                       (passivity_setpoint, PassivityGains())):
        sp = law(curve, np.array(point), v, gains)
        assert sp.singular
        _assert_bounded(sp)


def test_planar_singular_points_give_bounded_commands() -> None:
    saddle = PlanarPath("saddle", Expression("x**2 - y**2 - 1", 2, "saddle"))
    for path, point in ((PHI1, (-7.0, -5.0)), (PHI3, (10.0, 10.0)), (saddle, (0.0, 0.0))):
        for normalized in (False, True):
            gains = FieldGains(normalized=normalized)
            sp = field_setpoint(path, planar(point), np.array([0.4, -0.3, 0.0]), gains)
            assert sp.singular
            _assert_bounded(sp)


def test_non_finite_input_and_domain_errors_give_zero_singular_commands() -> None:
    log_path = PlanarPath("log", Expression("log(x) + y", 2, "log"))
    cases = [
        field_setpoint(PHI1, np.array([math.nan, 0.0, 0.0]), np.zeros(3), FieldGains()),
        field_setpoint(PHI1, np.zeros(3), np.array([math.inf, 0.0, 0.0]), FieldGains()),
        field_setpoint(log_path, np.array([-1.0, 0.0, 0.0]), np.zeros(3), FieldGains()),
        task_space_setpoint(ELLIPSE, np.array([0.0, math.nan, 0.0]), np.zeros(3),
                            TaskSpaceGains()),
        passivity_setpoint(ELLIPSE, np.zeros(3), np.array([0.0, 0.0, -math.inf]),
                           PassivityGains()),
    ]
    for sp in cases:
        assert sp.singular
        _assert_bounded(sp)
        assert not np.any(sp.velocity) and not np.any(sp.acceleration)


coordinate = st.floats(-30.0, 30.0, allow_nan=False)
near_zero = st.floats(-1e-5, 1e-5, allow_nan=False)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(x=st.one_of(coordinate, near_zero), y=st.one_of(coordinate, near_zero),
       z=coordinate, v=st.tuples(coordinate, coordinate, coordinate))
def test_every_law_is_finite_for_finite_input(x, y, z, v) -> None:
    velocity = np.array(v)
    for sp in (field_setpoint(PHI1, np.array([x - 7.0, y - 5.0, 0.0]), velocity,
                              FieldGains()),
               field_setpoint(PHI3, np.array([x + 10.0, y + 10.0, 0.0]), velocity,
                              FieldGains(normalized=True, max_speed=5.0)),
               task_space_setpoint(ELLIPSE, np.array([x, y, z]), velocity, TaskSpaceGains()),
               passivity_setpoint(ELLIPSE, np.array([x, y, z]), velocity, PassivityGains())):
        for value in (*sp.velocity, *sp.acceleration, sp.phi1, sp.phi2, sp.speed_error):
            assert math.isfinite(value)
