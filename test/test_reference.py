"""Reference loops: the discrete loop is the node computation, it agrees with continuous time
at the preset rate, and the seed's Q2/Q3 loops converge."""
from __future__ import annotations

import math

import numpy as np
import pytest
from preset_runs import preset_loop, q1_run, sample_at

from trajstab_ros.core import attitude, config, controllers, plant, reference
from trajstab_ros.core.vec3 import ZERO, xyz


def _loop(name: str, overrides: dict | None = None) -> config.LoopConfig:
    return preset_loop(name, overrides)


def test_run_discrete_is_exactly_the_per_node_computation():
    loop = _loop("q2")
    run = reference.run_discrete(loop, 0.2)
    logic = controllers.TrajectoryLogic(loop.trajectory)
    state = loop.plant.initial_state
    for k in range(len(run)):
        t = plant.seconds(plant.stamp_ns(k, loop.plant.dt_ns))
        m = plant.measure(state)
        # what the messages carry: float64 copies of the same numbers (the codec's tuples)
        m = plant.Measurement(*(tuple(np.array(v).tolist()) for v in (
            m.position, m.quaternion, m.linear_velocity, m.angular_velocity)))
        _, sp = logic.setpoint(t, m)
        force = controllers.translational_command(loop.translational, sp.velocity,
                                                  sp.acceleration, m)
        torque = controllers.attitude_command(loop.attitude, m).torque
        assert run.t[k] == t
        np.testing.assert_array_equal(run.position[k], m.position)
        np.testing.assert_array_equal(run.force[k], force)
        np.testing.assert_array_equal(run.torque[k], torque)
        state = plant.step(state, loop.plant.params, force, torque, loop.plant.dt)
    assert len(run) == 201 and run.t[-1] == 0.2


def _rates(loop: config.LoopConfig, run: reference.Run) -> dict[str, float]:
    """Peak rates of the continuous run: ‖v‖ (m/s), ‖a‖ = ‖F‖/m (m/s²), ‖ω‖ (rad/s) and the
    body angular acceleration ‖J⁻¹(M − ω×Jω)‖ (rad/s²)."""
    body = loop.plant.params
    omega_body = np.array([attitude.quat_to_matrix(q).T @ w
                           for q, w in zip(run.quaternion, run.angular_velocity, strict=True)])
    angular_acceleration = [plant.angular_acceleration(body, w, m)
                            for w, m in zip(omega_body, run.torque, strict=True)]
    return {
        "position": float(np.linalg.norm(run.velocity, axis=1).max()),
        "velocity": float(np.linalg.norm(run.force, axis=1).max()) / body.mass,
        "attitude": float(np.linalg.norm(run.angular_velocity, axis=1).max()),
        "angular_velocity": float(np.linalg.norm(angular_acceleration, axis=1).max()),
    }


# Discrete (1 kHz, ZOH) vs continuous time from the preset's initial state over 2 s (the
# transients). Derived bound: over [t_k, t_k + dt] the plant applies the command computed at
# t_k, on average dt/2 old, so to first order the sampled loop is the continuous loop with
# its command delayed by dt/2 and its trajectory trails the continuous one by ≈ dt/2:
# Δx ≈ (dt/2)·ẋ for each of position, velocity, attitude and angular velocity. How the
# loop's feedback carries that lag depends on its modes (the stiff fields ring at
# λ·dt up to 1.44), so the bound allows one full step of lag, dt·max‖ẋ‖ over the run:
# twice the first-order estimate. A law that differs between the two loops gives O(1)
# differences and fails (an extra step of delay in the discrete loop is what the test above
# excludes: it recomputes every step). Measured
# (fraction of the bound): position 0.50 / 0.41 / 0.70 / 0.19, velocity ≤ 0.23,
# attitude 0.50 / 0.53 for q1 / q1_fast / q2 / q3. q1 and q1_fast have no attitude loop
# (identity throughout, nothing to compare); their first switch is at 60 s, so the segment
# schedule is compared in the switch tests below.
@pytest.mark.parametrize("name", ["q1", "q1_fast", "q2", "q3"])
def test_discrete_loop_trails_continuous_time_by_at_most_one_step(name: str) -> None:
    loop = _loop(name)
    discrete = reference.run_discrete(loop, 2.0)
    continuous = reference.run_continuous(loop, 2.0)
    difference = reference.state_difference(discrete, continuous)
    rates = _rates(loop, continuous)
    for quantity in ("position", "velocity") + (
            ("attitude", "angular_velocity") if loop.attitude is not None else ()):
        bound = loop.plant.dt * rates[quantity]
        assert difference[quantity] <= bound, (quantity, difference, bound)
    # ... and the lag is real: at least a tenth of the first-order estimate.
    assert difference["position"] > 0.1 * 0.5 * loop.plant.dt * rates["position"]


