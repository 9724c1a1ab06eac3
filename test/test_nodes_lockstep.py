"""The four nodes in one process, in lockstep: the same numbers as core.reference.run_discrete,
every state answered exactly once, convergence as the core predicts; run-time parameters.

Short horizons at the presets' 1 kHz; every expectation comes from the core's discrete loop
run with the same parameters.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from trajstab_ros.contract import codec, ports, topics
from trajstab_ros.core import attitude, scenarios
from trajstab_ros.core.config import loop_config_from_parameters
from trajstab_ros.core.plant import make_state, rotate_inverse
from trajstab_ros.core.reference import Run, run_discrete
from trajstab_ros.nodes.collector import RunData
from trajstab_ros.nodes.graph import Graph, build_graph, run_lockstep

DT_NS = 1_000_000  # the presets' 1 ms
POSITION_TOLERANCE = 1e-9  # m, issue 4


def scenario_parameters(name: str, duration: float, **overrides) -> dict:
    """A preset's per-node parameters with a short duration and {node: {...}} overrides."""
    overrides.setdefault("plant", {})
    overrides["plant"] = {"duration": duration, **overrides["plant"]}
    scenario = scenarios.get_scenario(name).with_parameters(overrides)
    return {node: dict(values) for node, values in scenario.parameters.items()}


def start_graph(spinner, parameters: dict) -> Graph:
    graph = build_graph(spinner.context, parameters)
    for node in graph.nodes:
        spinner.add(node)
    return graph


def assert_exact_message_flow(data: RunData, samples: int, torque: bool) -> None:
    """Every topic carries stamps 0, dt, ..., N·dt once each, in order: nothing lost,
    duplicated or answered out of step."""
    expected = np.arange(samples, dtype=np.int64) * DT_NS
    for topic in ("pose", "twist", "error", "force") + (("torque",) if torque else ()):
        np.testing.assert_array_equal(getattr(data, f"{topic}_stamps"), expected,
                                      err_msg=f"stamps on {topic}")
    if not torque:
        assert len(data.torque_stamps) == 0


