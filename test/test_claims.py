"""The derived numbers of docs/scenarios.md ("What the laws imply", the tracking table's
steady states, the Q3 force) against simulations of the presets.

Every expected value is derived here from the seed's equations and gains, never read off a
run; each tolerance says what it allows for. Long preset runs are replaced by the shortest
run that reaches the steady state in question (the full-length figures in docs/scenarios.md's
tracking table are measurements, labelled as such there).
"""
from __future__ import annotations

import functools
import math
import re
from pathlib import Path

import numpy as np
import pytest
from preset_runs import preset_loop, preset_parameters, q1_run, window
from scipy.integrate import solve_ivp

from trajstab_ros.core import attitude, config, reference

ROOT = Path(__file__).resolve().parents[1]
SIN45 = COS45 = math.sin(math.pi / 4)
DT = 0.001  # s, every preset


# --------------------------------------------------------------------------- Q1


def circle_offset(speed: float, k_e: float, radius: float) -> float:
    """Steady φ on a circle: the root near 0 of 4 k_e φ (r² + φ) = −ṡ_d sin θ."""
    c = speed * SIN45 / (4.0 * k_e)
    return (-radius ** 2 + math.sqrt(radius ** 4 - 4.0 * c)) / 2.0


def steady_state(speed: float, path: str) -> tuple[float, float]:
    """(φ*, ‖q̇‖) on a path at ṡ_d = ``speed`` (k_e = 10, θ = π/4): φ* balances u_s's normal
    part −ṡ_d sin θ against −k_e‖∇φ‖²φ, and what is left of u_s is the tangential
    ṡ_d cos θ/‖∇φ‖, with ‖∇φ‖ = 2√(r² + φ*) on a circle, 1 on the line."""
    if path == "phi2":
        return -speed * SIN45 / 10.0, speed * COS45
    radius = {"phi1": 2.5, "phi3": 6.0}[path]
    offset = circle_offset(speed, 10.0, radius)
    return offset, speed * COS45 / (2.0 * math.sqrt(radius ** 2 + offset))


def test_the_derived_q1_steady_states_are_the_readmes_numbers() -> None:
    """The arithmetic behind docs/scenarios.md's offsets, distances d = |φ*|/‖∇φ‖ and speeds (to
    its digits), and the speed error ṡ_d(1 − cos θ) = 0.586."""
    readme = {  # ṡ_d: (φ*, d, ‖q̇‖) on φ1, φ2, φ3
        2.0: ([-0.00566, -0.1414, -0.00098], [0.00113, 0.1414, 8.2e-5], [0.2830, 1.414, 0.1179]),
        5.0: ([-0.0142, -0.354, -0.00246], [0.00284, 0.354, 2.05e-4], [0.708, 3.54, 0.295]),
    }
    for speed, (offsets, distances, speeds) in readme.items():
        derived = [steady_state(speed, path) for path in ("phi1", "phi2", "phi3")]
        gradient_norms = [2.0 * math.sqrt(2.5 ** 2 + derived[0][0]), 1.0,
                          2.0 * math.sqrt(6.0 ** 2 + derived[2][0])]
        for (offset, v), norm, *stated in zip(derived, gradient_norms, offsets, distances,
                                              speeds, strict=True):
            for value, text in zip((offset, abs(offset) / norm, v), stated, strict=True):
                assert value == pytest.approx(text, rel=0.005), (speed, value, text)
    assert 2.0 * (1.0 - COS45) == pytest.approx(0.586, abs=5e-4)


# Windows of the q1 preset run (seed's gains, 1 kHz, from its own start): the last 10 s on
# φ1 (49 s after the start: transients e^(−7·49)), the last 5 s on the line (rate 10/s for
# 15 s), the last 0.5 s of 3 s on φ3 (q̇ − v̄ ≈ 30 m/s at the switch, decaying at k_q = 7/s:
# < 1e-6 m/s by 82.5 s).
Q1_WINDOWS = [("phi1", 0, 50.0, 60.0), ("phi2", 1, 75.0, 80.0), ("phi3", 2, 82.5, 83.0)]


