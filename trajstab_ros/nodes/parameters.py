"""ROS parameters <-> the core parameter schema and config builders.

``NodeParameters`` declares every parameter of a node from ``core.schema`` (with a
ParameterDescriptor: description, unit, FloatingPointRange/IntegerRange, read_only), builds
the node's config with ``core.config``, and keeps both current: a change at run time is
validated by the same core code (ranges, NaN, types, unknown segments, path geometry) and
rejected with its reason, or accepted and handed to the node as a new config, which the
node uses from its next control step on.

The trajectory manager's segment parameters are dynamic (their names depend on the segment
names and shapes), so the parameter overrides (``--params-file``, ``-p``) are read before
declaring. Overrides that no spec declares are reported as unknown parameters (typos).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from trajstab_ros.core import schema
from trajstab_ros.core.config import ConfigError, config_from_parameters

_ROS_TYPES = {
    "double": Parameter.Type.DOUBLE,
    "integer": Parameter.Type.INTEGER,
    "bool": Parameter.Type.BOOL,
    "string": Parameter.Type.STRING,
    "double_array": Parameter.Type.DOUBLE_ARRAY,
    "string_array": Parameter.Type.STRING_ARRAY,
}
_INT64_MAX = 2**63 - 1


def parameter_overrides(node: Node) -> dict[str, Any]:
    """The node's parameter overrides (params files, ``-p``), name -> value.

    rclpy keeps them in ``Node._parameter_overrides`` (there since Dashing; there is no
    public accessor) and uses them when a parameter is declared."""
    overrides = getattr(node, "_parameter_overrides", {})
    return {name: parameter.value for name, parameter in overrides.items()}


def specs_for(kind: str, overrides: Mapping[str, Any]) -> list[schema.ParamSpec]:
    """Every parameter spec of node ``kind``; for the trajectory manager also those of each
    segment defined in ``overrides`` (a segment needs its shape parameter(s) there)."""
    specs = list(schema.node_specs(kind).values())
    if kind != schema.TRAJECTORY_MANAGER:
        return specs
    law = overrides.get("law", schema.node_specs(kind)["law"].default)
    if law not in schema.LAWS:
        raise ConfigError(kind, "law", f"'{law}' is not one of {', '.join(schema.LAWS)}")
    dim = schema.law_dim(law)
    for segment in schema.defined_segments(overrides):
        names = schema.shape_parameter_names(segment, dim)
        missing = [name for name in names if name not in overrides]
        if missing:
            raise ConfigError(kind, missing[0], "is required (no default) but was not given")
        try:
            specs.extend(schema.segment_specs(segment, dim, [overrides[n] for n in names]))
        except schema.ParameterError as error:
            raise ConfigError(kind, error.name, error.reason) from None
    return specs


def descriptor_for(spec: schema.ParamSpec) -> ParameterDescriptor:
    """The ParameterDescriptor of a spec: description with unit, range, choices, lengths."""
    constraints = []
    if spec.unit:
        constraints.append(f"unit: {spec.unit}")
    if spec.choices:
        constraints.append(f"one of: {', '.join(spec.choices)}")
    if spec.lengths:
        constraints.append(f"length: {' or '.join(str(n) for n in spec.lengths)}")
    if spec.low is not None or spec.high is not None:
        low = "-inf" if spec.low is None else f"{spec.low:g}"
        high = "inf" if spec.high is None else f"{spec.high:g}"
        scope = "every element " if spec.type == "double_array" else ""
        constraints.append(f"{scope}in [{low}, {high}]")
    if spec.required:
        constraints.append("required")
    descriptor = ParameterDescriptor(
        name=spec.name,
        type=_ROS_TYPES[spec.type].value,
        description=spec.description,
        additional_constraints="; ".join(constraints),
        read_only=spec.read_only,
    )
    if spec.type == "double" and (spec.low is not None or spec.high is not None):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=-math.inf if spec.low is None else float(spec.low),
            to_value=math.inf if spec.high is None else float(spec.high), step=0.0)]
    elif spec.type == "integer" and (spec.low is not None or spec.high is not None):
        descriptor.integer_range = [IntegerRange(
            from_value=-_INT64_MAX if spec.low is None else int(spec.low),
            to_value=_INT64_MAX if spec.high is None else int(spec.high), step=0)]
    return descriptor


def python_value(value: Any) -> Any:
    """A parameter value as the core validators take it (arrays as tuples)."""
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return tuple(value)
    return value


def _coerced_override(spec: schema.ParamSpec, value: Any) -> Any:
    """yaml writes 2 for 2.0 and [0, 1, 0] for [0.0, 1.0, 0.0]; ROS would refuse those
    for a double parameter, so integer overrides of double specs become floats."""
    if spec.type == "double" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if (spec.type == "double_array" and isinstance(value, (list, tuple)) and value
            and all(isinstance(x, int) and not isinstance(x, bool) for x in value)):
        return [float(x) for x in value]
    return value


class NodeParameters:
    """Declares node ``kind``'s parameters on ``node`` and keeps its config current.

    ``config`` is the core config built from the current values; ``on_change(config)`` is
    called after an accepted change (from the executor thread, between two callbacks, so
    the node sees the new config at its next step). ``check(config)`` (optional) is the
    node's own rule on a whole config that the schema cannot know (e.g. the plant's state
    must be inside its envelope); it raises ConfigError. Raises ConfigError at construction
    when the initial values are unusable (the node must not start then); at run time the
    same errors reject the change with their reason.
    """

    def __init__(self, node: Node, kind: str,
                 on_change: Callable[[Any], None] | None = None,
                 check: Callable[[Any], None] | None = None) -> None:
        self._node = node
        self.kind = kind
        self._on_change = on_change
        self._check = check
        overrides = parameter_overrides(node)
        self.specs = {spec.name: spec for spec in specs_for(kind, overrides)}
        # Validate with core before declaring, so a bad value is reported by the core's
        # rule ("must be > 0 (got -1)") rather than by rclpy's range check.
        config_from_parameters(kind, {
            **{name: spec.default for name, spec in self.specs.items() if not spec.required},
            **{name: python_value(value) for name, value in overrides.items()}})
        self._declare(overrides)
        self.values = self._read()
        # Overrides no spec declared: validate_node names the first as an unknown parameter.
        unknown = {name: python_value(value) for name, value in overrides.items()
                   if name not in self.specs and not schema.is_ros_builtin(name)}
        self.config = config_from_parameters(kind, {**self.values, **unknown})
        if check is not None:
            check(self.config)
        self._pending: tuple[dict[str, Any], Any] | None = None
        node.add_pre_set_parameters_callback(self._coerce)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _declare(self, overrides: Mapping[str, Any]) -> None:
        node_overrides = getattr(self._node, "_parameter_overrides", {})
        for name, spec in self.specs.items():
            if name in overrides:
                coerced = _coerced_override(spec, overrides[name])
                if coerced is not overrides[name]:
                    node_overrides[name] = Parameter(name, value=coerced)
            descriptor = descriptor_for(spec)
            if spec.required:
                self._node.declare_parameter(name, _ROS_TYPES[spec.type], descriptor)
            else:
                default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
                self._node.declare_parameter(name, default, descriptor)

    def _read(self) -> dict[str, Any]:
        values: dict[str, Any] = {}
        for name, spec in self.specs.items():
            try:
                values[name] = python_value(self._node.get_parameter(name).value)
            except ParameterUninitializedException:
                raise ConfigError(self.kind, name,
                                  "is required (no default) but was not given") from None
            if spec.type == "double_array":
                values[name] = tuple(float(x) for x in values[name])
        return values

    def _coerce(self, changes: Sequence[Parameter]) -> list[Parameter]:
        """pre-set callback: ``ros2 param set k_e 10`` means 10.0 (as in a params file)."""
        coerced = []
        for parameter in changes:
            spec = self.specs.get(parameter.name)
            value = parameter.value
            if spec is not None and parameter.type_ in (Parameter.Type.INTEGER,
                                                        Parameter.Type.INTEGER_ARRAY):
                new_value = _coerced_override(spec, python_value(value))
                if new_value is not value:
                    parameter = Parameter(parameter.name, value=new_value)
            coerced.append(parameter)
        return coerced

    def _validate(self, changes: Sequence[Parameter]) -> SetParametersResult:
        """on-set callback: build the config from the candidate values; reject on error."""
        candidate = dict(self.values)
        for parameter in changes:
            if parameter.type_ == Parameter.Type.NOT_SET:
                return SetParametersResult(
                    successful=False, reason=f"parameter '{parameter.name}' cannot be unset")
            if parameter.name in self.specs:
                candidate[parameter.name] = python_value(parameter.value)
        try:
            config = config_from_parameters(self.kind, candidate)
            if self._check is not None:
                self._check(config)
        except ConfigError as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._pending = (candidate, config)
        return SetParametersResult(successful=True)

    def _apply(self, changes: Sequence[Parameter]) -> None:
        """post-set callback: the accepted values become current."""
        if self._pending is None:
            return
        self.values, self.config = self._pending
        self._pending = None
        self._node.get_logger().info(
            "parameters changed: " + ", ".join(
                f"{p.name}={python_value(p.value)}" for p in changes))
        if self._on_change is not None:
            self._on_change(self.config)


def describe(kind: str) -> str:
    """A one-line-per-parameter summary of node ``kind``'s static parameters (for --help)."""
    lines = []
    for spec in schema.node_specs(kind).values():
        default = "required" if spec.required else f"default {spec.default!r}"
        unit = f" [{spec.unit}]" if spec.unit else ""
        lines.append(f"  {spec.name} ({spec.type}{unit}, {default}): {spec.description}")
    return "\n".join(lines)