@pytest.mark.parametrize("name", ["q1", "q2"])
def test_discrete_minus_continuous_is_the_first_order_sampling_error(name):
    """Halving dt halves the difference: both loops run the same laws."""
    differences = []
    for dt in (0.002, 0.001):
        loop = _loop(name, {"plant": {"dt": dt}})
        difference = reference.state_difference(reference.run_discrete(loop, 1.0),
                                                reference.run_continuous(loop, 1.0))
        differences.append(difference["position"])
    assert 1.8 < differences[0] / differences[1] < 2.2, differences


def _first_sample_on(run: reference.Run, index: int) -> int:
    on = np.flatnonzero(run.segment == index)
    assert on.size, f"never switched to segment {index}"
    return int(on[0])


def test_time_switch_happens_at_the_same_sample_in_both_loops():
    loop = _loop("q1", {"trajectory_manager": {"segments": ["phi1", "phi2"],
                                               "phi1.duration": 0.5}})
    discrete = reference.run_discrete(loop, 1.0)
    continuous = reference.run_continuous(loop, 1.0)
    for run in (discrete, continuous):
        assert run.t[_first_sample_on(run, 1)] == 0.5
    difference = reference.state_difference(discrete, continuous)
    assert difference["position"] < 1e-2, difference  # measured 4.1e-3 m


def test_event_switch_in_both_loops():
    # next path: the vertical line x = -6 (phi = -x - 6); the robot starts 1.72 m from it
    # and circles phi1 clockwise towards it (x ≈ -4.9 after ~1.6 s)
    overrides = {"trajectory_manager": {
        "segments": ["phi1", "gate"], "phi1.switch": "event", "phi1.tolerance": 1.1,
        "gate.shape": "line", "gate.angle": math.pi / 2, "gate.offset": -6.0}}
    loop = _loop("q1", overrides)
    discrete = reference.run_discrete(loop, 3.0)
    continuous = reference.run_continuous(loop, 3.0)
    k_d, k_c = _first_sample_on(discrete, 1), _first_sample_on(continuous, 1)
    assert 0.5 < discrete.t[k_d] < 3.0 and abs(k_d - k_c) <= 2
    # at the switch the robot is at the tolerance from the gate: x = -6 + 1.1
    assert discrete.position[k_d][0] == pytest.approx(-4.9, abs=1e-3)
    assert continuous.position[k_c][0] == pytest.approx(-4.9, abs=1e-3)
    assert discrete.position[k_d - 1][0] > -4.9


def _final_window(run: reference.Run, seconds: float = 1.0) -> reference.Run:
    return run.slice(run.t >= run.t[-1] - seconds)


def test_q2_converges_to_the_path_the_speed_and_the_seeds_target_attitude():
    loop = _loop("q2")
    run = reference.run_discrete(loop, 15.0)
    assert abs(run.phi1[0]) == 76.0 and abs(run.phi2[0]) == 10.0
    end = _final_window(run)
    assert np.abs(end.phi1).max() < 1e-3  # m² (x² + y² - 400)
    assert np.abs(end.phi2).max() < 1e-3  # m
    assert np.abs(end.speed_error).max() < 1e-3  # m/s
    # the published orientation converges to R_des = exp(S(n_des)), not another attitude
    target = attitude.rotvec_to_matrix(np.ones(3) / math.sqrt(3.0))
    start = attitude.quat_to_matrix(run.quaternion[0])
    final = attitude.quat_to_matrix(run.quaternion[-1])
    assert attitude.geodesic_angle(start, target) > 0.8
    assert attitude.geodesic_angle(final, target) < 1e-6
    assert end.attitude_error.max() < 1e-6