@pytest.mark.parametrize("path, index, start, end", Q1_WINDOWS, ids=[w[0] for w in Q1_WINDOWS])
def test_q1_preset_settles_at_the_derived_offset_speed_and_speed_error(
        path: str, index: int, start: float, end: float) -> None:
    """At steady state the sampled loop differs from the continuous one only through the
    motion within a step: the robot turns at Ω = ‖q̇‖/r (0.11 rad/s on φ1, 0.02 on φ3), a
    relative O(Ω·dt) ≤ 1.2e-4; the tolerance 1e-3 allows that eightfold, and a k_e or θ off by
    1 % moves φ* or ‖q̇‖ by ~1 %."""
    steady = window(q1_run(), start, end)
    assert (steady.segment == index).all()
    offset, speed = steady_state(2.0, path)
    np.testing.assert_allclose(steady.phi1, offset, rtol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(steady.velocity, axis=1), speed, rtol=1e-3)
    np.testing.assert_allclose(steady.speed_error, 2.0 * (1.0 - COS45), rtol=1e-3)


# q1_fast (ṡ_d = 5, max_speed = 20 m/s) on each of its paths alone for 3 s, from a start
# near it: the saturated approach lasts < 0.5 s, then the seed's field alone (the limit is
# 4x the fastest steady speed) reaches its steady state at rates ≥ k_q = 7/s: compared over
# the last 0.5 s, after e^(−7·2.5) ≈ 2.5e-8 of the start-up velocity error is left.
Q1_FAST_STARTS = [("phi1", [-4.281, -6.268]), ("phi2", [-4.281, -6.268]), ("phi3", [16.1, 10.0])]


@pytest.mark.parametrize("path, start", Q1_FAST_STARTS, ids=[s[0] for s in Q1_FAST_STARTS])
def test_q1_fast_settles_at_the_derived_offset_and_speed(path: str, start: list[float]) -> None:
    """The tracking table's q1_fast steady states: φ* = −0.0142 / −0.354 / −0.00246 and
    ‖q̇‖ = 0.708 / 3.54 / 0.295 m/s (tolerance as for q1: ṡ_d = 5 turns 2.5x faster)."""
    loop = preset_loop("q1_fast", {"trajectory_manager": {"segments": [path]},
                                   "plant": {"initial_position": [*start, 0.0]}})
    end = window(reference.run_discrete(loop, 3.0), 2.5, 3.0)
    offset, speed = steady_state(5.0, path)
    np.testing.assert_allclose(end.phi1, offset, rtol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(end.velocity, axis=1), speed, rtol=1e-3)


# --------------------------------------------------------------------------- Q2
#
# The task-space law makes J q̈ + J̇ q̇ = d/dt (J q̇) = [u_s; u_e1; u_e2] with J's rows t̂,
# ∇φ1/‖∇φ1‖, ∇φ2/‖∇φ2‖, and ėi = ∇φi·q̇. So each surface error is a mode of its own:
#   d/dt(ė2/√2) = −K_1e2 ė2 − K_2e2 e2   (‖∇φ2‖ = √2 constant: exactly linear)
#   d/dt(ė1/(2ρ)) = −K_1e1 ė1 − K_2e1 e1 (ρ = √(x² + y²) = √(400 + e1): ≈ linear near it)
# i.e. ë2 + √2 ė2 + 10√2 e2 = 0 and, near the cylinder, ë1 + 40 ė1 + 400 e1 ≈ 0.

PLANE = (math.sqrt(2.0), 10.0 * math.sqrt(2.0))  # ë2 + a ė2 + b e2 = 0
CYLINDER = (40.0, 400.0)


