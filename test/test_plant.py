"""Rigid-body plant: ZOH step accuracy, invariants, measurement, time helpers."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from trajstab_ros.core import attitude, plant
from trajstab_ros.core.plant import RigidBodyParams, make_state

ASYMMETRIC = RigidBodyParams(2.3, np.array([[1.0, 0.1, 0.0], [0.1, 2.0, 0.2], [0.0, 0.2, 3.0]]))


def _vector(values) -> tuple[float, float, float]:
    """Three values as the float tuple the plant takes (what the command gates hand it)."""
    x, y, z = np.asarray(values, dtype=float).tolist()
    return (x, y, z)


def _run(state, params, force, torque, dt, n):
    force, torque = _vector(force), _vector(torque)
    for _ in range(n):
        state = plant.step(state, params, force, torque, dt)
    return state


def _exact_rotation(state, params, torque, duration):
    """(q, ω) after ``duration`` under constant body torque, by solve_ivp at rtol 1e-13."""
    def f(_t, x):
        q, w = x[:4], x[4:]
        return np.concatenate([plant.quaternion_rate(q, w),
                               plant.angular_acceleration(params, w, torque)])
    x0 = np.concatenate([state.quaternion, state.angular_velocity])
    sol = solve_ivp(f, (0.0, duration), x0, method="DOP853", rtol=1e-13, atol=1e-14)
    q = sol.y[:4, -1]
    return q / np.linalg.norm(q), sol.y[4:, -1]


def test_translation_is_exact_under_zero_order_hold():
    rng = np.random.default_rng(1)
    state = make_state(rng.normal(size=3), rng.normal(size=3), [0, 0, 0, 1], [0.3, -0.2, 0.5])
    force = rng.normal(size=3) * 10.0
    dt, n = 0.01, 250
    end = _run(state, ASYMMETRIC, force, np.zeros(3), dt, n)
    duration = dt * n
    a = force / ASYMMETRIC.mass
    position, velocity = np.asarray(state.position), np.asarray(state.velocity)
    expected_p = position + velocity * duration + 0.5 * a * duration**2
    np.testing.assert_allclose(end.position, expected_p, rtol=0, atol=1e-11)
    np.testing.assert_allclose(end.velocity, velocity + a * duration, rtol=0, atol=1e-12)


def test_rotation_error_is_fourth_order():
    state = make_state([0, 0, 0], [0, 0, 0], [0.1, -0.3, 0.2, 0.9], [1.5, -2.0, 3.0])
    torque = np.array([0.4, -0.7, 0.2])
    duration = 1.0
    q_exact, w_exact = _exact_rotation(state, ASYMMETRIC, torque, duration)
    errors = []
    for n in (50, 100, 200):
        end = _run(state, ASYMMETRIC, np.zeros(3), torque, duration / n, n)
        q = np.asarray(end.quaternion) * np.sign(end.quaternion @ q_exact)
        errors.append(np.linalg.norm(q - q_exact) + np.linalg.norm(end.angular_velocity - w_exact))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    # Halving dt divides a 4th-order global error by 2⁴ = 16.
    assert all(15.0 < r < 17.0 for r in ratios), (errors, ratios)


def test_quaternion_stays_unit():
    state = make_state([0, 0, 0], [0, 0, 0], [0, 0, 0, 1], [10.0, -7.0, 4.0])
    for _ in range(2000):
        state = plant.step(state, ASYMMETRIC, (0.0, 0.0, 0.0), (1.0, 2.0, -3.0), 0.005)
        assert abs(np.linalg.norm(state.quaternion) - 1.0) < 1e-15 * 4


def test_torque_free_motion_keeps_energy_and_world_angular_momentum():
    state = make_state([0, 0, 0], [0, 0, 0], [0.2, 0.1, -0.4, 0.8], [0.7, -2.5, 1.2])
    inertia = ASYMMETRIC.inertia

    def invariants(s):
        w = np.asarray(s.angular_velocity)
        energy = 0.5 * w @ inertia @ w
        momentum_world = plant.rotate(s.quaternion, inertia @ w)
        return energy, momentum_world

    e0, h0 = invariants(state)
    end = _run(state, ASYMMETRIC, np.zeros(3), np.zeros(3), 0.001, 5000)
    e1, h1 = invariants(end)
    assert abs(e1 - e0) / e0 < 1e-10
    assert np.linalg.norm(h1 - h0) / np.linalg.norm(h0) < 1e-10
    # and the body really tumbled (not a trivial rotation about a principal axis)
    assert np.linalg.norm(np.subtract(end.angular_velocity, state.angular_velocity)) > 0.1


def test_measure_gives_world_angular_velocity():
    q = np.array([0.3, -0.1, 0.5, 0.8])
    state = make_state([1, 2, 3], [4, 5, 6], q, [0.1, 0.2, 0.3])
    m = plant.measure(state)
    rotation = attitude.quat_to_matrix(state.quaternion)
    np.testing.assert_allclose(m.angular_velocity, rotation @ state.angular_velocity, atol=1e-15)
    np.testing.assert_allclose(plant.rotate_inverse(state.quaternion, m.angular_velocity),
                               state.angular_velocity, atol=1e-15)
    np.testing.assert_array_equal(m.position, state.position)
    np.testing.assert_array_equal(m.linear_velocity, state.velocity)


def test_time_helpers_give_exact_stamps():
    step_ns = plant.dt_ns(0.001)
    assert step_ns == 1_000_000
    assert plant.seconds(plant.stamp_ns(60_000, step_ns)) == 60.0
    assert plant.seconds(plant.stamp_ns(80_000, step_ns)) == 80.0
    t_ns = plant.stamp_ns(123_456_789, step_ns)
    assert plant.join_ns(*plant.split_ns(t_ns)) == t_ns
    assert plant.split_ns(1_500_000_000) == (1, 500_000_000)


@pytest.mark.parametrize("mass, inertia, problem", [
    (0.0, np.eye(3), "mass"),
    (float("nan"), np.eye(3), "mass"),
    (1.0, np.diag([1.0, -1.0, 1.0]), "positive definite"),
    (1.0, np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "symmetric"),
])
def test_params_reject_unphysical_bodies(mass, inertia, problem):
    with pytest.raises(ValueError, match=problem):
        RigidBodyParams(mass, inertia)
