"""Reference loops: the discrete loop is the node computation, it agrees with continuous time
at the preset rate, and the seed's Q2/Q3 loops converge."""
from __future__ import annotations

import math

import numpy as np
import pytest

from trajstab_ros.core import attitude, config, controllers, plant, reference, scenarios


def _loop(name: str, overrides: dict | None = None) -> config.LoopConfig:
    scenario = scenarios.get_scenario(name).with_parameters(overrides or {})
    return config.loop_config_from_parameters(scenario.parameters)


def test_run_discrete_is_exactly_the_per_node_computation():
    loop = _loop("q2")
    run = reference.run_discrete(loop, 0.2)
    logic = controllers.TrajectoryLogic(loop.trajectory)
    state = loop.plant.initial_state
    for k in range(len(run)):
        t = plant.seconds(plant.stamp_ns(k, loop.plant.dt_ns))
        m = plant.measure(state)
        # what the messages carry: float64 copies of the same numbers
        m = plant.Measurement(*(np.array(v.tolist()) for v in (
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


# Discrete (1 kHz, ZOH) vs continuous time from the preset's initial state over 2 s (the
# transients). The sampled loop is first order in dt (see the next test); bounds are ~2x what
# was measured: position (m), velocity (m/s), attitude (rad).
@pytest.mark.parametrize("name, max_position, max_velocity, max_attitude", [
    ("q1", 3e-3, 0.5, 0.0),  # measured 1.33e-3, 0.264 (stiff approach to phi1)
    ("q1_fast", 7e-3, 0.8, 0.0),  # measured 3.68e-3, 0.409
    ("q2", 3e-2, 0.3, 2e-3),  # measured 1.47e-2, 0.159, 7.8e-4 (21 m/s peak)
    ("q3", 3e-4, 3e-4, 1e-3),  # measured 1.08e-4, 7.9e-5, 3.5e-4
])
def test_discrete_loop_agrees_with_continuous_time(name, max_position, max_velocity,
                                                    max_attitude):
    loop = _loop(name)
    discrete = reference.run_discrete(loop, 2.0)
    continuous = reference.run_continuous(loop, 2.0)
    difference = reference.state_difference(discrete, continuous)
    assert difference["position"] < max_position, difference
    assert difference["velocity"] < max_velocity, difference
    assert difference["attitude"] <= max_attitude, difference
    np.testing.assert_array_equal(discrete.segment, continuous.segment)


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
    run = reference.run_discrete(_loop("q1"), 81.0)
    assert run.t[_first_sample_on(run, 1)] == 60.0 and run.t[_first_sample_on(run, 2)] == 80.0
    assert np.linalg.norm(run.velocity, axis=1).max() < 10.0  # measured 8.5 m/s (at 60.1 s)
    on_phi3 = run.slice(run.segment == 2)
    assert np.abs(on_phi3.phi1).max() < 0.5  # m²; i.e. within 0.02 m of φ3 throughout


@pytest.mark.parametrize("name, overrides", [
    # on φ3 (pole k_e‖∇φ3‖² = 1440/s), just outside it
    ("q1", {"trajectory_manager": {"segments": ["phi3"]},
            "plant": {"initial_position": [16.1, 10.0, 0.0]}}),
    # Q3 (pole K_φ‖∇φ1‖² = 1600/s), 5 mm outside the cylinder
    ("q3", {"plant": {"initial_position": [20.005, 0.0, 10.0]}}),
])
def test_the_preset_rate_is_needed_500_hz_diverges_1_khz_converges(name, overrides):
    slow = _loop(name, {**overrides, "plant": {**overrides["plant"], "dt": 0.002}})
    with pytest.raises(reference.LoopDiverged):
        reference.run_discrete(slow, 1.0)
    run = reference.run_discrete(_loop(name, overrides), 3.0)
    assert abs(run.phi1[-1]) < abs(run.phi1[0])
    assert np.linalg.norm(run.velocity, axis=1).max() < 2.0  # no ringing (measured 1.03)