def test_q3_converges_to_the_path_and_the_speed_from_off_the_path():
    loop = _loop("q3", {"plant": {"initial_position": [20.005, 0.0, 10.0]}})  # 5 mm outside
    run = reference.run_discrete(loop, 20.0)
    assert run.phi1[0] == pytest.approx(0.200025)
    end = _final_window(run)
    assert np.abs(end.phi1).max() < 1e-3 * abs(run.phi1[0]) * 10
    assert np.abs(end.phi2).max() < 1e-3
    assert np.abs(end.speed_error).max() < 2e-3
    # the attitude error decreases (the seed's Q3 law is slow: k_w (1 - nᵀn_c))
    assert end.attitude_error.max() < 0.5 * run.attitude_error[0]


def test_a_diverging_loop_is_reported_not_integrated_with_inf():
    # q1_fast without its speed limit: the return to phi3 from ~45 m past it at 80 s diverges
    # at 1 kHz. Started just before the switch, on the line 45 m past phi3's centre; the
    # force limit is lifted so the divergence, not the command gate, is what is tested.
    start = {"initial_position": [31.6, 51.2, 0.0]}
    loop = _loop("q1_fast", {
        "trajectory_manager": {"max_speed": 0.0, "segments": ["phi3"]},
        "plant": {**start, "max_force": 1e15}})
    with pytest.raises(reference.LoopDiverged, match="diverged at t =") as info:
        reference.run_discrete(loop, 1.0)
    divergence = info.value.divergence
    assert divergence.quantity in ("position", "speed")
    assert not divergence.value <= divergence.limit
    assert divergence.parameter in str(info.value)
    samples = info.value.run
    assert 0 < len(samples) and np.isfinite(samples.position).all()
    # every recorded state is inside the envelope; the one after the last is not
    assert np.linalg.norm(samples.velocity, axis=1).max() <= loop.plant.envelope.speed
    assert np.linalg.norm(samples.position, axis=1).max() <= loop.plant.envelope.position
    assert info.value.t == pytest.approx(samples.t[-1] + loop.plant.dt)
    # with the preset's limit the same start converges
    limited = _loop("q1_fast", {"trajectory_manager": {"segments": ["phi3"]}, "plant": start})
    run = reference.run_discrete(limited, 4.0)
    assert not run.command_rejected.any()
    assert np.linalg.norm(run.velocity, axis=1).max() < 20.001  # measured 20.00009 m/s
    # and settles at the seed's offset φ* = -ṡ_d sin θ / (k_e ‖∇φ3‖²), ‖∇φ3‖ = 12 on φ3
    assert run.phi1[-1] == pytest.approx(-5.0 * math.sin(math.pi / 4) / (10.0 * 144.0),
                                         rel=1e-3)


def test_the_envelope_is_the_plant_parameter_and_the_initial_state_is_checked_too():
    loop = _loop("q2", {"plant": {"envelope_position": 10.0}})  # starts 18 m from the origin
    with pytest.raises(reference.LoopDiverged, match="envelope_position = 10 m") as info:
        reference.run_discrete(loop, 0.1)
    assert info.value.t == 0.0 and len(info.value.run) == 0
    assert info.value.divergence.value == pytest.approx(18.0)
    # a speed limit just below the Q2 transient's peak (21.1 m/s at ~1.5 s) trips there
    loop = _loop("q2", {"plant": {"envelope_speed": 15.0}})
    with pytest.raises(reference.LoopDiverged) as info:
        reference.run_discrete(loop, 5.0)
    assert info.value.divergence.quantity == "speed"
    speeds = np.linalg.norm(info.value.run.velocity, axis=1)
    assert speeds.max() <= 15.0 and speeds[-1] > 14.0


