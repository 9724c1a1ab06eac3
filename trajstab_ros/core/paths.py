"""Implicit paths: planar curves φ(x, y) = 0 and space curves φ1(q) = φ2(q) = 0.

Every field gives φ, ∇φ and ∇²φ in closed form (built-ins) or from sympy (expressions,
derived once at load time and compiled to plain Python/``math`` code: no sympy at run time).
Units: metres; φ in the unit its formula implies (for a circle, m²).

The guidance laws evaluate a field every control step (1 kHz), so every field also offers
``evaluate(q) -> (φ, ∇φ, ∇²φ)`` in one call; use :func:`evaluate` to get it from any field.
The built-ins and expressions compute it once, in plain floats, in ``at(x, y[, z])`` (φ, ∇φ
as a tuple, ∇²φ as a tuple of rows): the laws call that through :func:`field_at` (numpy
arrays cost more than the arithmetic at this size); ``value``/``gradient``/``hessian``/
``evaluate`` wrap the same numbers in arrays.
"""
from __future__ import annotations

import ast
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, SupportsFloat

import numpy as np


class PathError(ValueError):
    """A path specification that cannot be used; the message names the path and the problem."""


class ScalarField(Protocol):
    """A smooth scalar field φ: R^dim -> R."""

    @property
    def dim(self) -> int: ...

    def value(self, q: np.ndarray) -> float: ...

    def gradient(self, q: np.ndarray) -> np.ndarray:  # shape (dim,)
        ...

    def hessian(self, q: np.ndarray) -> np.ndarray:  # shape (dim, dim)
        ...


FieldEvaluation = tuple[float, np.ndarray, np.ndarray]
# (φ, ∇φ, ∇²φ) in floats: the gradient a tuple, the Hessian a tuple of row tuples.
FieldAt = tuple[float, tuple[float, ...], tuple[tuple[float, ...], ...]]


def evaluate(phi: ScalarField, q: np.ndarray) -> FieldEvaluation:
    """(φ(q), ∇φ(q), ∇²φ(q)) of any field; one call for the built-ins and expressions."""
    fast = getattr(phi, "evaluate", None)
    if fast is not None:
        return fast(q)
    return float(phi.value(q)), np.asarray(phi.gradient(q), float), np.asarray(
        phi.hessian(q), float)


def field_at(phi: ScalarField, *q: float) -> FieldAt:
    """(φ, ∇φ, ∇²φ) of any field at the point with coordinates ``q`` (floats), as floats."""
    at = getattr(phi, "at", None)
    if at is not None:
        return at(*q)
    value, gradient, hessian = evaluate(phi, np.array(q))
    return (float(value), tuple(np.asarray(gradient, float).tolist()),
            tuple(map(tuple, np.asarray(hessian, float).tolist())))


def _coordinates(q: Sequence[float] | np.ndarray, dim: int) -> tuple[float, ...]:
    values = q.tolist() if isinstance(q, np.ndarray) else q
    return tuple(float(v) for v in values[:dim])


class _FieldArrays:
    """``value``/``gradient``/``hessian``/``evaluate`` (numpy) from a field's one ``at``.

    ``at`` takes the coordinates as 2 or 3 arguments, so it is not declared here (a base
    ``at(*q)`` would be an incompatible override, which the compiled build rejects)."""

    dim: int

    def _at(self, q: np.ndarray) -> FieldAt:
        at = getattr(self, "at")  # noqa: B009 (each subclass declares its own ``at``)
        result: FieldAt = at(*_coordinates(q, self.dim))
        return result

    def evaluate(self, q: np.ndarray) -> FieldEvaluation:
        value, gradient, hessian = self._at(q)
        return value, np.array(gradient), np.array(hessian)

    def value(self, q: np.ndarray) -> float:
        return self._at(q)[0]

    def gradient(self, q: np.ndarray) -> np.ndarray:
        return np.array(self._at(q)[1])

    def hessian(self, q: np.ndarray) -> np.ndarray:
        return np.array(self._at(q)[2])