def stated_figures(pattern: str) -> tuple[float, ...]:
    """The numbers ``pattern``'s groups capture in the one place of README.md or docs/*.md
    that matches it (a minus sign may be typeset −)."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("**/*.md"))]
    found = [match for page in pages
             for match in re.findall(pattern, " ".join(page.read_text().split()))]
    assert len(found) == 1, (pattern, found)
    return tuple(float(text.replace("−", "-")) for text in found[0])


def poles(a: float, b: float) -> np.ndarray:
    """Roots of s² + a s + b."""
    return np.roots([1.0, a, b])


def second_order(a: float, b: float, e0: float, de0: float, t: np.ndarray) -> np.ndarray:
    """The solution of ë + a ė + b e = 0 from (e0, ė0): c1 e^(p1 t) + c2 e^(p2 t), or
    (c1 + c2 t) e^(p t) for a double root p."""
    if a * a == 4.0 * b:
        p = -a / 2.0
        return (e0 + (de0 - p * e0) * t) * np.exp(p * t)
    p1, p2 = poles(a, b).astype(complex)
    c1 = (de0 - p2 * e0) / (p1 - p2)
    return (c1 * np.exp(p1 * t) + (e0 - c1) * np.exp(p2 * t)).real


def test_the_q2_surface_poles_are_the_readmes() -> None:
    np.testing.assert_allclose(poles(*CYLINDER), [-20.0, -20.0], atol=1e-6)
    plane = poles(*PLANE)
    np.testing.assert_allclose(sorted(plane.imag), [-3.69, 3.69], atol=5e-3)
    np.testing.assert_allclose(plane.real, -0.71, atol=5e-3)
    assert 2.0 * math.pi / plane.imag.max() == pytest.approx(1.7, abs=5e-3)  # the period


@functools.cache
def q2_continuous() -> reference.Run:
    """The q2 preset in continuous time over 2 s: more than one period of the plane mode."""
    return reference.run_continuous(preset_loop("q2"), 2.0)


def test_q2_preset_plane_error_is_the_derived_damped_oscillation() -> None:
    """From the preset's start (e2 = −10 m, at rest) e2(t) is the closed form: the mode is
    exactly linear, so only the solver's tolerance (1e-10) separates them; 1e-8 m."""
    run = q2_continuous()
    assert run.phi2[0] == -10.0
    np.testing.assert_allclose(run.phi2, second_order(*PLANE, -10.0, 0.0, run.t), rtol=0,
                               atol=1e-8)


def test_q2_preset_cylinder_error_has_the_double_pole_near_the_path() -> None:
    """From 0.4 s (|e1| ≤ 0.3 m², out of −76) e1 follows ë1 + 40ė1 + 400e1 = 0 from its own
    (e1, ė1) there. The exact mode differs by ρ = √(400 + e1) ≠ 20 and a term ė1²/(2ρ²):
    relative |e1|/800 + |ė1|/32000 ≤ 5e-4 here, so 1e-3 of the largest |e1|; a K_1e1 or K_2e1
    off by 1 % splits the double root and gives ≥ 2.8e-3."""
    run = q2_continuous()
    late = run.slice(run.t >= 0.4 - 1e-9)
    x, y = late.position[0, 0], late.position[0, 1]
    de0 = 2.0 * x * late.velocity[0, 0] + 2.0 * y * late.velocity[0, 1]  # ∇φ1·q̇
    model = second_order(*CYLINDER, late.phi1[0], de0, late.t - late.t[0])
    np.testing.assert_allclose(late.phi1, model, rtol=0, atol=1e-3 * np.abs(late.phi1).max())


def test_q2_sampled_preset_rings_at_the_zoh_poles_of_the_plane_mode() -> None:
    """At 1 kHz the plant holds the acceleration over the step (exact for translation) and
    n̂2 is constant, so (e2, n̂2·q̇) follows a linear map exactly: its values to rounding
    (1e-9 m over 2000 steps), its poles log(z)/dt = −0.704 ± 3.695j, the continuous ones
    moved by O(|p|²dt) = 0.014/s."""
    run = reference.run_discrete(preset_loop("q2"), 2.0)
    a, b = PLANE
    root2 = math.sqrt(2.0)
    # state (e2, w = n̂2·q̇): ė2 = √2 w, n̂2·a_k = −K_1e2 ė2 − K_2e2 e2 = −a w − 10 e2.
    acceleration = np.array([-10.0, -a])
    sampled = (np.array([[1.0, root2 * DT], [0.0, 1.0]])
               + np.outer([root2 * 0.5 * DT * DT, DT], acceleration))
    w = run.velocity @ (np.array([0.0, 1.0, 1.0]) / root2)
    state, model = np.array([run.phi2[0], w[0]]), []
    for _ in range(len(run)):
        model.append(state[0])
        state = sampled @ state
    np.testing.assert_allclose(run.phi2, model, rtol=0, atol=1e-9)
    sampled_poles = np.array(sorted(np.log(np.linalg.eigvals(sampled).astype(complex)) / DT,
                                    key=lambda p: p.imag))
    # The stated poles, read from the page that states them (to their 3 decimals).
    real, imag = stated_figures(r"ZOH poles (−?[0-9.]+) ± ([0-9.]+)j")
    np.testing.assert_allclose(sampled_poles, [real - 1j * imag, real + 1j * imag],
                               rtol=0, atol=5e-4)
    # Moved off the continuous ones, by less than |p|²dt.
    continuous = np.array(sorted(poles(a, b), key=lambda p: p.imag))
    moved = np.abs(sampled_poles - continuous)
    assert np.all(moved > 1e-4) and np.all(moved < np.abs(continuous) ** 2 * DT), moved


