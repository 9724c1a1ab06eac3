"""Configuration errors: a bad params file gives ONE line naming node, parameter and problem.

Each case writes a preset's params file with one fault, loads it as a node would
(``load_params_file`` -> ``loop_config_from_parameters``) and checks the error text. The
same builders validate a run-time change (``config_from_parameters`` on the candidate
values), so the same faults are rejected then with the same reason.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from trajstab_ros.core import config, scenarios, schema
from trajstab_ros.core.config import ConfigError
from trajstab_ros.core.schema import ParameterError

Params = dict[str, dict]


def _params_file(tmp_path: Path, preset: str, change: Callable[[Params], None]) -> Path:
    scenario = scenarios.get_scenario(preset)
    parameters = {node: dict(values) for node, values in scenario.parameters.items()}
    change(parameters)
    faulty = scenarios.Scenario(scenario.name, scenario.description, scenario.duration,
                                parameters)
    return scenarios.write_params_file(faulty, tmp_path)


def _set(node: str, **values) -> Callable[[Params], None]:
    def change(parameters: Params) -> None:
        parameters[node].update({name.replace("__", "."): v for name, v in values.items()})
    return change


def _remove(node: str, name: str) -> Callable[[Params], None]:
    def change(parameters: Params) -> None:
        del parameters[node][name]
    return change


def _load_error(path: Path) -> ConfigError:
    loaded = scenarios.load_params_file(path)
    with pytest.raises(ConfigError) as info:
        config.loop_config_from_parameters(loaded)
    return info.value


CASES = [
    # unknown segment type (planar and space)
    ("q1", _set("trajectory_manager", phi2__shape="square"), "trajectory_manager",
     "phi2.shape", "'square' is not one of circle, line, ellipse, expression"),
    ("q2", _set("trajectory_manager", curve__surface2__shape="torus"), "trajectory_manager",
     "curve.surface2.shape", "'torus' is not one of cylinder, plane, sphere, expression"),
    # a planar shape on a space curve
    ("q2", _set("trajectory_manager", curve__surface1__shape="circle"), "trajectory_manager",
     "curve.surface1.shape", "'circle' is not one of"),
    # malformed φ expressions
    ("q1", _set("trajectory_manager", phi1__shape="expression",
                phi1__expression="(x+7)**2 + (y+5**2 - 6.25"),
     "trajectory_manager", "phi1.expression", "malformed expression"),
    ("q1", _set("trajectory_manager", phi1__shape="expression",
                phi1__expression="(x+7)**2 + (z+5)**2 - 6.25"),
     "trajectory_manager", "phi1.expression", "unknown symbol 'z'"),
    ("q2", _set("trajectory_manager", curve__surface2__shape="expression",
                curve__surface2__expression="abs(z + y) - 10"),
     "trajectory_manager", "curve.surface2.expression", "not differentiable"),
    ("q1", _set("trajectory_manager", phi3__shape="expression", phi3__expression="  "),
     "trajectory_manager", "phi3.expression", "must not be empty"),
    # missing required values
    ("q1", _remove("trajectory_manager", "phi3.radius"), "trajectory_manager",
     "phi3.radius", "is required (no default) but was not given"),
    ("q1", _remove("trajectory_manager", "phi1.shape"), "trajectory_manager", "phi1.shape",
     "is required (no default) but was not given"),
    ("q2", _remove("trajectory_manager", "segments"), "trajectory_manager", "segments",
     "is required (no default) but was not given"),
    ("q1", _set("trajectory_manager", phi1__shape="expression"), "trajectory_manager",
     "phi1.expression", "is required (no default) but was not given"),
    # gains of the wrong sign, on every node
    ("q1", _set("trajectory_manager", k_e=-10.0), "trajectory_manager", "k_e",
     "must be >= 0 (got -10)"),
    ("q2", _set("trajectory_manager", k2_e1=-10.0), "trajectory_manager", "k2_e1",
     "must be >= 0 (got -10)"),
    ("q3", _set("trajectory_manager", k_phi=[1.0, -1.0, 1.0]), "trajectory_manager", "k_phi",
     "element 1: must be >= 0 (got -1)"),
    ("q1", _set("translational_controller", k_q=-7.0), "translational_controller", "k_q",
     "must be >= 0 (got -7)"),
    ("q2", _set("attitude_controller", k_r=-50.0), "attitude_controller", "k_r",
     "must be >= 0 (got -50)"),
    ("q3", _set("attitude_controller", k_omega=-10.0), "attitude_controller", "k_omega",
     "must be >= 0 (got -10)"),
    # plant: physical parameters and the new robustness limits
    ("q2", _set("plant", mass=0.0), "plant", "mass", "must be > 0 (got 0)"),
    ("q2", _set("plant", max_force=-1.0), "plant", "max_force", "must be >= 0 (got -1)"),
    ("q2", _set("plant", envelope_speed=0.0), "plant", "envelope_speed",
     "must be > 0 (got 0)"),
    ("q2", _set("plant", invalid_command="ignore"), "plant", "invalid_command",
     "'ignore' is not one of hold, zero"),
    ("q2", _set("attitude_controller", diagnostics_period=0.0), "attitude_controller",
     "diagnostics_period", "must be > 0 (got 0)"),
    # a typo is an unknown parameter, not silently ignored
    ("q1", _set("translational_controller", kq=7.0), "translational_controller", "kq",
     "unknown parameter of node 'translational_controller'"),
]


@pytest.mark.parametrize("preset, change, node, parameter, problem", CASES,
                         ids=[f"{c[2]}.{c[3]}" for c in CASES])
def test_a_faulty_params_file_gives_one_line_naming_node_parameter_and_problem(
        tmp_path, preset, change, node, parameter, problem):
    error = _load_error(_params_file(tmp_path, preset, change))
    text = str(error)
    assert "\n" not in text, text
    assert (error.node, error.parameter) == (node, parameter), text
    assert problem in error.problem, text
    assert text == f"{node}: parameter '{parameter}': {error.problem}"


@pytest.mark.parametrize("preset, change, node, parameter, problem", CASES,
                         ids=[f"{c[2]}.{c[3]}" for c in CASES])
def test_the_same_fault_as_a_run_time_change_is_rejected_with_the_same_reason(
        preset, change, node, parameter, problem):
    """What NodeParameters does on ``ros2 param set``: rebuild the node's config from the
    candidate values; a ConfigError is the rejection reason."""
    good = {name: dict(values) for name, values in scenarios.get_scenario(preset)
            .parameters.items()}
    config.config_from_parameters(node, good[node])  # the preset itself is fine
    candidate = {name: dict(values) for name, values in good.items()}
    change(candidate)
    with pytest.raises(ConfigError) as info:
        config.config_from_parameters(node, candidate[node])
    assert (info.value.parameter, "\n" in str(info.value)) == (parameter, False)
    assert problem in info.value.problem


def test_the_committed_presets_load_without_error():
    for name in scenarios.SCENARIOS:
        path = Path(__file__).resolve().parents[1] / "config" / f"{name}.yaml"
        config.loop_config_from_parameters(scenarios.load_params_file(path))


def test_a_malformed_expression_is_a_parameter_error_on_its_own():
    """The check is in the parameter's spec, so validating that one value (as a descriptor
    callback would) already rejects it, naming the parameter."""

    specs = {s.name: s for s in schema.segment_specs("phi1", 2, ["expression"])}
    spec = specs["phi1.expression"]
    assert schema.validate(spec, "(x-10)**2 + (y-10)**2 - 36")
    with pytest.raises(ParameterError) as info:
        schema.validate(spec, "(x-10)**2 + (y-10)**2 - ")
    assert info.value.name == "phi1.expression" and "malformed" in info.value.reason
