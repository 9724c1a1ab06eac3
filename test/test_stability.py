"""``core.stability`` against the laws' closed forms and against the sampled loop itself.

- The chain-rule Jacobian is the Jacobian of the very step ``run_discrete`` takes.
- Its continuous-time poles are the rates the laws imply (docs/scenarios.md, "What the laws imply").
- At 0.8x the predicted largest stable dt the reference loop converges on each preset's
  segments (and attitude), at 1.25x it diverges, starting near the steady motion.
- The predicted steady offsets and speeds, and the decay rates, are what the loop does.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from trajstab_ros.app.overrides import build_setup
from trajstab_ros.core import stability
from trajstab_ros.core.attitude import geodesic_angle, quat_to_matrix, rotvec_to_matrix
from trajstab_ros.core.config import LoopConfig
from trajstab_ros.core.controllers import law_setpoint
from trajstab_ros.core.guidance import MotionSetpoint
from trajstab_ros.core.plant import dt_ns, make_state, measure, seconds
from trajstab_ros.core.reference import LoopDiverged, Run, loop_step, run_discrete
from trajstab_ros.core.vec3 import ZERO

PRESET_SEGMENTS = [("q1", 0), ("q1", 1), ("q1", 2), ("q1_fast", 0), ("q1_fast", 1),
                   ("q1_fast", 2), ("q2", 0), ("q3", 0)]


def _loop(name: str) -> LoopConfig:
    return build_setup(name).loop


def _one_segment(loop: LoopConfig, index: int, dt: float, position: np.ndarray,
                 velocity: np.ndarray, rotation: np.ndarray | None = None,
                 omega: np.ndarray | None = None) -> LoopConfig:
    """The loop on segment ``index`` alone, at dt, from the given state."""
    from trajstab_ros.core.attitude import matrix_to_quat

    quaternion = (loop.plant.initial_state.quaternion if rotation is None
                  else matrix_to_quat(rotation))
    state = make_state(position, velocity, quaternion,
                       np.zeros(3) if omega is None else omega)
    step_ns = dt_ns(dt)
    plant = dataclasses.replace(loop.plant, dt=seconds(step_ns), dt_ns=step_ns,
                                initial_state=state)
    trajectory = dataclasses.replace(loop.trajectory,
                                     segments=(loop.trajectory.segments[index],))
    return dataclasses.replace(loop, plant=plant, trajectory=trajectory)


def _embed(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dim = len(x) // 2
    p, v = np.zeros(3), np.zeros(3)
    p[:dim], v[:dim] = x[:dim], x[dim:]
    return p, v


def _normal(loop: LoopConfig, index: int, position: np.ndarray) -> np.ndarray:
    """A unit vector across the path at ``position`` (3-vector)."""
    path = loop.trajectory.segments[index].path
    if hasattr(path, "phi"):
        g = np.zeros(3)
        g[:2] = path.phi.gradient(position[:2])
    else:
        g = path.phi1.gradient(position) + path.phi2.gradient(position)
    return g / np.linalg.norm(g)


# ---------------------------------------------------------------- the Jacobian


@pytest.mark.parametrize(("name", "index"), [("q1", 2), ("q2", 0), ("q3", 0)])
def test_the_chain_rule_jacobian_is_the_jacobian_of_the_whole_lockstep_step(name, index):
    loop = _loop(name)
    path = loop.trajectory.segments[index].path
    coordinates = stability.Translation(loop, path)
    point = stability.path_points(path, 3)[1]
    x = stability.steady_state(loop, path, point)
    x = x + 1e-3 * np.arange(1, len(x) + 1)  # off the steady motion too
    chain = stability.Linearization.at(coordinates, x).step_jacobian(loop.plant.dt)
    whole = stability.direct_jacobian(loop, coordinates, x, loop.plant.dt)
    # the whole step's differences of p' (~10 m) lose ~1e-7 to rounding; a missing or
    # wrong term (S_u U_x is ~1e-3 on the position rows at 1 kHz) would be far larger
    assert np.allclose(chain, whole, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", ["q2", "q3"])
def test_the_attitude_jacobian_is_the_jacobian_of_the_whole_step(name):
    loop = _loop(name)
    coordinates = stability.Attitude(loop, loop.trajectory.segments[0].path)
    x = np.array([0.01, -0.02, 0.015, 0.1, -0.05, 0.02])
    chain = stability.Linearization.at(coordinates, x).step_jacobian(0.01)
    whole = stability.direct_jacobian(loop, coordinates, x, 0.01)
    assert np.allclose(chain, whole, rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------- poles vs closed forms


def _sorted(values) -> np.ndarray:
    values = np.array(values, dtype=complex)
    return values[np.lexsort((values.imag, values.real))]


def test_q1_poles_are_the_field_rate_and_the_velocity_loop():
    """On a circle of radius r at offset φ*, ‖∇φ‖² = 4(r² + φ*): the normal mode is
    -k_e‖∇φ‖² (plus the curvature terms of u_s, ~ṡ/r, small), the velocity loop -k_q (twice);
    on the line ‖∇φ‖ = 1 and both are exact: -k_e, -k_q, -k_q."""
    loop = _loop("q1")
    k_e, k_q = 10.0, 7.0
    result = stability.analyse_loop(loop)
    for segment, radius in zip(result.segments, (2.5, None, 6.0), strict=True):
        poles = _sorted(segment.translation.poles)
        if radius is None:
            assert np.allclose(poles, [-k_e, -k_q, -k_q], atol=5e-3)
            continue
        rate = k_e * 4.0 * (radius ** 2 + segment.steady.phi1)
        assert poles[0].real == pytest.approx(-rate, rel=1e-3)
        assert np.allclose(poles[1:].real, -k_q, atol=0.05)


def test_q2_translation_and_attitude_poles_are_the_laws_closed_forms():
    """Speed -K_s; φ2 (‖∇φ2‖ = √2 constant): s² + √2 s + 10√2 = 0; φ1 near the path
    s² + 40 s + 400 ≈ 0 (double pole at -20, split by the path's curvature); attitude
    1.7 s² + 20 s + 50 = 0 per axis."""
    loop = _loop("q2")
    result = stability.analyse_loop(loop)
    poles = _sorted(result.segments[0].translation.poles)
    e2 = np.roots([1.0, math.sqrt(2.0), 10.0 * math.sqrt(2.0)])
    assert poles[0].real == pytest.approx(-50.0, rel=1e-3)
    assert np.allclose(_sorted(poles[3:]), _sorted(e2), rtol=2e-3)
    assert np.mean(poles[1:3].real) == pytest.approx(-20.0, rel=0.01)
    attitude = _sorted(result.attitude.poles)
    expected = _sorted(np.repeat(np.roots([1.7, 20.0, 50.0]), 3))
    assert np.allclose(attitude.real, expected.real, rtol=1e-3)


def test_q3_poles_are_the_field_rate_and_k_v_over_m():
    """The cylinder's field -K_φ‖∇φ1‖² = -4·400 = -1600, the velocity loop -K_v/m."""
    loop = _loop("q3")
    result = stability.analyse_loop(loop)
    poles = _sorted(result.segments[0].translation.poles)
    assert poles[0].real == pytest.approx(-1600.0, rel=1e-3)
    assert result.segments[0].translation.slowest.real == pytest.approx(-1.0 / 2.3, rel=1e-3)
    attitude = result.attitude
    assert attitude.neutral_poles == 3  # ω_d ∝ (1 - nᵀn_c): quadratic at the target
    assert attitude.fastest.real == pytest.approx(-10.0 / 1.7, rel=1e-4)


# ---------------------------------------------------------------- the largest stable dt


def _path_errors(run: Run, steady) -> np.ndarray:
    """|φ1 - φ1*| + |φ2 - φ2*| + |speed error - its steady value| per sample: the errors
    that the along-path phase does not enter."""
    return (np.abs(run.phi1 - steady.phi1) + np.abs(run.phi2 - steady.phi2)
            + np.abs(run.speed_error - steady.speed_error))


def _run_from(loop: LoopConfig, steps: int) -> tuple[Run, bool]:
    try:
        return run_discrete(loop, duration=steps * loop.plant.dt), False
    except LoopDiverged as error:
        return error.run, True


@pytest.mark.parametrize(("name", "index"), PRESET_SEGMENTS)
def test_the_predicted_largest_stable_dt_separates_convergence_from_divergence(name, index):
    loop = _loop(name)
    segment = stability.analyse_segment(loop, index)
    dt_max = segment.translation.dt_max
    assert 0.0 < dt_max < 1.0
    path = loop.trajectory.segments[index].path
    point = stability.path_points(path, 4, loop.plant.initial_state.position[:2])[1]
    x = stability.steady_state(loop, path, point)
    position, velocity = _embed(x)
    normal = _normal(loop, index, position)
    # near the steady motion: 1 mm across the path, 1 mm/s off in velocity
    start_p = position + 1e-3 * normal
    start_v = velocity + 1e-3 * (normal + velocity / max(1e-9, np.linalg.norm(velocity)))
    slow = -segment.translation.slowest.real
    outcomes = {}
    for factor in (0.8, 1.25):
        dt = factor * dt_max
        # long enough for the slowest mode to fall by 1e-5 (the velocity perturbation
        # first grows the path error a little: the slow modes are not orthogonal)
        steps = int(min(30_000, max(600, 5.0 * math.log(10.0) / (slow * dt))))
        run, diverged = _run_from(_one_segment(loop, index, dt, start_p, start_v), steps)
        errors = _path_errors(run, segment.steady)
        outcomes[factor] = (diverged, errors[0], errors[-len(errors) // 4:].max())
    diverged, first, late = outcomes[0.8]
    assert not diverged and late < 0.1 * first, outcomes
    # unstable: the run leaves the envelope, or (the seed's cubic fields saturate the
    # fast mode into a bounded oscillation) the error ends ≥ 30x its start
    diverged, first, late = outcomes[1.25]
    assert diverged or late > 30.0 * first, outcomes


@pytest.mark.parametrize("name", ["q2", "q3"])
def test_the_attitude_loops_largest_stable_dt_separates_convergence_from_divergence(name):
    """The attitude loop alone: the lockstep step (``loop_step``) with a zero translational
    setpoint, so that only the attitude moves."""
    loop = _loop(name)
    attitude = stability.analyse_attitude(loop)
    target = loop.attitude.target_rotation
    hold = MotionSetpoint(ZERO, ZERO, 0.0, 0.0, 0.0)
    for factor, converges in ((0.8, True), (1.25, False)):
        dt = factor * attitude.dt_max
        # Q3: from the target (its rotation error is neutral to first order, so ω would
        # follow ω_d(n) ≠ 0 for a long time from an attitude off it)
        tilt = np.array([0.02, -0.01, 0.015]) if name == "q2" else np.zeros(3)
        state = _one_segment(loop, 0, dt, np.zeros(3), np.zeros(3),
                             target @ rotvec_to_matrix(tilt),
                             np.array([0.01, 0.0, -0.01])).plant.initial_state
        angles, rates = [], []
        for _ in range(300):
            angles.append(geodesic_angle(quat_to_matrix(state.quaternion), target))
            rates.append(float(np.linalg.norm(state.angular_velocity)))
            if not rates[-1] < 1e3:
                break
            state = loop_step(loop, state, measure(state), hold, dt).state
        if converges:
            assert len(rates) == 300 and rates[-1] < 0.1 * rates[0]
            if name == "q2":
                assert angles[-1] < 0.1 * angles[0]
        else:
            assert not rates[-1] < 1e3 * rates[0]


def test_q1_phi3_needs_more_than_500_hz_and_is_stable_at_1_khz():
    loop = _loop("q1")
    phi3 = stability.analyse_segment(loop, 2).translation
    assert phi3.stable and 1.0 / 1000 < phi3.dt_max < 1.0 / 500
    # under ZOH the normal mode is ≈ 1 - λ dt per step: λ = 1440 s⁻¹ gives 2/λ = 1.39 ms
    assert phi3.dt_max == pytest.approx(2.0 / 1440.0, rel=0.01)
    assert phi3.spectral_radius_at_double_dt > 1.0


# ---------------------------------------------------------------- steady state and rates


def _circle_offset(radius: float, speed: float, theta: float, k_e: float) -> float:
    """The root of 4 k_e φ (r² + φ) = -ṡ_d sin θ near 0."""
    c = speed * math.sin(theta) / (4.0 * k_e)
    return (-radius ** 2 + math.sqrt(radius ** 4 - 4.0 * c)) / 2.0


@pytest.mark.parametrize(("name", "speed"), [("q1", 2.0), ("q1_fast", 5.0)])
def test_predicted_q1_offsets_and_speeds_are_the_closed_forms_and_what_the_loop_settles_to(
        name, speed):
    loop = _loop(name)
    theta, k_e = math.pi / 4, 10.0
    closed = [_circle_offset(2.5, speed, theta, k_e), -speed * math.sin(theta) / k_e,
              _circle_offset(6.0, speed, theta, k_e)]
    grad = [2.0 * math.sqrt(2.5 ** 2 + closed[0]), 1.0, 2.0 * math.sqrt(36.0 + closed[2])]
    for index in range(3):
        steady = stability.analyse_segment(loop, index).steady
        assert steady.phi1 == pytest.approx(closed[index], rel=1e-6)
        assert steady.speed == pytest.approx(speed * math.cos(theta) / grad[index], rel=1e-6)
        assert steady.speed_error == pytest.approx(speed * (1 - math.cos(theta)), rel=1e-6)
        # the sampled loop from 5 cm across the path at rest, 3 s: settles there to 0.1 %
        path = loop.trajectory.segments[index].path
        point = stability.path_points(path, 4, loop.plant.initial_state.position[:2])[0]
        position, _ = _embed(stability.steady_state(loop, path, point))
        start = position + 0.05 * _normal(loop, index, position)
        run = run_discrete(_one_segment(loop, index, loop.plant.dt, start, np.zeros(3)),
                           duration=3.0)
        tail = slice(-500, None)
        assert np.mean(run.phi1[tail]) == pytest.approx(steady.phi1, rel=1e-3)
        speed_run = np.linalg.norm(run.velocity[tail], axis=1).mean()
        assert speed_run == pytest.approx(steady.speed, rel=1e-3)


def test_the_q1_phi3_fast_mode_per_step_is_the_predicted_discrete_eigenvalue():
    """From a normal offset, φ's steps alternate with the fast mode, -0.445 per step."""
    loop = _loop("q1")
    segment = stability.analyse_segment(loop, 2)
    fast = min(segment.translation.discrete, key=lambda mu: mu.real)
    path = loop.trajectory.segments[2].path
    position, velocity = _embed(stability.steady_state(loop, path,
                                                       stability.path_points(path, 4)[0]))
    start = position + 1e-4 * _normal(loop, 2, position)
    # at the field's own velocity there: the velocity loop starts converged
    on_field = law_setpoint(loop.trajectory, path, measure(make_state(
        start, np.zeros(3), [0.0, 0.0, 0.0, 1.0], np.zeros(3)))).velocity
    run = run_discrete(_one_segment(loop, 2, loop.plant.dt, start, on_field), duration=0.02)
    # second differences: the slow modes (|μ - 1| < 0.01 per step) drop out to ~1e-4
    curvature = np.diff(run.phi1, 2)
    ratios = curvature[1:5] / curvature[0:4]
    assert np.allclose(ratios, fast.real, rtol=0.01)


def test_the_q2_phi2_ringing_and_the_q3_speed_decay_are_the_predicted_slowest_poles():
    from scipy.optimize import curve_fit

    loop = _loop("q2")
    segment = stability.analyse_segment(loop, 0)
    slow = segment.translation.slowest
    position = np.array([20.0, 0.0, 10.0])
    start = position + 0.05 * np.array([0.0, 1.0, 1.0]) / math.sqrt(2.0)
    run = run_discrete(_one_segment(loop, 0, loop.plant.dt, start,
                                    np.array([0.0, 5.0, -5.0]) / math.sqrt(2.0)),
                       duration=6.0)
    keep = run.t >= 1.0

    def ringing(t, a, sigma, omega, phase):
        return a * np.exp(sigma * t) * np.cos(omega * t + phase)

    (_, sigma, omega, _), _ = curve_fit(ringing, run.t[keep], run.phi2[keep],
                                        p0=[0.07, -0.7, 3.7, 0.0])
    assert sigma == pytest.approx(slow.real, rel=0.01)
    assert abs(omega) == pytest.approx(abs(slow.imag), rel=0.01)

    loop = _loop("q3")
    segment = stability.analyse_segment(loop, 0)
    run = run_discrete(loop, duration=5.0)  # the preset: on the curve, at rest
    keep = (run.t >= 1.0) & (run.t <= 5.0)
    slope = np.polyfit(run.t[keep], np.log(np.abs(run.speed_error[keep])), 1)[0]
    assert slope == pytest.approx(segment.translation.slowest.real, rel=0.01)