# --------------------------------------------------------------------------- Q3 attitude
#
# M = ω×Jω + J ω̇_d − K_ω(ω − ω_d) with Euler's J ω̇ = M − ω×Jω gives J(ω̇ − ω̇_d) = −K_ω(ω − ω_d):
# with J = 1.7 I, ω − ω_d = e^(−κt)(ω(0) − ω_d(n0)), κ = K_ω/1.7, exactly. From rest the
# attitude is then the 3-state kinematics ṅ = J_r⁻¹(n)(ω_d(n) − e^(−κt) ω_d(n0)), no
# approximation. ω_d ⊥ n, so d‖n‖/dt = n̂·ω = −e^(−κt) n̂·ω_d(n0): ‖n‖ moves only in the
# start-up transient and stays constant after it; n then turns towards n_c and the angle
# to the target tends to |‖n‖ − ‖n_c‖| = 1 − ‖n‖.

N_C = np.ones(3) / math.sqrt(3.0)
N_0 = np.array([0.0, 1.0, 0.0])
K_W, KAPPA = 3.0, 10.0 / 1.7


@functools.cache
def q3_attitude_model() -> object:
    """The reduced attitude loop above, from n0 = [0, 1, 0] at rest, over 160 s (dense)."""
    omega_d0, _ = attitude.q3_desired_rate(N_0, N_C, K_W, np.zeros(3))

    def kinematics(t: float, n: np.ndarray) -> np.ndarray:
        omega_d, _ = attitude.q3_desired_rate(n, N_C, K_W, np.zeros(3))
        return attitude.right_jacobian_inverse(n) @ (omega_d - math.exp(-KAPPA * t) * omega_d0)

    solution = solve_ivp(kinematics, (0.0, 160.0), N_0, method="DOP853", rtol=1e-11,
                         atol=1e-13, dense_output=True)
    assert solution.success
    return solution.sol


def model_angle(t: float) -> float:
    """The reduced model's geodesic angle to exp(S(n_c)) at t (s)."""
    return attitude.geodesic_angle(attitude.rotvec_to_matrix(q3_attitude_model()(t)),
                                   attitude.rotvec_to_matrix(N_C))


def test_q3_preset_attitude_follows_the_reduced_loop() -> None:
    """The preset (1 kHz, all of it) over the 3 s start-up transient (e^(−3κ) = 2e-8) against
    the reduced loop. The sampled loop lags it by O(dt): ‖n‖ by O(κ·dt) = 6e-3 of its 0.011
    change, ≈ 6e-5, so 2e-4 (a K_ω or k_w off by 5 % moves ‖n‖ by ≥ 9e-4); the angle by
    ≈ dt·max|β̇| = 3e-4."""
    run = reference.run_discrete(preset_loop("q3"), 3.0)
    norms = np.array([np.linalg.norm(attitude.quat_to_rotvec(q)) for q in run.quaternion])
    samples = slice(0, None, 100)
    model = q3_attitude_model()
    np.testing.assert_allclose(norms[samples], [np.linalg.norm(model(t))
                                                for t in run.t[samples]], rtol=0, atol=2e-4)
    np.testing.assert_allclose(run.attitude_error[samples],
                               [model_angle(t) for t in run.t[samples]], rtol=0, atol=3e-4)
    # after the transient ‖n‖ stays put: ∫ from 2 s of e^(−κt)‖ω_d(n0)‖ dt ≈ 1.3e-6
    assert abs(norms[-1] - norms[2000]) < 1e-5


