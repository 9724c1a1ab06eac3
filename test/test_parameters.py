"""Parameter schema and validation; node parameters -> configs; config errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from trajstab_ros.core import config, scenarios, schema
from trajstab_ros.core.schema import ParameterError, ParamSpec, validate

GAIN = ParamSpec("k_e", "double", 10.0, "gain", low=0.0)
SPEED_LIMIT = ParamSpec("speed", "double", 2.0, "speed", low=-10.0, high=10.0)
COUNT = ParamSpec("wait_for_subscribers", "integer", 1, "count", low=0, high=1000)
FLAG = ParamSpec("normalized", "bool", False, "flag")
MODE = ParamSpec("mode", "string", "lockstep", "mode", choices=("lockstep", "realtime"))
VECTOR = ParamSpec("initial_position", "double_array", (0.0, 0.0, 0.0), "p", lengths=(3,))
INERTIA = schema.node_specs("plant")["inertia"]
NAMES = ParamSpec("segments", "string_array", None, "segments")


@pytest.mark.parametrize("spec, value, reason", [
    (GAIN, -1.0, "must be >= 0"),
    (GAIN, math.nan, "finite"),
    (GAIN, math.inf, "finite"),
    (GAIN, "10", "expected a number"),
    (GAIN, True, "expected a number"),
    (GAIN, [1.0], "expected a number"),
    (SPEED_LIMIT, 11.0, "must be <= 10"),
    (COUNT, 1.5, "expected an integer"),
    (COUNT, -1, "must be >= 0"),
    (FLAG, 1, "expected true or false"),
    (MODE, "fast", "'fast' is not one of lockstep, realtime"),
    (MODE, 3, "expected a string"),
    (VECTOR, [1.0, 2.0], "expected 3 values, got 2"),
    (VECTOR, [1.0, math.nan, 2.0], "element 1: must be finite"),
    (VECTOR, "1 2 3", "expected an array"),
    (INERTIA, [1.0, 2.0, 3.0, 4.0], "expected 3 or 9 values"),
    (INERTIA, [1.0, -2.0, 3.0], "positive definite"),
    (INERTIA, [1.0, 0.0, 3.0], "positive definite"),
    (INERTIA, [1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], "symmetric"),
    (NAMES, None, "is required"),
    (NAMES, ["a", 3], "element 1: expected a string"),
])
def test_each_bad_kind_of_value_is_rejected_with_a_reason(spec, value, reason):
    with pytest.raises(ParameterError) as info:
        validate(spec, value)
    assert info.value.name == spec.name
    assert reason in info.value.reason
    assert spec.name in str(info.value)


def test_good_values_come_back_canonical():
    assert validate(GAIN, 7) == 7.0 and isinstance(validate(GAIN, 7), float)
    assert validate(COUNT, np.int64(3)) == 3
    assert validate(VECTOR, np.array([1, 2, 3])) == (1.0, 2.0, 3.0)
    assert validate(INERTIA, [1.7] * 3) == (1.7, 1.7, 1.7)
    assert validate(MODE, "realtime") == "realtime"


def test_every_spec_is_described_and_expressible_as_a_ros_descriptor():
    for node in schema.NODE_NAMES:
        for spec in schema.node_specs(node).values():
            assert spec.description, spec.name
            for bound in (spec.low, spec.high):
                assert bound is None or (isinstance(bound, (int, float))
                                         and math.isfinite(bound)), spec.name
            if spec.type == "integer":
                assert all(isinstance(b, int) for b in (spec.low, spec.high) if b is not None)
            if not spec.required:
                assert validate(spec, spec.default) is not None, spec.name


def test_segment_specs_depend_on_the_shape():
    circle = {s.name for s in schema.segment_specs("phi1", 2, ["circle"])}
    assert circle == {"phi1.switch", "phi1.duration", "phi1.tolerance", "phi1.shape",
                      "phi1.center", "phi1.radius"}
    space = {s.name for s in schema.segment_specs("curve", 3, ["cylinder", "plane"])}
    assert {"curve.surface1.shape", "curve.surface1.radius", "curve.surface2.normal",
            "curve.surface2.offset"} <= space
    with pytest.raises(ParameterError, match="'sphere' is not one of"):
        schema.segment_specs("phi1", 2, ["sphere"])
    assert schema.shape_parameter_names("curve", 3) == ("curve.surface1.shape",
                                                            "curve.surface2.shape")


def _q1_trajectory() -> dict:
    return dict(scenarios.get_scenario("q1").parameters["trajectory_manager"])


def test_segments_must_name_defined_segments():
    params = {**_q1_trajectory(), "segments": ["phi1", "x"]}
    with pytest.raises(ParameterError) as info:
        schema.validate_node("trajectory_manager", params)
    assert info.value.name == "segments" and info.value.reason == "unknown segment 'x'"
    with pytest.raises(ParameterError, match="listed twice"):
        schema.validate_node("trajectory_manager",
                                 {**_q1_trajectory(), "segments": ["phi1", "phi1"]})


@pytest.mark.parametrize("change, name, reason", [
    ({"phi1.radiuss": 2.0}, "phi1.radiuss", "unknown parameter"),
    ({"phi1.radius": -2.5}, "phi1.radius", "must be >= 0"),
    ({"phi2.angle": "steep"}, "phi2.angle", "expected a number"),
    ({"k_e": -10.0}, "k_e", "must be >= 0"),
    ({"phi3.shape": "square"}, "phi3.shape", "'square' is not one of"),
    ({"phi3.switch": "sometimes"}, "phi3.switch", "not one of time, event"),
])
def test_node_validation_names_the_bad_parameter(change, name, reason):
    with pytest.raises(ParameterError) as info:
        schema.validate_node("trajectory_manager", {**_q1_trajectory(), **change})
    assert info.value.name == name and reason in info.value.reason


def test_missing_required_segment_key_is_reported():
    params = _q1_trajectory()
    del params["phi1.radius"]
    with pytest.raises(ParameterError, match="phi1.radius.*required"):
        schema.validate_node("trajectory_manager", params)


def test_defaults_fill_in_and_ros_builtins_are_ignored():
    values = schema.validate_node("translational_controller", {"use_sim_time": True})
    assert values == {"mass": 2.3, "k_q": 7.0, "diagnostics_period": 1.0,
                      "wait_for_subscribers": 0, "answer_every_held_state": False}


def test_config_error_names_node_parameter_and_problem():
    with pytest.raises(config.ConfigError) as info:
        config.translational_config_from_parameters({"k_q": -7.0})
    assert (info.value.node, info.value.parameter) == ("translational_controller", "k_q")
    assert "translational_controller" in str(info.value) and ">= 0" in str(info.value)
    params = {**_q1_trajectory(), "phi1.shape": "expression", "phi1.expression": "x**2 + w"}
    del params["phi1.center"], params["phi1.radius"]
    with pytest.raises(config.ConfigError) as info:
        config.trajectory_config_from_parameters(params)
    assert info.value.node == "trajectory_manager" and "phi1" in info.value.parameter


def test_loop_config_checks_the_attitude_controller_is_there_exactly_when_expected():
    q2 = scenarios.get_scenario("q2").parameters
    without = {node: values for node, values in q2.items() if node != "attitude_controller"}
    with pytest.raises(config.ConfigError, match="expect_torque"):
        config.loop_config_from_parameters(without)
    with pytest.raises(config.ConfigError, match="no parameters"):
        config.loop_config_from_parameters({"plant": q2["plant"]})


def test_configs_carry_the_parameters():
    loop = config.loop_config_from_parameters(scenarios.get_scenario("q1").parameters)
    assert loop.attitude is None and loop.plant.dt_ns == 1_000_000 and loop.plant.dt == 0.001
    assert [s.name for s in loop.trajectory.segments] == ["phi1", "phi2", "phi3"]
    assert [s.duration for s in loop.trajectory.segments] == [60.0, 20.0, math.inf]
    assert loop.trajectory.gains.k_e == 10.0 and loop.translational.k_q == 7.0
    q2 = config.loop_config_from_parameters(scenarios.get_scenario("q2").parameters)
    np.testing.assert_allclose(q2.plant.initial_state.quaternion,
                               [0.0, math.sin(0.5), 0.0, math.cos(0.5)], atol=1e-15)
    np.testing.assert_array_equal(q2.attitude.inertia, 1.7 * np.eye(3))