@pytest.mark.parametrize("policy", ["hold", "zero"])
def test_commands_above_the_limit_are_replaced_per_the_plant_policy(policy):
    # Q2 from its state at 0.4 s: |F| rises from 62 N to a local peak of 136 N at ~0.7 s.
    # With max_force = 120 N the samples above it are rejected and the plant integrates the
    # last valid force (hold) or none (zero).
    warm = reference.run_discrete(_loop("q2"), 0.4)
    start = {"initial_position": warm.position[-1].tolist(),
             "initial_velocity": warm.velocity[-1].tolist()}
    loop = _loop("q2", {"plant": {**start, "max_force": 120.0, "invalid_command": policy}})
    run = reference.run_discrete(loop, 0.5)
    rejected = run.command_rejected
    np.testing.assert_array_equal(rejected, np.linalg.norm(run.force, axis=1) > 120.0)
    assert rejected.any() and not rejected[0]
    last_valid = np.zeros(3)
    for k in range(len(run) - 1):  # what moved the state over [t_k, t_k+1]
        if not rejected[k]:
            last_valid = run.force[k]
        applied = run.force[k] if not rejected[k] else (
            last_valid if policy == "hold" else np.zeros(3))
        expected = run.velocity[k] + loop.plant.dt * applied / loop.plant.params.mass
        np.testing.assert_allclose(run.velocity[k + 1], expected, rtol=0, atol=1e-12)


def test_q1_preset_passes_both_switches_at_1khz_without_a_jump():
    """The q1 initial state is chosen so that the 80 s switch finds the robot on φ3 (see
    scenarios.py); from most other starts the sampled loop jumps at ~10⁴ m/s or diverges."""
    run = q1_run()
    assert run.t[_first_sample_on(run, 1)] == 60.0 and run.t[_first_sample_on(run, 2)] == 80.0
    assert np.linalg.norm(run.velocity, axis=1).max() < 10.0  # measured 8.5 m/s (at 60.1 s)
    on_phi3 = run.slice(run.segment == 2)
    assert np.abs(on_phi3.phi1).max() < 0.5  # m²; i.e. within 0.02 m of φ3 throughout


# --------------------------------------------------------------------------- stiff fields
#
# Near a path the field's normal component is −λ·n for a normal offset n from the steady
# state: λ = k_e‖∇φ‖² in Q1 (‖∇φ3‖ = 2r = 12 on φ3: 1440 s⁻¹), K_φ‖∇φ1‖² in Q3 (‖∇φ1‖ = 40
# on the cylinder: 1600 s⁻¹; at y = 0 ∇φ1 ⊥ ∇φ2, so φ1 is a mode of its own there). The
# command a = v̄̇ − k_q(q̇ − v̄) then has the normal component a_n = −λ ṅ − k_q(ṅ + λ n):
# continuous time n̈ + (λ + k_q) ṅ + k_q λ n = 0, roots −λ and −k_q. The plant holds a_n over
# the step and integrates translation exactly, so the sampled loop is the map
#     n⁺ = n + dt·ṅ + ½dt²·a_n,   ṅ⁺ = ṅ + dt·a_n,
# whose fast root is ≈ 1 − λ·dt: stable only for λ·dt ≲ 2.


def _zoh_normal_map(lam: float, k_q: float, dt: float) -> np.ndarray:
    """The sampled loop's normal dynamics (n, ṅ) -> (n⁺, ṅ⁺), derived above."""
    a_n = np.array([-k_q * lam, -(lam + k_q)])  # a_n = a_n · (n, ṅ)
    return np.array([[1.0, dt], [0.0, 1.0]]) + np.outer([0.5 * dt * dt, dt], a_n)


def _q1_phi3_offset() -> float:
    """φ3's steady offset, the root near 0 of 4 k_e φ (r² + φ) = −ṡ_d sin θ (ṡ_d = 2)."""
    c = 2.0 * math.sin(math.pi / 4) / (4.0 * 10.0)
    return (-36.0 + math.sqrt(36.0 ** 2 - 4.0 * c)) / 2.0


def _stiff_case(name: str, step: float) -> tuple[dict, np.ndarray, float, float]:
    """(overrides, start position, φ at steady state, λ) for an outward ``step`` (m) off the
    preset's stiff path, from a state on it: q1 on φ3 at 82 s of the preset run (2 s after
    its switch: settled), q3 at its own start on the curve. λ is the linearisation of
    φ̇ = −ṡ_d sin θ − 4k_e(r² + φ)φ (q1) and of φ̇1 = −4K_φ(x² + y²)φ1 (q3, at y = 0)."""
    if name == "q1":
        run = q1_run()
        k = sample_at(run, 82.0)
        centre = np.array([10.0, 10.0, 0.0])
        outward = (run.position[k] - centre) / np.linalg.norm(run.position[k] - centre)
        steady = _q1_phi3_offset()
        return ({"trajectory_manager": {"segments": ["phi3"]}},
                run.position[k] + step * outward, steady, 4.0 * 10.0 * (36.0 + 2.0 * steady))
    return {}, np.array([20.0 + step, 0.0, 10.0]), 0.0, 4.0 * 1.0 * 20.0 ** 2