# --------------------------------------------------------------------------- validation


def _finite(name: str, value: SupportsFloat) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise PathError(f"{name} must be finite, got {value}")
    return value


def _positive(name: str, value: SupportsFloat) -> float:
    value = _finite(name, value)
    if value <= 0.0:
        raise PathError(f"{name} must be > 0, got {value}")
    return value


def _vector(name: str, value: Sequence[float], length: int) -> tuple[float, ...]:
    values = tuple(float(v) for v in value)
    if len(values) != length:
        raise PathError(f"{name} must have {length} values, got {len(values)}")
    for v in values:
        _finite(name, v)
    return values


# --------------------------------------------------------------------------- built-ins


_HESSIAN_2_ZERO = ((0.0, 0.0), (0.0, 0.0))
_HESSIAN_2_CIRCLE = ((2.0, 0.0), (0.0, 2.0))
_HESSIAN_3_ZERO = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
_HESSIAN_3_CYLINDER = ((2.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 0.0))
_HESSIAN_3_SPHERE = ((2.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 2.0))


@dataclass(frozen=True)
class Circle(_FieldArrays):
    """φ = (x-cx)² + (y-cy)² - r² (m²), dim 2."""

    # Sequence, stored as a tuple: compiled, a tuple annotation would reject a list here.
    center: Sequence[float]
    radius: float
    dim: int = field(default=2, init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dim", 2)  # mypyc leaves an init=False default unset
        object.__setattr__(self, "center", _vector("circle center", self.center, 2))
        object.__setattr__(self, "radius", _positive("circle radius", self.radius))

    def at(self, x: float, y: float) -> FieldAt:
        dx, dy = x - self.center[0], y - self.center[1]
        return dx * dx + dy * dy - self.radius * self.radius, (2.0 * dx, 2.0 * dy), (
            _HESSIAN_2_CIRCLE)


@dataclass(frozen=True)
class Line(_FieldArrays):
    """φ = -sin(a) x + cos(a) y + c (m), dim 2: the line through (0, -c/cos a) at angle a."""

    angle: float
    offset: float
    dim: int = field(default=2, init=False)
    _normal: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dim", 2)  # mypyc leaves an init=False default unset
        object.__setattr__(self, "angle", _finite("line angle", self.angle))
        object.__setattr__(self, "offset", _finite("line offset", self.offset))
        object.__setattr__(self, "_normal", (-math.sin(self.angle), math.cos(self.angle)))

    def at(self, x: float, y: float) -> FieldAt:
        nx, ny = self._normal
        return nx * x + ny * y + self.offset, self._normal, _HESSIAN_2_ZERO


@dataclass(frozen=True)
class Ellipse(_FieldArrays):
    """φ = (x'/a)² + (y'/b)² - 1 (dimensionless), dim 2, with (x', y') the offset from
    ``center`` in the ellipse's frame, rotated by ``rotation`` (rad) from the world x axis."""

    center: Sequence[float]
    semi_axes: Sequence[float]
    rotation: float = 0.0
    dim: int = field(default=2, init=False)
    # A of φ = dᵀ A d - 1, row-major (a00, a01, a10, a11)
    _shape_matrix: tuple[float, float, float, float] = field(init=False, repr=False,
                                                             compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dim", 2)  # mypyc leaves an init=False default unset
        object.__setattr__(self, "center", _vector("ellipse center", self.center, 2))
        axes = _vector("ellipse semi_axes", self.semi_axes, 2)
        for a in axes:
            _positive("ellipse semi_axes", a)
        object.__setattr__(self, "semi_axes", axes)
        object.__setattr__(self, "rotation", _finite("ellipse rotation", self.rotation))
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        rot = np.array([[c, -s], [s, c]])
        # φ = dᵀ A d - 1 with A = R diag(1/a², 1/b²) Rᵀ.
        shape = rot @ np.diag([1.0 / axes[0] ** 2, 1.0 / axes[1] ** 2]) @ rot.T
        object.__setattr__(self, "_shape_matrix", tuple(shape.ravel().tolist()))

    def at(self, x: float, y: float) -> FieldAt:
        a00, a01, a10, a11 = self._shape_matrix
        dx, dy = x - self.center[0], y - self.center[1]
        adx, ady = a00 * dx + a01 * dy, a10 * dx + a11 * dy  # A d
        return (dx * adx + dy * ady - 1.0, (2.0 * adx, 2.0 * ady),
                ((2.0 * a00, 2.0 * a01), (2.0 * a10, 2.0 * a11)))


@dataclass(frozen=True)
class Cylinder(_FieldArrays):
    """φ = (x-cx)² + (y-cy)² - r² (m²), dim 3: a circular cylinder with axis ∥ z."""

    center: Sequence[float]
    radius: float
    dim: int = field(default=3, init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dim", 3)  # mypyc leaves an init=False default unset
        object.__setattr__(self, "center", _vector("cylinder center", self.center, 2))
        object.__setattr__(self, "radius", _positive("cylinder radius", self.radius))

    def at(self, x: float, y: float, z: float) -> FieldAt:
        dx, dy = x - self.center[0], y - self.center[1]
        return (dx * dx + dy * dy - self.radius * self.radius, (2.0 * dx, 2.0 * dy, 0.0),
                _HESSIAN_3_CYLINDER)


@dataclass(frozen=True)
class Plane(_FieldArrays):
    """φ = a x + b y + c z + d, dim 3. The normal is NOT normalised (the seed's
    Plane((0, 1, 1), -10) is z + y - 10, gradient (0, 1, 1))."""

    normal: Sequence[float]
    offset: float
    dim: int = field(default=3, init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dim", 3)  # mypyc leaves an init=False default unset
        normal = _vector("plane normal", self.normal, 3)
        if not any(normal):
            raise PathError("plane normal must not be zero")
        object.__setattr__(self, "normal", normal)
        object.__setattr__(self, "offset", _finite("plane offset", self.offset))

    def at(self, x: float, y: float, z: float) -> FieldAt:
        a, b, c = self.normal
        return a * x + b * y + c * z + self.offset, (a, b, c), _HESSIAN_3_ZERO


@dataclass(frozen=True)
class Sphere(_FieldArrays):
    """φ = |q - c|² - r² (m²), dim 3."""

    center: Sequence[float]
    radius: float
    dim: int = field(default=3, init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dim", 3)  # mypyc leaves an init=False default unset
        object.__setattr__(self, "center", _vector("sphere center", self.center, 3))
        object.__setattr__(self, "radius", _positive("sphere radius", self.radius))

    def at(self, x: float, y: float, z: float) -> FieldAt:
        dx, dy, dz = x - self.center[0], y - self.center[1], z - self.center[2]
        return (dx * dx + dy * dy + dz * dz - self.radius * self.radius,
                (2.0 * dx, 2.0 * dy, 2.0 * dz), _HESSIAN_3_SPHERE)


# --------------------------------------------------------------------------- expressions

_COORDINATES = ("x", "y", "z")
# Smooth functions (on their domain) that sympy differentiates and ``math`` evaluates.
_FUNCTIONS = ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
              "asinh", "acosh", "atanh", "exp", "log", "sqrt")
_CONSTANTS = ("pi", "E")
# Named so the error says why rather than "unknown symbol".
_NOT_DIFFERENTIABLE = ("Abs", "abs", "sign", "floor", "ceiling", "ceil", "Max", "Min", "max",
                       "min", "Piecewise", "Heaviside", "Mod", "frac", "round", "DiracDelta",
                       "re", "im", "arg")
_MAX_TEXT = 2000
_MAX_CONSTANT_EXPONENT = 64.0  # guards sympy against 9**9**9-style blow-ups at load time
_BINARY_OPS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow)
# A generic point (no symmetry, no zero coordinate) where a loaded expression must be finite.
_PROBE = (0.5377, 1.8339, 2.2588)


def _constant_subtree(node: ast.AST) -> bool:
    return all(not isinstance(n, ast.Name) or n.id in _CONSTANTS for n in ast.walk(node))


def _check_syntax(text: str, dim: int) -> None:
    """Whitelist check of the expression's Python syntax tree; raises PathError (no prefix)."""
    if len(text) > _MAX_TEXT:
        raise PathError(f"expression longer than {_MAX_TEXT} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise PathError(f"malformed expression {text!r}: {exc.msg}") from None
    allowed_symbols = _COORDINATES[:dim]
    called = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Expression | ast.Load | ast.operator | ast.unaryop):
            if isinstance(node, ast.operator) and not isinstance(node, _BINARY_OPS):
                raise PathError(f"operator {type(node).__name__} is not allowed in {text!r}")
            if isinstance(node, ast.unaryop) and not isinstance(node, ast.UAdd | ast.USub):
                raise PathError(f"operator {type(node).__name__} is not allowed in {text!r}")
            continue
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.Pow) and _constant_subtree(node.right):
                exponent = node.right
                if isinstance(exponent, ast.UnaryOp):
                    exponent = exponent.operand
                power: Any = exponent.value if isinstance(exponent, ast.Constant) else None
                if power is None or not abs(power) <= _MAX_CONSTANT_EXPONENT:
                    raise PathError(f"constant exponents must be plain numbers with magnitude "
                                    f"<= {_MAX_CONSTANT_EXPONENT:g} in {text!r}")
            continue
        if isinstance(node, ast.UnaryOp):
            continue
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise PathError(f"constant {node.value!r} is not a real number in {text!r}")
            continue
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.keywords:
                raise PathError(f"only plain function calls like sin(x) are allowed in {text!r}")
            if node.func.id in allowed_symbols or node.func.id in _CONSTANTS:
                raise PathError(f"{node.func.id!r} is not a function in {text!r}")
            if node.func.id not in _FUNCTIONS and node.func.id not in _NOT_DIFFERENTIABLE:
                raise PathError(f"unknown function {node.func.id!r} in {text!r} "
                                f"(allowed: {', '.join(_FUNCTIONS)})")
            continue
        if isinstance(node, ast.Name):
            name = node.id
            if name in _NOT_DIFFERENTIABLE:
                raise PathError(f"{name} is not differentiable everywhere; the laws need ∇φ and "
                                f"∇²φ, use a smooth expression instead of {text!r}")
            if name in allowed_symbols or name in _CONSTANTS:
                continue
            if name in _FUNCTIONS:
                if id(node) not in called:
                    raise PathError(f"function {name!r} used without arguments in {text!r}")
                continue
            hint = (" (a planar path uses x and y only)" if name in _COORDINATES
                    else f" (allowed: {', '.join(allowed_symbols)})")
            raise PathError(f"unknown symbol {name!r} in {text!r}{hint}")
        raise PathError(f"unsupported syntax ({type(node).__name__}) in {text!r}")


@functools.lru_cache(maxsize=128)
def _compile_expression(text: str, dim: int) -> tuple[Callable[..., Any], str]:
    """Parse, differentiate and lambdify; returns (f(*q) -> (φ, grad, hess), canonical text).

    Cached: the parameter check (``expression_problem``) and the path built from the same
    text then compile it once (sympy takes tens of ms); the result is a pure function."""
    import sympy
    from sympy.parsing.sympy_parser import (
        auto_number,
        factorial_notation,
        parse_expr,
    )

    # '^' means power (MATLAB habit, as in the seed); rewrite it before parsing so that
    # Python's precedence of ** applies (x^2+y is x**2 + y, not x ^ (2+y)).
    text = text.replace("^", "**")
    _check_syntax(text, dim)
    symbols = sympy.symbols(_COORDINATES[:dim], real=True)
    local_dict: dict[str, Any] = {str(s): s for s in symbols}
    local_dict.update({name: getattr(sympy, name) for name in _FUNCTIONS})
    local_dict.update({"pi": sympy.pi, "E": sympy.E})
    # Only what auto_number emits: no builtins, no auto_symbol (unknown names fail loudly).
    global_dict = {"__builtins__": {}, "Integer": sympy.Integer, "Float": sympy.Float,
                   "Rational": sympy.Rational}
    try:
        expr = parse_expr(text, local_dict=local_dict, global_dict=global_dict,
                          transformations=(auto_number, factorial_notation),
                          evaluate=True)
    except Exception as exc:  # sympy raises many kinds; all mean "cannot use this text"
        raise PathError(f"cannot parse expression {text!r}: {exc}") from None
    if not isinstance(expr, sympy.Expr) or not expr.is_commutative:
        raise PathError(f"expression {text!r} is not a scalar")
    if not expr.free_symbols & set(symbols):
        raise PathError(f"expression {text!r} does not depend on position "
                        f"({', '.join(map(str, symbols))})")
    gradient = [sympy.diff(expr, s) for s in symbols]
    hessian = [[sympy.diff(g, s) for s in symbols] for g in gradient]
    banned = (sympy.Abs, sympy.sign, sympy.floor, sympy.ceiling, sympy.Max, sympy.Min,
              sympy.Piecewise, sympy.Heaviside, sympy.DiracDelta, sympy.Mod, sympy.Derivative,
              sympy.Subs, sympy.zoo, sympy.nan, sympy.re, sympy.im, sympy.arg)
    for part in [expr, *gradient, *(h for row in hessian for h in row)]:
        if part.has(*banned) or part.has(sympy.I):
            raise PathError(f"expression {text!r} is not smoothly differentiable "
                            f"(it or a derivative contains {part})")
    function = sympy.lambdify(symbols, (expr, gradient, hessian), modules="math", cse=True)
    return function, str(expr)


@dataclass(frozen=True)
class Expression(_FieldArrays):
    """φ given as text in x, y (dim 2) or x, y, z (dim 3), e.g. ``"(x-10)**2 + (y-10)**2 - 36"``.

    Allowed: numbers, + - * / ** (^ also means power), the smooth functions sin cos tan asin
    acos atan atan2 sinh cosh tanh asinh acosh atanh exp log sqrt, and pi, E. Gradient and
    Hessian are derived symbolically once and compiled to ``math`` code. Rejected at load
    time with a PathError naming ``name``: malformed text, unknown symbols, non-differentiable
    functions, no dependence on position, non-finite value/derivatives at a probe point.
    Outside the expression's domain (e.g. log of a negative number) evaluation returns NaN;
    the guidance laws treat that as a singular point.
    """

    text: str
    dim: int
    name: str = "expression"
    _function: Callable[..., Any] = field(init=False, repr=False, compare=False)
    _nan: FieldAt = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.dim not in (2, 3):
            raise PathError(f"{self.name}: dim must be 2 or 3, got {self.dim}")
        if not isinstance(self.text, str) or not self.text.strip():
            raise PathError(f"{self.name}: expression must be a non-empty string")
        try:
            function, _ = _compile_expression(self.text, self.dim)
        except PathError as exc:
            raise PathError(f"{self.name}: {exc}") from None
        object.__setattr__(self, "_function", function)
        nan = math.nan
        object.__setattr__(self, "_nan", (nan, (nan,) * self.dim,
                                          ((nan,) * self.dim,) * self.dim))
        probe = np.array(_PROBE[: self.dim])
        value, gradient, hessian = self.evaluate(probe)
        if not (math.isfinite(value) and np.isfinite(gradient).all()
                and np.isfinite(hessian).all()):
            raise PathError(f"{self.name}: expression {self.text!r} or its derivatives are not "
                            f"finite at the probe point {tuple(probe.tolist())}")

    def at(self, *q: float) -> FieldAt:
        try:
            value, gradient, hessian = self._function(*q)
            return (float(value), tuple(map(float, gradient)),
                    tuple(tuple(map(float, row)) for row in hessian))
        except (ValueError, ZeroDivisionError, OverflowError, TypeError):
            return self._nan  # outside the domain (complex results included)


def expression_problem(text: str, dim: int) -> str | None:
    """Why ``text`` cannot be a field of dim 2 (x, y) or 3 (x, y, z), or None if it can: the
    reason ``Expression`` would raise, without a name prefix (for parameter validation)."""
    try:
        Expression(text, dim, name="")
    except PathError as exc:
        return str(exc).removeprefix(": ")
    return None


# The seed's fields: Circle((-7,-5), 2.5), Line(pi/3, 1.4), Circle((10,10), 6),
# Cylinder((0,0), 20), Plane((0,1,1), -10).


@dataclass(frozen=True)
class PlanarPath:
    """A curve in the plane z = 0: the zero set of one field of dim 2."""

    name: str
    phi: ScalarField


@dataclass(frozen=True)
class SpaceCurve:
    """A curve in space: the intersection of the zero sets of two fields of dim 3."""

    name: str
    phi1: ScalarField
    phi2: ScalarField


Path = PlanarPath | SpaceCurve

# --------------------------------------------------------------------------- specs

# shape -> (dims it lives in, required keys, optional keys)
_SHAPES: dict[str, tuple[tuple[int, ...], tuple[str, ...], tuple[str, ...]]] = {
    "circle": ((2,), ("center", "radius"), ()),
    "line": ((2,), ("angle", "offset"), ()),
    "ellipse": ((2,), ("center", "semi_axes"), ("rotation",)),
    "cylinder": ((3,), ("center", "radius"), ()),
    "plane": ((3,), ("normal", "offset"), ()),
    "sphere": ((3,), ("center", "radius"), ()),
    "expression": ((2, 3), ("expression",), ()),
}
#: The shapes of a planar path (one φ) and of a space curve's surfaces, in _SHAPES' order:
#: the one list the parameter schema, the CLI and the figures use.
PLANAR_SHAPES: tuple[str, ...] = tuple(s for s, (dims, _, _) in _SHAPES.items() if 2 in dims)
SURFACE_SHAPES: tuple[str, ...] = tuple(s for s, (dims, _, _) in _SHAPES.items() if 3 in dims)
_SHAPE_KEYS = {"shape"} | {k for _, req, opt in _SHAPES.values() for k in req + opt}
# Keys of a segment that are not about its geometry (the schedule reads them).
_SEGMENT_KEYS = {"switch", "duration", "tolerance", "name"}


def _number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise PathError(f"{where}: '{key}' must be a number, got {value!r}")
    return _finite(f"{where}: '{key}'", value)


def _numbers(where: str, key: str, value: Any, length: int) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise PathError(f"{where}: '{key}' must be a list of {length} numbers, got {value!r}")
    values = tuple(_number(where, key, v) for v in value)
    if len(values) != length:
        raise PathError(f"{where}: '{key}' must have {length} values, got {len(values)}")
    return values


def field_from_spec(spec: Mapping[str, Any], dim: int, where: str) -> ScalarField:
    """Build a field from a flat parameter mapping.

    ``spec`` has ``shape`` in {circle, line, ellipse, cylinder, plane, sphere, expression} and
    that shape's keys (``center``, ``radius``, ``angle``, ``offset``, ``semi_axes``,
    ``rotation``, ``normal``, ``expression``). ``where`` names the path in error messages,
    e.g. ``"segment 'phi1'"``. Keys of other shapes are ignored (a parameter file may declare
    them all); keys no shape knows are rejected as likely typos. Raises PathError.
    """
    if not isinstance(spec, Mapping):
        raise PathError(f"{where}: expected a mapping of path parameters, got {spec!r}")
    shape = spec.get("shape")
    if shape is None:
        raise PathError(f"{where}: missing 'shape' (one of {', '.join(_SHAPES)})")
    if not isinstance(shape, str) or shape.lower() not in _SHAPES:
        raise PathError(f"{where}: unknown shape {shape!r} (one of {', '.join(_SHAPES)})")
    shape = shape.lower()
    dims, required, _ = _SHAPES[shape]
    if dim not in dims:
        kind = "planar" if dim == 2 else "space"
        fitting = [s for s, (d, _, _) in _SHAPES.items() if dim in d]
        raise PathError(f"{where}: shape '{shape}' cannot describe a {kind} path "
                        f"(dim {dim}); use one of {', '.join(fitting)}")
    unknown = sorted(set(spec) - _SHAPE_KEYS - _SEGMENT_KEYS)
    if unknown:
        raise PathError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} for shape "
                        f"'{shape}' (expected {', '.join(required)})")
    missing = [k for k in required if k not in spec]
    if missing:
        raise PathError(f"{where}: shape '{shape}' needs {', '.join(map(repr, missing))}")
    try:
        if shape == "circle":
            return Circle(_numbers(where, "center", spec["center"], 2),
                          _number(where, "radius", spec["radius"]))
        if shape == "line":
            return Line(_number(where, "angle", spec["angle"]),
                        _number(where, "offset", spec["offset"]))
        if shape == "ellipse":
            return Ellipse(_numbers(where, "center", spec["center"], 2),
                           _numbers(where, "semi_axes", spec["semi_axes"], 2),
                           _number(where, "rotation", spec.get("rotation", 0.0)))
        if shape == "cylinder":
            return Cylinder(_numbers(where, "center", spec["center"], 2),
                            _number(where, "radius", spec["radius"]))
        if shape == "plane":
            return Plane(_numbers(where, "normal", spec["normal"], 3),
                         _number(where, "offset", spec["offset"]))
        if shape == "sphere":
            return Sphere(_numbers(where, "center", spec["center"], 3),
                          _number(where, "radius", spec["radius"]))
        text = spec["expression"]
        if not isinstance(text, str):
            raise PathError(f"{where}: 'expression' must be a string, got {text!r}")
        return Expression(text, dim, where)
    except PathError as exc:
        message = str(exc)
        raise PathError(message if message.startswith(where) else f"{where}: {message}") from None


