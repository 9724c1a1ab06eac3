"""What ``trajstab run`` executes: a scenario (preset or ROS parameter file), parameter
files merged over it, ``-p [node.]name:=value`` overrides, ``--duration`` and ``--rate``,
validated into a ``RunSetup``.

Parameters are {node: {flat parameter name: value}} throughout, as ``core.scenarios``
gives them and the nodes declare them.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from trajstab_ros.app.errors import EXIT_USAGE, CliError

if TYPE_CHECKING:
    from trajstab_ros.core.config import LoopConfig

Parameters = dict[str, dict[str, Any]]


@dataclass
class RunSetup:
    """A scenario's name, its parameters and the loop config validated from them."""

    name: str
    parameters: Parameters
    loop: LoopConfig


def add_scenario_argument(parser) -> None:
    """The SCENARIO positional of ``analyze``, ``sweep`` and ``tune`` (argparse)."""
    from trajstab_ros.core.scenarios import SCENARIOS

    parser.add_argument("scenario", metavar="SCENARIO",
                        help=f"one of {', '.join(SCENARIOS)} or a parameter file (.yaml)")


def load_scenario(scenario: str) -> tuple[str, Parameters]:
    """(name, parameters) of a preset or of a ROS parameter file. Usage error if neither."""
    from trajstab_ros.core import scenarios

    if scenario in scenarios.SCENARIOS:
        preset = scenarios.get_scenario(scenario)
        return preset.name, {node: dict(values) for node, values in preset.parameters.items()}
    path = Path(scenario)
    if path.is_file():
        return path.stem, load_params_file(path)
    known = ", ".join(scenarios.SCENARIOS)
    hint = " (no such file)" if any(c in scenario for c in "/.") else ""
    raise CliError(f"unknown scenario '{scenario}'{hint}: expected one of {known} or a ROS "
                   "parameter file", EXIT_USAGE)


def load_params_file(path: Path) -> Parameters:
    """A ROS parameter file (``node: ros__parameters: ...``); usage error if malformed."""
    from trajstab_ros.core.scenarios import ScenarioError
    from trajstab_ros.core.scenarios import load_params_file as load

    try:
        return load(path)
    except ScenarioError as error:
        raise CliError(str(error), EXIT_USAGE) from None


def merge_parameters(base: Parameters, extra: Mapping[str, Mapping[str, Any]]) -> None:
    """Merge ``extra`` into ``base`` in place, node by node (later values win)."""
    for node, values in extra.items():
        base.setdefault(node, {}).update(values)


def parse_value(text: str) -> Any:
    """A ``-p`` value as ROS reads it: yaml (numbers, true/false, [lists], strings);
    ``1e-3`` (yaml 1.1 reads it as text) is taken as a number too."""
    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        return text
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    if isinstance(value, list):
        return [float(v) if isinstance(v, str) and _is_float(v) else v for v in value]
    return value


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def apply_override(parameters: Parameters, text: str) -> list[str]:
    """Apply one ``[node.]name:=value``; returns the nodes it went to.

    Without a node prefix the value goes to every node of the run that declares the
    parameter (``mass`` -> plant and translational_controller)."""
    from trajstab_ros.core import schema

    if ":=" not in text:
        raise CliError(f"-p '{text}': expected [node.]name:=value", EXIT_USAGE)
    name, raw = text.split(":=", 1)
    name = name.strip()
    if not name:
        raise CliError(f"-p '{text}': the parameter name is empty", EXIT_USAGE)
    value = parse_value(raw)
    node, _, rest = name.partition(".")
    if node in schema.NODE_NAMES and rest:
        if node not in parameters:
            raise CliError(f"-p {name}: this run has no node '{node}' (nodes: "
                           f"{', '.join(parameters)})", EXIT_USAGE)
        targets, parameter = [node], rest
    else:
        parameter = name
        targets = [n for n in parameters
                   if parameter in schema.node_specs(n) or parameter in parameters[n]]
        if not targets:
            raise CliError(f"-p {name}: unknown parameter: no node of this run declares it "
                           f"(nodes: {', '.join(parameters)}; prefix a node name to add a "
                           "new segment parameter)", EXIT_USAGE)
    for target in targets:
        parameters[target][parameter] = value
    return targets


def build_setup(scenario: str, params_file: str | None = None,
                overrides: Sequence[str] = (), duration: float | None = None,
                rate: float | None = None) -> RunSetup:
    """``scenario``, then ``params_file`` over it, then each ``-p`` override, then
    ``duration`` (s simulated) and ``rate`` (Hz: dt = 1/rate), validated into a loop
    config. Every problem is a usage error naming the option, node and parameter."""
    name, parameters = load_scenario(scenario)
    return setup_from_parameters(name, parameters, params_file, overrides, duration, rate)


def setup_from_parameters(name: str, parameters: Parameters, params_file: str | None = None,
                          overrides: Sequence[str] = (), duration: float | None = None,
                          rate: float | None = None) -> RunSetup:
    """``build_setup`` from parameters already loaded (a scenario's, or a bag's run
    record); ``parameters`` is changed in place."""
    from trajstab_ros.core import schema
    from trajstab_ros.core.config import ConfigError, loop_config_from_parameters

    if params_file:
        path = Path(params_file)
        if not path.is_file():
            raise CliError(f"--params {params_file}: no such file", EXIT_USAGE)
        merge_parameters(parameters, load_params_file(path))
    for text in overrides:
        apply_override(parameters, text)
    plant = parameters.setdefault(schema.PLANT, {})
    if duration is not None:
        if not (math.isfinite(duration) and duration > 0.0):
            raise CliError(f"--duration {duration:g}: must be a number of seconds > 0",
                           EXIT_USAGE)
        plant["duration"] = duration
    if rate is not None:
        if not (math.isfinite(rate) and rate > 0.0):
            raise CliError(f"--rate {rate:g}: must be a frequency in Hz > 0", EXIT_USAGE)
        plant["dt"] = 1.0 / rate
        plant["rate"] = float(rate)
    try:
        loop = loop_config_from_parameters(parameters)
    except ConfigError as error:
        raise CliError(str(error), EXIT_USAGE) from None
    if loop.plant.duration <= 0.0:
        raise CliError("plant: parameter 'duration': a recorded run needs a finite duration "
                       "(> 0 s); give --duration", EXIT_USAGE)
    return RunSetup(name, parameters, loop)