def _started(name: str, dt: float, step: float
             ) -> tuple[config.LoopConfig, np.ndarray, float, float]:
    """The stiff case's loop at dt from its start with q̇ = the field there (q̇ − v̄ = 0);
    also the start, φ* and λ."""
    overrides, start, steady, lam = _stiff_case(name, step)
    loop = _loop(name, overrides)
    path = loop.trajectory.segments[0].path
    at_rest = plant.Measurement(xyz(start), (0.0, 0.0, 0.0, 1.0), ZERO, ZERO)
    field = controllers.law_setpoint(loop.trajectory, path, at_rest).velocity  # v̄(q) only
    started = _loop(name, {**overrides, "plant": {
        "initial_position": start.tolist(), "initial_velocity": list(field), "dt": dt}})
    return started, start, steady, lam


@pytest.mark.parametrize("name", ["q1", "q3"])
def test_the_stiff_field_decays_at_the_derived_normal_rate(name: str) -> None:
    """In continuous time q̇ − v̄ stays 0 (it decays at k_q from 0), so φ follows the field's
    own flow and φ − φ* decays at λ: 1440 s⁻¹ on φ3 of Q1, 1600 s⁻¹ in Q3. Fitted over 5 ms
    (a factor e^(−7)); the linearisation is off by |φ − φ*|/r² ≤ 3.3e-4 (1 mm: Δφ = 0.012 on
    φ3, 0.04 in Q3) and the solver (rtol 1e-10) adds nothing visible, hence 1e-3."""
    loop, _, steady, lam = _started(name, 0.001, 1e-3)
    assert lam == pytest.approx({"q1": 1440.0, "q3": 1600.0}[name], rel=1e-4)
    run = reference.run_continuous(loop, 0.005, t_eval=np.linspace(0.0, 0.005, 11))
    slope = np.polyfit(run.t, np.log(np.abs(run.phi1 - steady)), 1)[0]
    assert -slope == pytest.approx(lam, rel=1e-3)


@pytest.mark.parametrize("name", ["q1", "q3"])
@pytest.mark.parametrize("dt", [0.001, 0.002])
def test_the_sampled_field_follows_the_zoh_model_stable_at_1khz_unstable_at_500hz(
        name: str, dt: float) -> None:
    """The discrete loop's φ − φ* step by step against the map derived above, after a 10 µm
    step: its fast root is −0.445 (q1) / −0.600 (q3) at 1 kHz (λ·dt = 1.44 / 1.6 < 2),
    −1.90 / −2.20 at 500 Hz (λ·dt = 2.88 / 3.2 > 2), where the loop diverges. Compared
    while |φ − φ*| ≤ 10·Δφ0 (at 500 Hz: 4 or 5 steps). The map linearises
    ‖∇φ‖² = 4(r² + φ), off by |φ − φ*|/r² ≤ 3.3e-5 there; the 1e-3 tolerance (of the
    largest |φ − φ*| compared) is ≥ 5× the worst seen (1.8e-4, q1 at 500 Hz, whose map
    amplifies errors ~4× per step) and a λ off by 0.3 % already exceeds it (1 %: ≥ 1.1e-2)."""
    sampled, start, steady, lam = _started(name, dt, 1e-5)
    k_q = sampled.translational.k_q
    fast = min(np.linalg.eigvals(_zoh_normal_map(lam, k_q, dt)).real)
    expected_fast = {("q1", 0.001): -0.445, ("q3", 0.001): -0.600,
                     ("q1", 0.002): -1.900, ("q3", 0.002): -2.201}[name, dt]
    assert fast == pytest.approx(expected_fast, abs=1e-3)
    assert (lam * dt < 2.0) == (abs(fast) < 1.0) == (dt == 0.001)

    steps = 40
    try:
        run = reference.run_discrete(sampled, steps * dt)
        assert dt == 0.001, "500 Hz should have left the envelope"
    except reference.LoopDiverged as diverged:
        assert dt == 0.002, f"1 kHz diverged: {diverged}"
        run = diverged.run
    deviation = run.phi1 - steady
    # The model in φ units (φ − φ* ≈ ‖∇φ‖·n): from (φ − φ*, ∇φ·q̇) of the first sample.
    path = sampled.trajectory.segments[0].path
    gradient = (path.phi.gradient(start[:2]) if name == "q1" else path.phi1.gradient(start))
    rate = float(gradient @ run.velocity[0][:len(gradient)])
    x = np.array([deviation[0], rate])
    model = []
    for _ in range(len(run)):
        model.append(x[0])
        x = _zoh_normal_map(lam, k_q, dt) @ x
    model = np.array(model)
    linear = np.abs(model) <= 10.0 * abs(deviation[0])
    linear &= np.cumprod(linear).astype(bool)  # up to the first sample beyond
    assert linear.sum() >= 4
    np.testing.assert_allclose(deviation[linear], model[linear], rtol=0,
                               atol=1e-3 * np.abs(model[linear]).max())
    if dt == 0.001:
        assert abs(deviation[-1]) < abs(deviation[0])  # and it keeps converging