def _surface_spec(spec: Mapping[str, Any], key: str) -> Mapping[str, Any] | None:
    """``spec[key]`` as a mapping, also accepting flat ``'<key>.shape'``-style keys."""
    if key in spec:
        return spec[key]
    prefix = key + "."
    flat = {k[len(prefix):]: v for k, v in spec.items() if isinstance(k, str)
            and k.startswith(prefix)}
    return flat or None


def path_from_spec(name: str, spec: Mapping[str, Any], dim: int) -> Path:
    """A PlanarPath (dim 2: the keys of one field directly in ``spec``) or a SpaceCurve
    (dim 3: ``spec['surface1']`` and ``spec['surface2']`` are field specs; flat keys
    ``'surface1.shape'`` etc. are accepted too). Raises PathError."""
    where = f"path '{name}'"
    if not isinstance(spec, Mapping):
        raise PathError(f"{where}: expected a mapping of path parameters, got {spec!r}")
    if dim == 2:
        return PlanarPath(name, field_from_spec(spec, 2, where))
    if dim != 3:
        raise PathError(f"{where}: dim must be 2 (planar) or 3 (space curve), got {dim}")
    surfaces = []
    for key in ("surface1", "surface2"):
        sub = _surface_spec(spec, key)
        if sub is None:
            raise PathError(f"{where}: a space curve needs '{key}' (a surface: shape + keys)")
        surfaces.append(field_from_spec(sub, 3, f"{where} {key}"))
    return SpaceCurve(name, surfaces[0], surfaces[1])