def test_q3_attitude_levels_off_at_one_minus_the_norm_of_n() -> None:
    """The numbers of docs/scenarios.md from the reduced loop: ‖n‖ → 0.989, so the angle tends to
    1 − ‖n‖ = 0.0109 rad, and at 160 s (the preset's end) it is 0.0153, still above."""
    model = q3_attitude_model()
    norm = np.linalg.norm(model(160.0))
    assert norm == pytest.approx(0.989, abs=5e-4)
    assert np.linalg.norm(model(20.0)) == pytest.approx(norm, abs=1e-10)  # constant
    assert 1.0 - norm == pytest.approx(0.0109, abs=5e-5)
    assert model_angle(160.0) == pytest.approx(0.0153, abs=5e-5)
    assert model_angle(160.0) > 1.0 - norm  # still approaching the plateau from above
    assert model_angle(160.0) - (1.0 - norm) < 0.5 * (model_angle(60.0) - (1.0 - norm))


# --------------------------------------------------------------------------- Q3 force
#
# The seed writes F = u_pf + u_f with u_pf = v̇_d and u_f = −K_v(q̇ − v_d): no mass. For the
# body m q̈ = F that gives, with ε = q̇ − v_d,
#     ε̇ = −(1 − 1/m) v̇_d − (K_v/m) ε,
# a velocity error forced by the path's own acceleration (m = 2.3: 57 % of it). The package
# computes F = m v̇_d − K_v ε (k_q = K_v/m), for which ε̇ = −(K_v/m) ε exactly. The literal
# form is the core's own force with the controller's mass set to 1 and k_q = K_v:
# F = 1·(v̇_d − K_v ε). Both runs are translation only: the force and the translational
# state never depend on the attitude loop.

Q3_MASS, K_V = 2.3, 1.0
FORCE_RUN = 20.0  # s: about a sixth of the lap, where the curvature has grown


@functools.cache
def q3_translation(literal: bool) -> tuple[config.LoopConfig, reference.Run]:
    """The q3 preset without its attitude loop; ``literal``: the seed's F = v̇_d − K_v ε."""
    controller = {"mass": 1.0, "k_q": K_V} if literal else {}
    parameters = preset_parameters("q3", {"translational_controller": controller,
                                          "plant": {"expect_torque": False}})
    del parameters["attitude_controller"]
    loop = config.loop_config_from_parameters(parameters)
    assert loop.plant.params.mass == Q3_MASS
    return loop, reference.run_discrete(loop, FORCE_RUN)


def velocity_error(run: reference.Run) -> np.ndarray:
    return run.velocity - run.velocity_setpoint


def offset_from_path(loop: config.LoopConfig, run: reference.Run, k: int) -> np.ndarray:
    """The step from sample k onto the path linearised there, Nᵀ(NNᵀ)⁻¹φ (N = [∇φ1; ∇φ2])."""
    curve = loop.trajectory.segments[0].path
    q = run.position[k]
    normals = np.array([curve.phi1.gradient(q), curve.phi2.gradient(q)])
    return normals.T @ np.linalg.solve(normals @ normals.T, [run.phi1[k], run.phi2[k]])


def test_q3_mass_form_velocity_error_decays_at_k_v_over_m() -> None:
    """Sampled: ε_{k+1} = (1 − κ dt) ε_k (κ = K_v/m), up to v_d's second-order change over a
    step, ½dt²‖v̈_d‖ with ‖v̈_d‖ ≲ ṡ³κ_c² = 5e-3 m/s³ on the ellipse (κ_c ≤ a/b² = 0.071/m),
    which accumulates at rate κ to ≤ dt‖v̈_d‖/(2κ) ≈ 6e-6 m/s: tolerance 1e-5 m/s plus 5e-4
    of ε (the continuous e^(−κt) is 9.5e-4 away at 10 s: the sampled rate is what is seen)."""
    _, run = q3_translation(literal=False)
    error = velocity_error(run)
    kappa = K_V / Q3_MASS
    for t in (1.0, 5.0, 10.0, 20.0):
        k = int(round(t / DT))
        expected = (1.0 - kappa * DT) ** k * error[0]
        assert np.linalg.norm(error[k] - expected) < 5e-4 * np.linalg.norm(expected) + 1e-5