def test_the_presets_diverge_at_500_hz_on_their_own_stiff_segments():
    """Unmodified presets at dt = 2 ms: q3 from its own start (on the curve, at rest), q1
    through its own 80 s switch onto φ3, started from the preset's 1 kHz state at 79.9 s
    with the remaining 0.1 s on the line (the schedule shifted, the gains the preset's).
    At 1 ms the same restart reproduces the preset run exactly and settles on φ3."""
    with pytest.raises(reference.LoopDiverged) as q3:
        reference.run_discrete(_loop("q3", {"plant": {"dt": 0.002}}), 1.0)
    assert q3.value.t < 0.2  # fast root −2.2: rounding grows to the envelope in ~50 steps

    run = q1_run()
    k = sample_at(run, 79.9)
    restart = {"trajectory_manager": {"segments": ["phi2", "phi3"], "phi2.duration": 0.1},
               "plant": {"initial_position": run.position[k].tolist(),
                         "initial_velocity": run.velocity[k].tolist()}}
    with pytest.raises(reference.LoopDiverged) as q1:
        reference.run_discrete(_loop("q1", {**restart, "plant": {
            **restart["plant"], "dt": 0.002}}), 1.0)
    assert 0.1 < q1.value.t < 0.3  # after the switch onto φ3, not before
    same = reference.run_discrete(_loop("q1", restart), 1.0)
    np.testing.assert_array_equal(same.position, run.position[k:k + 1001])
    # 1 kHz: the switch leaves φ3 − φ* = 0.26 with the robot at line speed, i.e. mostly on
    # the slow root (−k_q = −7/s): 3 s later 0.26·e^(−21) ≈ 2e-10 of it is left.
    assert abs(run.phi1[-1] - _q1_phi3_offset()) < 1e-9


def test_the_normalized_field_is_stable_at_100_hz_where_the_seeds_diverges():
    """normalized: u_e = −k_e (φ/‖∇φ‖) ∇φ/‖∇φ‖ makes the normal mode k_e = 10 s⁻¹ whatever the
    path (λ·dt = 0.1 at 100 Hz); the seed's field on φ3 has λ·dt = 14.4. From the q1 run's
    state at the 80 s switch, on φ3 only, at dt = 10 ms."""
    run = q1_run()
    k = sample_at(run, 80.0)
    start = {"initial_position": run.position[k].tolist(),
             "initial_velocity": run.velocity[k].tolist(), "dt": 0.01}
    overrides = {"trajectory_manager": {"segments": ["phi3"]}, "plant": start}
    with pytest.raises(reference.LoopDiverged):
        reference.run_discrete(_loop("q1", overrides), 3.0)
    normalized = reference.run_discrete(_loop("q1", {
        **overrides, "trajectory_manager": {"segments": ["phi3"], "normalized": True}}), 3.0)
    # steady offset of the normalized field: φ̇ = −ṡ_d sin θ − k_e φ = 0
    assert normalized.phi1[-1] == pytest.approx(-2.0 * math.sin(math.pi / 4) / 10.0, rel=1e-3)
