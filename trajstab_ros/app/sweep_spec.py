"""What ``trajstab sweep`` and ``trajstab tune`` vary: ``-p node.param:=SPEC`` and
``--param node.param:=LOW:HIGH`` parsed into axes, and the design (the list of runs).

SPEC forms (``-p``):

- a list ``1,2,5`` (one value is a list of one; each item read as ``-p`` reads a value);
- ``linspace(a,b,n)`` (n values from a to b), ``logspace(a,b,n)`` (10**a .. 10**b);
- ``uniform(a,b)``: drawn uniformly in [a, b) once per sample (``--samples K --seed S``).

``node.param[i]:=SPEC`` varies element i of an array parameter (e.g.
``plant.initial_position[0]:=uniform(15,25)``); the other elements keep the scenario's.

The design is the product of the list/range axes (the grid), times K samples of the random
axes; each grid point gets the same K draws (common random numbers, so grid points compare
draw by draw). Every problem is a ``CliError`` with ``EXIT_USAGE`` naming the option.
"""
from __future__ import annotations

import itertools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajstab_ros.app.errors import EXIT_USAGE, CliError
from trajstab_ros.app.overrides import Parameters, parse_value

_NAME = re.compile(r"^(?P<name>[A-Za-z_][\w.]*?)(?:\[(?P<index>\d+)\])?$")
_CALL = re.compile(r"^(?P<fn>linspace|logspace|uniform)\((?P<args>[^()]*)\)$")


@dataclass(frozen=True)
class Axis:
    """One swept parameter: ``name`` as given (``node.param`` or ``node.param[i]``), the
    parameter it sets (``target``, without the index) and ``index`` (array element or None);
    either ``values`` (grid) or ``bounds`` (low, high) of a uniform draw."""

    name: str
    target: str
    index: int | None
    values: tuple[Any, ...] | None = None
    bounds: tuple[float, float] | None = None

    @property
    def random(self) -> bool:
        return self.bounds is not None


def _split_name(text: str, option: str) -> tuple[str, str, int | None, str]:
    if ":=" not in text:
        raise CliError(f"{option} '{text}': expected node.param:=SPEC", EXIT_USAGE)
    name, spec = (part.strip() for part in text.split(":=", 1))
    match = _NAME.match(name)
    if not match:
        raise CliError(f"{option} '{text}': '{name}' is not a parameter name", EXIT_USAGE)
    index = match.group("index")
    return name, match.group("name"), None if index is None else int(index), spec


def _numbers(text: str, count: int, where: str) -> list[float]:
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise CliError(f"{where}: expected {count} finite numbers", EXIT_USAGE)
    return values


def parse_axis(text: str, option: str = "-p") -> Axis:
    """``node.param[:index]:=SPEC`` -> Axis (usage error if malformed)."""
    name, target, index, spec = _split_name(text, option)
    where = f"{option} {name}:={spec}"
    if not spec:
        raise CliError(f"{where}: the SPEC is empty", EXIT_USAGE)
    call = _CALL.match(spec.replace(" ", ""))
    if call:
        fn, args = call.group("fn"), call.group("args")
        if fn == "uniform":
            low, high = _numbers(args, 2, where)
            if not low < high:
                raise CliError(f"{where}: uniform(a,b) needs a < b", EXIT_USAGE)
            return Axis(name, target, index, bounds=(low, high))
        start, stop, n = _numbers(args, 3, where)
        if n != int(n) or n < 1:
            raise CliError(f"{where}: the number of values must be an integer >= 1",
                           EXIT_USAGE)
        grid = np.linspace if fn == "linspace" else np.logspace
        return Axis(name, target, index, values=tuple(float(v) for v in
                                                      grid(start, stop, int(n))))
    if "(" in spec:
        raise CliError(f"{where}: unknown SPEC; expected a list 1,2,5, linspace(a,b,n), "
                       "logspace(a,b,n) or uniform(a,b)", EXIT_USAGE)
    items = [item.strip() for item in spec.split(",")]
    if any(not item for item in items):
        raise CliError(f"{where}: an empty item in the list", EXIT_USAGE)
    return Axis(name, target, index, values=tuple(parse_value(item) for item in items))