def assert_matches_reference(data: RunData, ref: Run, torque: bool) -> None:
    np.testing.assert_allclose(data.position, ref.position, rtol=0, atol=POSITION_TOLERANCE)
    np.testing.assert_allclose(data.velocity, ref.velocity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(data.quaternion, ref.quaternion, rtol=0, atol=1e-9)
    np.testing.assert_allclose(data.angular_velocity, ref.angular_velocity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(data.error, np.column_stack(
        [ref.phi1, ref.phi2, ref.speed_error]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(data.force, ref.force, rtol=0, atol=1e-9)
    if torque:
        np.testing.assert_allclose(data.torque, ref.torque, rtol=0, atol=1e-9)


def attitude_errors(quaternions: np.ndarray, target_rotvec) -> np.ndarray:
    """Geodesic angle (rad) from each published orientation to the target (core helpers)."""
    target = attitude.rotvec_to_matrix(np.array(target_rotvec, dtype=float))
    return np.array([attitude.geodesic_angle(attitude.quat_to_matrix(q), target)
                     for q in quaternions])


def shrinks(series: np.ndarray, factor: float) -> bool:
    """max |x| over the last quarter < factor · max |x| over the first quarter."""
    quarter = len(series) // 4
    return np.abs(series[-quarter:]).max() < factor * np.abs(series[:quarter]).max()


# --------------------------------------------------------------------------- Q2 / Q3


@pytest.mark.parametrize("name, duration", [("q2", 2.0), ("q3", 1.0)])
def test_q2_q3_lockstep_equals_the_discrete_reference_and_converges(
        spinner, name: str, duration: float) -> None:
    parameters = scenario_parameters(name, duration)
    graph = start_graph(spinner, parameters)
    result = run_lockstep(graph, spinner.executor, timeout=120.0)
    ref = run_discrete(loop_config_from_parameters(parameters))

    samples = int(round(duration * 1e9 / DT_NS)) + 1
    assert len(ref) == samples
    assert result.steps == samples - 1
    assert graph.plant.stats.timeouts == 0 and graph.plant.stats.stale == 0
    assert_exact_message_flow(result.data, samples, torque=True)
    assert_matches_reference(result.data, ref, torque=True)
    assert result.data.segments == ["curve"]

    target = parameters["attitude_controller"]["target_rotvec"]
    angle = attitude_errors(result.data.quaternion, target)
    np.testing.assert_allclose(angle, ref.attitude_error, rtol=0, atol=1e-9)
    assert angle[0] == pytest.approx(ref.attitude_error[0])  # starts at n0, not at the target
    phi1, phi2, speed_error = result.data.error.T
    if name == "q2":
        # Task-space law: both path errors, the speed error and the attitude error decay.
        for series in (phi1, phi2, speed_error, angle):
            assert shrinks(series, 0.5)
    else:
        # Passivity law from rest on the curve: the speed error decays at K_v/m ≈ 0.43/s,
        # the attitude converges, the path errors stay near zero.
        assert shrinks(speed_error, 0.8)
        assert shrinks(angle, 0.8)
        assert np.abs(phi1).max() < 1e-3 and np.abs(phi2).max() < 1e-3


# --------------------------------------------------------------------------- Q1


def test_q1_passes_both_switches_and_settles_on_each_path(spinner) -> None:
    # q1_fast (ṡ_d = 5) with the schedule shortened from 60 s / 20 s to 0.5 s / 0.5 s.
    # (At ṡ_d = 2 the robot is still far from φ3 at t = 1 s and the cubic field diverges at
    # 1 kHz, as run_discrete says too.)
    parameters = scenario_parameters("q1_fast", 2.5, trajectory_manager={
        "phi1.duration": 0.5, "phi2.duration": 0.5})
    graph = start_graph(spinner, parameters)
    assert graph.attitude_controller is None
    result = run_lockstep(graph, spinner.executor, timeout=120.0)
    ref = run_discrete(loop_config_from_parameters(parameters))

    samples = len(ref)
    assert_exact_message_flow(result.data, samples, torque=False)
    assert_matches_reference(result.data, ref, torque=False)
    assert result.data.segments == ["phi1", "phi2", "phi3"]
    t = result.data.pose_stamps / 1e9
    np.testing.assert_array_equal(ref.segment, np.searchsorted([0.5, 1.0], t, side="right"))
    assert np.all(result.data.position[:, 2] == 0.0)

    phi = result.data.error[:, 0]
    for start, end in ((0.0, 0.5), (0.5, 1.0), (1.0, 2.5)):
        on_segment = phi[(t >= start) & (t < end)]
        # Settling: the error at the end of the segment's time is a small part of its
        # value when the segment began (the field drives φ -> 0 on every path).
        assert abs(on_segment[-1]) < 0.1 * abs(on_segment[0]), (start, end)
    assert abs(phi[-1]) < 0.01


def _phi3(position: np.ndarray) -> np.ndarray:
    """The seed's φ3 = (x − 10)² + (y − 10)² − 36 at each row."""
    return (position[:, 0] - 10.0) ** 2 + (position[:, 1] - 10.0) ** 2 - 36.0


def test_q1_seed_law_passes_both_switches_in_the_graph(spinner) -> None:
    """The q1 preset as the seed has it (ṡ_d = 2, k_e = 10, k_q = 7, θ = π/4, no speed
    limit), from its own start, with the schedule shortened: 1 s on φ1 (it settles in
    0.59 s), then the line until the robot, moving along it at 1.414 m/s, crosses φ3 (as the
    preset does at 80 s), then 1 s on φ3. φ1 and the line do not meet (4.96 m between the
    line and φ1's centre, radius 2.5), so the first switch is ≥ 2.46 m from the line, whose
    linear field (rate k_e = 10/s) takes that at 1 kHz; the second finds the robot on φ3,
    where the cubic field is stiff (1440/s) and only a robot already on φ3 stays stable."""
    on_phi1 = 1.0
    # Plan the line's duration with the core loop: the first sample inside φ3 on the line.
    plan = run_discrete(loop_config_from_parameters(scenario_parameters(
        "q1", on_phi1 + 12.0, trajectory_manager={"phi1.duration": on_phi1,
                                                   "phi2.duration": 30.0})))
    inside = np.flatnonzero((plan.segment == 1) & (_phi3(plan.position) < 0.0))
    assert inside.size, "the robot never reached φ3 along the line"
    on_line = round(float(plan.t[inside[0]]) - on_phi1, 3)
    parameters = scenario_parameters("q1", on_phi1 + on_line + 1.0, trajectory_manager={
        "phi1.duration": on_phi1, "phi2.duration": on_line})
    tm, tc = parameters["trajectory_manager"], parameters["translational_controller"]
    assert (tm["speed"], tm["k_e"], tm["theta"], tc["k_q"]) == (2.0, 10.0, math.pi / 4, 7.0)
    assert tm["max_speed"] == 0.0 and not tm["normalized"]

    graph = start_graph(spinner, parameters)
    result = run_lockstep(graph, spinner.executor, timeout=240.0)
    ref = run_discrete(loop_config_from_parameters(parameters))
    assert_exact_message_flow(result.data, len(ref), torque=False)
    assert_matches_reference(result.data, ref, torque=False)
    assert result.data.segments == ["phi1", "phi2", "phi3"]
    t = result.data.pose_stamps / 1e9
    switches = [on_phi1, on_phi1 + on_line]
    np.testing.assert_array_equal(ref.segment, np.searchsorted(switches, t, side="right"))

    phi = result.data.error[:, 0]
    first, second = (int(np.searchsorted(t, s - 1e-9)) for s in switches)
    # Settled on φ1 at its end (d = |φ|/‖∇φ1‖ < 1 cm, ‖∇φ1‖ ≈ 5), on the line at its steady
    # offset −ṡ_d sin θ/k_e (‖∇φ2‖ = 1; rate 10/s for 11 s: e^(−110)), and the second switch
    # finds the robot within 1 mm of φ3 (|φ3| < 2·6·0.001).
    assert abs(phi[first - 1]) < 0.01 * 5.0
    assert phi[second - 1] == pytest.approx(-2.0 * math.sin(math.pi / 4) / 10.0, rel=1e-9)
    assert abs(phi[second]) < 0.012
    # On φ3 the error approaches the offset, the root of 4k_e φ(36 + φ) = −ṡ_d sin θ; q̇ − v̄
    # decays at k_q = 7/s from the switch, so after 1 s it is within e^(−7) ≈ 1e-3 of the
    # way there (1e-4 of φ3 ≈ 8 µm).
    offset = (-36.0 + math.sqrt(36.0 ** 2 - 4.0 * 2.0 * math.sin(math.pi / 4) / 40.0)) / 2.0
    assert abs(phi[-1] - offset) < 1e-4
    assert np.linalg.norm(result.data.velocity, axis=1).max() < 10.0  # no jump (8.0 m/s)


# --------------------------------------------------------------------------- realtime


def test_realtime_mode_steps_on_the_wall_timer_with_the_same_nodes(spinner) -> None:
    """100 steps of 1 ms at rate 100 Hz: the states go out 1/rate wall s apart (the run
    takes 1 s, within 10 %), stamped k·dt all the same."""
    rate, samples = 100.0, 101
    parameters = scenario_parameters("q2", 0.1, plant={"mode": "realtime", "rate": rate})
    graph = start_graph(spinner, parameters)
    arrivals: dict[int, float] = {}  # pose stamp (ns) -> monotonic wall s it first arrived
    clock = spinner.add(Node("wall_clock", context=spinner.context))
    ports.subscription(clock, topics.PLANT_POSE, lambda data: arrivals.setdefault(
        codec.decode_stamp(data), time.monotonic()))
    result = run_lockstep(graph, spinner.executor, timeout=30.0)
    data = result.data
    assert result.steps == samples - 1
    # Stamps are still k·dt: realtime changes when the plant steps, not the time base.
    np.testing.assert_array_equal(data.pose_stamps, np.arange(samples) * DT_NS)
    assert np.all(np.isfinite(data.position))
    # The pace: from the first state this subscription saw to the last, one step per tick.
    first, last = min(arrivals), max(arrivals)
    assert last == (samples - 1) * DT_NS
    steps = (last - first) // DT_NS
    assert steps >= 0.75 * samples, sorted(arrivals)[:3]
    wall = arrivals[last] - arrivals[first]
    assert wall == pytest.approx(steps / rate, rel=0.10), (steps, wall)
    # The controllers answered (almost) every state; the plant measured their latency.
    assert min(len(data.force_stamps), len(data.torque_stamps)) >= 0.95 * samples
    assert graph.plant.stats.latency_count > 0
    # Zero-order hold of the latest command, whatever its age: the body moved.
    assert np.linalg.norm(data.position[-1] - data.position[0]) > 0.0


# --------------------------------------------------------------------------- parameters


def _set(spinner, client: AsyncParameterClient, **values) -> list:
    future = client.set_parameters([Parameter(name, value=value)
                                    for name, value in values.items()])
    assert spinner.spin_until(future.done, timeout=10.0)
    return future.result().results


def _get(spinner, client: AsyncParameterClient, *names: str) -> list:
    future = client.get_parameters(list(names))
    assert spinner.spin_until(future.done, timeout=10.0)
    return [parameter_value_to_python(value) for value in future.result().values]


def test_gain_change_through_the_parameter_service_acts_from_the_next_step(spinner) -> None:
    parameters = scenario_parameters("q2", 0.8)
    graph = build_graph(spinner.context, parameters)
    # Everything but the plant spins first: the rejections below happen before t_0.
    for node in graph.nodes:
        if node is not graph.plant:
            spinner.add(node)
    client_node = spinner.add(Node("param_client", context=spinner.context))
    trajectory = AsyncParameterClient(client_node, "trajectory_manager")
    translational = AsyncParameterClient(client_node, "translational_controller")
    plant = AsyncParameterClient(client_node, "plant")
    for client in (trajectory, translational):
        assert client.wait_for_services(timeout_sec=10.0)

    # Invalid values are rejected with a reason naming the parameter; the old value stays.
    rejections = [
        (trajectory, {"k2_e2": -1.0}, "k2_e2"),
        (trajectory, {"k2_e2": math.nan}, "k2_e2"),
        (trajectory, {"k2_e2": "ten"}, "type"),  # rclpy's own check: expected DOUBLE
        (trajectory, {"segments": ["curve", "nope"]}, "unknown segment 'nope'"),
        (trajectory, {"curve.surface1.radius": -20.0}, "curve.surface1.radius"),
        (translational, {"k_q": -1.0}, "k_q"),
    ]
    for client, values, reason in rejections:
        (result,) = _set(spinner, client, **values)
        assert not result.successful, values
        assert reason in result.reason, (values, result.reason)
    assert _get(spinner, trajectory, "k2_e2", "segments", "curve.surface1.radius") == [
        10.0, ["curve"], 20.0]
    # An integer for a double means that double (as `ros2 param set k_s 50` would send).
    (result,) = _set(spinner, trajectory, k_s=50)
    assert result.successful, result.reason
    assert _get(spinner, trajectory, "k_s") == [50.0]
    assert _get(spinner, translational, "k_q") == [0.0]

    # Run, change K_2e2 (task-space gain on e2) through the service mid-run.
    spinner.add(graph.plant)
    (result,) = _set(spinner, plant, dt=0.002)  # read-only: the time base stays
    assert not result.successful and "read-only" in result.reason, result.reason
    assert spinner.spin_until(lambda: graph.plant.step_count >= 300, timeout=60.0)
    k_request = graph.plant.step_count
    (result,) = _set(spinner, trajectory, k2_e2=40.0)
    k_response = graph.plant.step_count
    assert result.successful, result.reason
    assert _get(spinner, trajectory, "k2_e2") == [40.0]
    run = run_lockstep(graph, spinner.executor, timeout=120.0)
    data = run.data
    samples = 801
    assert_exact_message_flow(data, samples, torque=True)

    # The step the new gain first acted on: where the published force leaves the baseline.
    loop = loop_config_from_parameters(parameters)
    baseline = run_discrete(loop)
    changed = np.flatnonzero(np.abs(data.force - baseline.force).max(axis=1) > 0.0)
    assert len(changed) > 0, "the gain change did not change the trajectory"
    k_change = int(changed[0])
    assert k_request <= k_change <= k_response + 1, (k_request, k_change, k_response)

    # The reference with the gain changed at that step: the old loop up to state k, then
    # the new loop from that state on.
    before = run_discrete(loop, duration=k_change * 1e-3)
    m = before.slice(slice(-1, None))
    start = make_state(m.position[0], m.velocity[0], m.quaternion[0],
                       rotate_inverse(m.quaternion[0], m.angular_velocity[0]))
    new_parameters = scenario_parameters("q2", 0.8, trajectory_manager={"k2_e2": 40.0})
    new_loop = loop_config_from_parameters(new_parameters)
    new_loop = dataclasses.replace(
        new_loop, plant=dataclasses.replace(new_loop.plant, initial_state=start))
    after = run_discrete(new_loop, duration=(samples - 1 - k_change) * 1e-3)
    np.testing.assert_allclose(data.position[:k_change + 1], before.position, rtol=0,
                               atol=POSITION_TOLERANCE)
    np.testing.assert_allclose(data.position[k_change:], after.position, rtol=0,
                               atol=POSITION_TOLERANCE)
    np.testing.assert_allclose(data.force[:k_change], baseline.force[:k_change], rtol=0,
                               atol=0)
    np.testing.assert_allclose(data.force[k_change:], after.force, rtol=0, atol=1e-9)
    # ... and it is a visible change of the response.
    assert np.abs(data.position[-1] - baseline.position[-1]).max() > 1e-4