def test_q3_mean_speed_over_the_lap_is_the_derived_one() -> None:
    """The table's mean ‖v‖ = 0.986 over 160 s: from rest, ε decays at κ = K_v/m, so
    ‖v‖ ≈ 1 − e^(−κt) and the mean is 1 − (1 − e^(−160κ))/(160κ) = 0.9856. Checked on the
    first 20 s (after which ‖v‖ − 1 < e^(−20κ) = 1.7e-4): their measured mean and 140 s at
    1 m/s give the 160 s mean within 1e-3 of the derived one."""
    kappa = K_V / Q3_MASS
    derived = 1.0 - (1.0 - math.exp(-160.0 * kappa)) / (160.0 * kappa)
    assert derived == pytest.approx(0.9856, abs=5e-5)
    _, run = q3_translation(literal=False)
    speed = np.linalg.norm(run.velocity, axis=1)
    assert abs(speed[-1] - 1.0) < math.exp(-FORCE_RUN * kappa)
    mean = (FORCE_RUN * speed[:-1].mean() + (160.0 - FORCE_RUN) * 1.0) / 160.0
    assert mean == pytest.approx(derived, abs=1e-3)


def test_the_seeds_literal_q3_force_leaves_the_body_off_the_path() -> None:
    """The literal form's ε follows the forced law above (sampled: ε_{k+1} = (1 − κdt)ε_k
    − dt(1 − 1/m)v̇_d,k, to the same 1e-5 m/s as the mass form's); it does not decay
    but tracks −(m − 1)/K_v·v̇_d, and the field balances its normal part with an offset
    (NᵀN)⁺ε off the path (the plane's normal has ‖∇φ2‖² = 2 only): centimetres, against
    < 0.1 mm for the mass form, which converges onto the path."""
    kappa = K_V / Q3_MASS
    loop, run = q3_translation(literal=True)
    error = velocity_error(run)
    forcing = -(1.0 - 1.0 / Q3_MASS) * run.accel_setpoint
    predicted = np.empty_like(error)
    predicted[0] = error[0]
    for k in range(len(run) - 1):
        predicted[k + 1] = (1.0 - kappa * DT) * predicted[k] + DT * forcing[k]
    np.testing.assert_allclose(error, predicted, rtol=0, atol=1e-5)
    # It settles near the quasi-static −(m − 1)/K_v·v̇_d (within the lag of a slowly
    # turning forcing: 1/κ = 2.3 s against a curvature that changes over tens of seconds).
    end = -1
    quasi_static = -(Q3_MASS - 1.0) / K_V * run.accel_setpoint[end]
    assert np.linalg.norm(error[end] - quasi_static) < 0.3 * np.linalg.norm(quasi_static)
    assert np.linalg.norm(error[end]) > 0.03  # m/s, not decaying: |v̇_d| ≥ ṡ²/40 m/s²

    curve = loop.trajectory.segments[0].path
    q = run.position[end]
    normals = np.array([curve.phi1.gradient(q), curve.phi2.gradient(q)])
    balanced = np.linalg.pinv(normals.T @ normals) @ error[end]
    offset = offset_from_path(loop, run, len(run) - 1)
    assert np.linalg.norm(offset - balanced) < 0.15 * np.linalg.norm(offset)
    assert np.linalg.norm(offset) > 5e-3  # m

    mass_loop, mass_run = q3_translation(literal=False)
    mass_offset = offset_from_path(mass_loop, mass_run, len(mass_run) - 1)
    assert np.linalg.norm(mass_offset) < 1e-4
    assert np.linalg.norm(offset) > 100.0 * np.linalg.norm(mass_offset)
