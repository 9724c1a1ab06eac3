"""Presets: the seed's gains, the committed parameter files, and the params-file loader."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from trajstab_ros.core import config, scenarios, schema
from trajstab_ros.core.scenarios import ScenarioError

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"


@pytest.mark.parametrize("name", sorted(scenarios.SCENARIOS))
def test_committed_yaml_equals_what_the_preset_generates(name):
    committed = (CONFIG_DIR / f"{name}.yaml").read_text()
    assert committed == scenarios.params_yaml(scenarios.get_scenario(name)), (
        f"config/{name}.yaml is stale: regenerate with "
        "trajstab_ros.core.scenarios.write_params_file")


def _canonical(params_by_node):
    return {node: schema.validate_node(node, values) for node, values in
            params_by_node.items()}


@pytest.mark.parametrize("name", sorted(scenarios.SCENARIOS))
def test_loading_the_yaml_gives_back_the_preset(name):
    loaded = scenarios.load_params_file(CONFIG_DIR / f"{name}.yaml")
    preset = scenarios.get_scenario(name)
    assert _canonical(loaded) == _canonical(preset.parameters)
    loop = config.loop_config_from_parameters(loaded)
    assert loop.plant.duration == preset.duration
    assert loop.plant.dt == scenarios.CONTROL_DT


def test_q1_presets_have_the_seed_values():
    for name, speed, duration in (("q1", 2.0, 450.0), ("q1_fast", 5.0, 300.0)):
        loop = config.loop_config_from_parameters(scenarios.get_scenario(name).parameters)
        gains = loop.trajectory.field
        assert (gains.speed, gains.k_e, gains.theta) == (speed, 10.0, math.pi / 4)
        assert loop.translational.k_q == 7.0 and loop.plant.duration == duration
        assert loop.translational.mass == loop.plant.params.mass
        phi1, phi2, phi3 = (s.path.phi for s in loop.trajectory.segments)
        q = np.array([0.3, -1.2])
        assert phi1.value(q) == pytest.approx((q[0] + 7) ** 2 + (q[1] + 5) ** 2 - 6.25)
        assert phi2.value(q) == pytest.approx(
            -math.sin(math.pi / 3) * q[0] + math.cos(math.pi / 3) * q[1] + 1.4)
        assert phi3.value(q) == pytest.approx((q[0] - 10) ** 2 + (q[1] - 10) ** 2 - 36)
        assert [s.duration for s in loop.trajectory.segments[:2]] == [60.0, 20.0]


def test_q2_and_q3_presets_have_the_seed_values():
    q2 = config.loop_config_from_parameters(scenarios.get_scenario("q2").parameters)
    g = q2.trajectory.task_space
    assert (g.speed, g.k_s, g.k1_e1, g.k2_e1, g.k1_e2, g.k2_e2) == (5.0, 50, 1, 10, 1, 10)
    assert (q2.attitude.law, q2.attitude.q2.k_r, q2.attitude.q2.k_omega) == ("q2", 50, 20)
    assert q2.translational.k_q == 0.0
    q3 = config.loop_config_from_parameters(scenarios.get_scenario("q3").parameters)
    p = q3.trajectory.passivity
    assert (p.speed, p.k_phi) == (1.0, (1.0, 1.0, 1.0))
    assert q3.translational.mass * q3.translational.k_q == pytest.approx(1.0)  # K_v = 1
    assert (q3.attitude.law, q3.attitude.q3.k_w, q3.attitude.q3.k_omega) == ("q3", 3, 10)
    for loop in (q2, q3):
        assert loop.plant.params.mass == 2.3
        np.testing.assert_array_equal(loop.plant.params.inertia, 1.7 * np.eye(3))
        np.testing.assert_allclose(loop.attitude.target_rotvec, np.ones(3) / math.sqrt(3))
        curve = loop.trajectory.segments[0].path
        q = np.array([3.0, -4.0, 2.5])
        assert curve.phi1.value(q) == pytest.approx(9 + 16 - 400)
        assert curve.phi2.value(q) == pytest.approx(2.5 - 4.0 - 10)


def test_params_file_roundtrip_of_a_modified_scenario(tmp_path):
    scenario = scenarios.get_scenario("q2").with_parameters(
        {"trajectory_manager": {"k_s": 25.0}, "plant": {"duration": 3.0}})
    path = scenarios.write_params_file(scenario, tmp_path)
    loaded = scenarios.load_params_file(path)
    assert loaded["trajectory_manager"]["k_s"] == 25.0
    assert loaded["trajectory_manager"]["curve.surface1.shape"] == "cylinder"
    assert scenario.duration == 3.0


def test_wildcard_and_leading_slash_node_names(tmp_path):
    text = ("/**:\n  ros__parameters:\n    use_sim_time: true\n"
            "/plant:\n  ros__parameters:\n    mass: 3.0\n")
    loaded = scenarios.parse_params_yaml(text)
    assert loaded == {"plant": {"use_sim_time": True, "mass": 3.0}}


@pytest.mark.parametrize("text, problem", [
    ("plant: [1, 2", "not valid yaml"),
    ("- 1\n- 2\n", "expected a mapping"),
    ("", "expected a mapping"),
    ("plant:\n  mass: 2.0\n", "has no 'ros__parameters'"),
    ("plant:\n  ros__parameters: 3\n", "must be a mapping"),
])
def test_malformed_params_files_give_clear_errors(tmp_path, text, problem):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        scenarios.load_params_file(path)
    assert problem in str(info.value) and str(path) in str(info.value)


def test_missing_file_and_unknown_scenario():
    with pytest.raises(ScenarioError, match="cannot read"):
        scenarios.load_params_file("/nonexistent/params.yaml")
    with pytest.raises(ScenarioError, match="known: q1, q1_fast, q2, q3"):
        scenarios.get_scenario("q4")


@pytest.mark.parametrize("name", sorted(scenarios.SCENARIOS))
def test_preset_transients_stay_far_inside_the_command_limits_and_the_envelope(name):
    """The first 2 s hold the start-up transients (q2 peaks there: 1854 N, 21 m/s). Full
    runs, measured once (schema.PLANT_SPECS): no rejection, no envelope exit, margins
    >= 30x; here at least 10x on the shortened runs."""
    from trajstab_ros.core import reference

    loop = config.loop_config_from_parameters(scenarios.get_scenario(name).parameters)
    run = reference.run_discrete(loop, 2.0)
    assert not run.command_rejected.any() and not run.singular.any()
    peaks = {
        "force": (np.linalg.norm(run.force, axis=1).max(), loop.plant.max_force),
        "torque": (np.linalg.norm(run.torque, axis=1).max(), loop.plant.max_torque),
        "position": (np.linalg.norm(run.position, axis=1).max(),
                     loop.plant.envelope.position),
        "speed": (np.linalg.norm(run.velocity, axis=1).max(), loop.plant.envelope.speed),
        "angular_rate": (np.linalg.norm(run.angular_velocity, axis=1).max(),
                         loop.plant.envelope.angular_rate),
    }
    for quantity, (peak, limit) in peaks.items():
        assert peak * 10.0 <= limit, (quantity, peak, limit)