@dataclass(frozen=True)
class Bound:
    """One tuned parameter: ``name`` (``node.param``), ``low`` .. ``high``, log scale or
    not, and whether it is an integer parameter."""

    name: str
    low: float
    high: float
    log: bool = False
    integer: bool = False


def parse_bound(text: str) -> Bound:
    """``node.param:=LOW:HIGH[:log]`` -> Bound (usage error if malformed)."""
    name, target, index, spec = _split_name(text, "--param")
    where = f"--param {name}:={spec}"
    if index is not None:
        raise CliError(f"{where}: tune one scalar parameter per --param", EXIT_USAGE)
    parts = spec.split(":")
    log = len(parts) == 3 and parts[2] == "log"
    if len(parts) not in (2, 3) or (len(parts) == 3 and not log):
        raise CliError(f"{where}: expected LOW:HIGH or LOW:HIGH:log", EXIT_USAGE)
    low, high = _numbers(",".join(parts[:2]), 2, where)
    if not low < high:
        raise CliError(f"{where}: needs LOW < HIGH", EXIT_USAGE)
    if log and low <= 0.0:
        raise CliError(f"{where}: a log range needs LOW > 0", EXIT_USAGE)
    return Bound(target, low, high, log)


def design(axes: Sequence[Axis], samples: int | None, seed: int | None
           ) -> list[dict[str, Any]]:
    """The runs: one {axis name: value} per run, grid axes varying slowest-first as given,
    then the samples. Usage error if the axes and --samples do not fit together."""
    names = [axis.name for axis in axes]
    if len(set(names)) != len(names):
        raise CliError("-p: a parameter is swept twice", EXIT_USAGE)
    grid = [axis for axis in axes if not axis.random]
    drawn = [axis for axis in axes if axis.random]
    if drawn and samples is None:
        raise CliError(f"-p {drawn[0].name}: uniform(a,b) needs --samples K (and --seed S)",
                       EXIT_USAGE)
    if samples is not None and not drawn:
        raise CliError("--samples: no -p is a random draw uniform(a,b)", EXIT_USAGE)
    if samples is not None and samples < 1:
        raise CliError("--samples: must be >= 1", EXIT_USAGE)
    rng = np.random.default_rng(seed)
    draws = [{axis.name: float(rng.uniform(*axis.bounds)) for axis in drawn}
             for _ in range(samples or 1)]
    points = []
    for combination in itertools.product(*(axis.values for axis in grid)):
        fixed = dict(zip((axis.name for axis in grid), combination, strict=True))
        points.extend({**fixed, **draw} for draw in draws)
    return points


def format_value(value: Any) -> str:
    """A value as ``-p`` reads it back (``repr`` of floats: exact round trip)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(format_value(v) for v in value) + "]"
    return str(value)


def overrides_for(point: dict[str, Any], axes: Sequence[Axis], base: Parameters
                  ) -> list[str]:
    """The ``-p`` texts of one design point. An indexed axis writes the whole array: the
    scenario's (``base``, from ``build_setup`` without the sweep's overrides) with element i
    replaced, several indices of one array combined."""
    texts: list[str] = []
    arrays: dict[str, list[Any]] = {}
    for axis in axes:
        value = point[axis.name]
        if axis.index is None:
            texts.append(f"{axis.target}:={format_value(value)}")
            continue
        node, _, parameter = axis.target.partition(".")
        current = base.get(node, {}).get(parameter)
        if not parameter or not isinstance(current, (list, tuple)):
            raise CliError(f"-p {axis.name}: '{axis.target}' is not an array parameter of "
                           "this run (give node.param[i])", EXIT_USAGE)
        if axis.index >= len(current):
            raise CliError(f"-p {axis.name}: index {axis.index} is outside "
                           f"{axis.target} (length {len(current)})", EXIT_USAGE)
        array = arrays.setdefault(axis.target, list(current))
        array[axis.index] = value
    texts.extend(f"{target}:={format_value(array)}" for target, array in arrays.items())
    return texts
