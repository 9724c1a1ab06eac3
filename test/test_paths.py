"""Implicit paths: closed forms, derivatives against central differences, spec parsing and
rejection of unusable expressions with messages that name the path."""
from __future__ import annotations

import math

import numpy as np
import pytest

from trajstab_ros.core.paths import (
    Circle,
    Cylinder,
    Ellipse,
    Expression,
    Line,
    PathError,
    PlanarPath,
    Plane,
    SpaceCurve,
    Sphere,
    evaluate,
    field_from_spec,
    path_from_spec,
)

RNG_SEED = 20240503
STEP = 1e-5


def numeric_gradient(f, q: np.ndarray) -> np.ndarray:
    """Central differences of a scalar or vector function of q (one column per coordinate)."""
    columns = []
    for i in range(len(q)):
        dq = np.zeros(len(q))
        dq[i] = STEP
        columns.append((np.asarray(f(q + dq)) - np.asarray(f(q - dq))) / (2 * STEP))
    return np.array(columns).T


FIELDS = [
    Circle((-7.0, -5.0), 2.5),
    Line(math.pi / 3, 1.4),
    Circle((10.0, 10.0), 6.0),
    Ellipse((1.0, -2.0), (3.0, 1.5), 0.4),
    Cylinder((0.0, 0.0), 20.0),
    Plane((0.0, 1.0, 1.0), -10.0),
    Sphere((1.0, 2.0, -3.0), 4.0),
    Expression("sin(x) * exp(y / 3) + x * y**2 - 2", 2, "smooth2d"),
    Expression("x**2 * z + cos(y * z) - atan(x - y) + sqrt(4 + x**2)", 3, "smooth3d"),
]


@pytest.mark.parametrize("phi", FIELDS, ids=lambda f: type(f).__name__)
def test_gradient_and_hessian_match_central_differences(phi) -> None:
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(5):
        q = rng.uniform(-3.0, 3.0, phi.dim)
        value, grad, hess = evaluate(phi, q)
        assert value == pytest.approx(phi.value(q))
        np.testing.assert_allclose(grad, phi.gradient(q))
        np.testing.assert_allclose(hess, phi.hessian(q))
        np.testing.assert_allclose(grad, numeric_gradient(phi.value, q), rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(hess, numeric_gradient(phi.gradient, q), rtol=1e-7,
                                   atol=1e-7)
        np.testing.assert_allclose(hess, hess.T, atol=1e-12)


def test_builtins_equal_the_seeds_formulas() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(5):
        x, y, z = rng.uniform(-20, 20, 3)
        assert Circle((-7, -5), 2.5).value([x, y]) == pytest.approx(
            (x + 7) ** 2 + (y + 5) ** 2 - 6.25)
        assert Line(math.pi / 3, 1.4).value([x, y]) == pytest.approx(
            -math.sin(math.pi / 3) * x + math.cos(math.pi / 3) * y + 1.4)
        assert Cylinder((0, 0), 20).value([x, y, z]) == pytest.approx(x * x + y * y - 400)
        # The normal is not normalised: the seed's φ2 = z + y - 10 has gradient (0, 1, 1).
        assert Plane((0, 1, 1), -10).value([x, y, z]) == pytest.approx(z + y - 10)
        np.testing.assert_array_equal(Plane((0, 1, 1), -10).gradient([x, y, z]), [0, 1, 1])
        assert Sphere((1, 2, 3), 2).value([x, y, z]) == pytest.approx(
            (x - 1) ** 2 + (y - 2) ** 2 + (z - 3) ** 2 - 4)


def test_ellipse_zero_set_is_the_rotated_ellipse() -> None:
    center, (a, b), rotation = np.array([1.0, -2.0]), (3.0, 1.5), 0.4
    phi = Ellipse(tuple(center), (a, b), rotation)
    rot = np.array([[math.cos(rotation), -math.sin(rotation)],
                    [math.sin(rotation), math.cos(rotation)]])
    for t in np.linspace(0, 2 * math.pi, 7):
        point = center + rot @ np.array([a * math.cos(t), b * math.sin(t)])
        assert phi.value(point) == pytest.approx(0.0, abs=1e-12)
    assert phi.value(center) == pytest.approx(-1.0)


def test_expression_equals_the_builtin_it_spells() -> None:
    rng = np.random.default_rng(RNG_SEED)
    pairs = [
        (Expression("(x-10)**2 + (y-10)**2 - 36", 2, "p"), Circle((10, 10), 6)),
        (Expression("(x-10)^2 + (y-10)^2 - 36", 2, "p"), Circle((10, 10), 6)),  # ^ is power
        (Expression("-sin(pi/3)*x + cos(pi/3)*y + 1.4", 2, "p"), Line(math.pi / 3, 1.4)),
        (Expression("z + y - 10", 3, "p"), Plane((0, 1, 1), -10)),
        (Expression("x**2 + y**2 - 400", 3, "p"), Cylinder((0, 0), 20)),
    ]
    for expression, builtin in pairs:
        q = rng.uniform(-5, 5, builtin.dim)
        for got, want in zip(evaluate(expression, q), evaluate(builtin, q), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("text", "dim", "problem"), [
    ("x + (", 2, "malformed"),
    ("x +* y", 2, "malformed"),
    ("x + w", 2, "unknown symbol 'w'"),
    ("x + z", 2, "planar path uses x and y only"),
    ("foo(x) + y", 2, "unknown function 'foo'"),
    ("abs(x) - 1", 2, "not differentiable"),
    ("Abs(x) + y", 3, "not differentiable"),
    ("sign(x) + y", 2, "not differentiable"),
    ("floor(x) + y", 2, "not differentiable"),
    ("Max(x, y) - 1", 2, "not differentiable"),
    ("Piecewise((x, x > 0), (y, True))", 2, "not differentiable"),
    ("Heaviside(x) + y", 2, "not differentiable"),
    ("sqrt(x**2) + y", 2, "not smoothly differentiable"),  # sympy turns it into Abs(x)
    ("3.5", 2, "does not depend on position"),
    ("x - x + 2", 2, "does not depend on position"),
    ("log(-1 - x**2) + y", 2, "not finite at the probe point"),
    ("1 / (x - 0.5377) + y", 2, "not finite at the probe point"),
    ("__import__('os').system('true')", 2, "only plain function calls"),
    ("__import__('os')", 2, "unknown function '__import__'"),
    ("x.real + y", 2, "unsupported syntax"),
    ("lambda: x", 2, "unsupported syntax"),
    ("x if y else 1", 2, "unsupported syntax"),
    ("x < y", 2, "unsupported syntax"),
    ("'x' + y", 2, "not a real number"),
    ("2 ** 2 ** 100 * x", 2, "constant exponents"),
    ("x & y", 2, "not allowed"),
    ("sin + x", 2, "without arguments"),
    ("x(y)", 2, "not a function"),
    ("", 2, "non-empty"),
])
def test_bad_expressions_are_rejected_naming_the_path(text: str, dim: int, problem: str) -> None:
    with pytest.raises(PathError) as info:
        Expression(text, dim, "segment 'approach'")
    message = str(info.value)
    assert message.startswith("segment 'approach'"), message
    assert problem in message, message


def test_expression_outside_its_domain_evaluates_to_nan_not_an_exception() -> None:
    phi = Expression("log(x) + y", 2, "p")
    value, grad, hess = phi.evaluate(np.array([-1.0, 0.0]))
    assert math.isnan(value) and np.isnan(grad).all() and np.isnan(hess).all()
    assert phi.value(np.array([1.0, 2.0])) == pytest.approx(2.0)


# --------------------------------------------------------------------------- specs

def test_field_from_spec_builds_every_shape() -> None:
    q2, q3 = np.array([0.3, -1.2]), np.array([0.3, -1.2, 2.0])
    specs = [
        ({"shape": "circle", "center": [-7.0, -5.0], "radius": 2.5}, 2,
         Circle((-7, -5), 2.5)),
        ({"shape": "line", "angle": math.pi / 3, "offset": 1.4}, 2, Line(math.pi / 3, 1.4)),
        ({"shape": "ellipse", "center": [0, 0], "semi_axes": [2, 1]}, 2,
         Ellipse((0, 0), (2, 1))),
        ({"shape": "ellipse", "center": [0, 0], "semi_axes": [2, 1], "rotation": 0.3}, 2,
         Ellipse((0, 0), (2, 1), 0.3)),
        ({"shape": "cylinder", "center": [0, 0], "radius": 20}, 3, Cylinder((0, 0), 20)),
        ({"shape": "plane", "normal": [0, 1, 1], "offset": -10}, 3, Plane((0, 1, 1), -10)),
        ({"shape": "sphere", "center": [0, 0, 1], "radius": 2}, 3, Sphere((0, 0, 1), 2)),
        ({"shape": "expression", "expression": "x*y - 1"}, 2,
         Expression("x*y - 1", 2, "e")),
        ({"shape": "expression", "expression": "x*y*z - 1"}, 3,
         Expression("x*y*z - 1", 3, "e")),
    ]
    for spec, dim, expected in specs:
        built = field_from_spec(spec, dim, "segment 's'")
        q = q2 if dim == 2 else q3
        assert built.dim == dim
        assert built.value(q) == pytest.approx(expected.value(q))
        np.testing.assert_allclose(built.gradient(q), expected.gradient(q))


@pytest.mark.parametrize(("spec", "dim", "problem"), [
    ({"radius": 2.0, "center": [0, 0]}, 2, "missing 'shape'"),
    ({"shape": "hexagon"}, 2, "unknown shape 'hexagon'"),
    ({"shape": "circle", "center": [0, 0]}, 2, "needs 'radius'"),
    ({"shape": "circle", "center": [0, 0, 0], "radius": 1}, 2, "'center' must have 2 values"),
    ({"shape": "circle", "center": [0, 0], "radius": -1}, 2, "radius must be > 0"),
    ({"shape": "circle", "center": [0, 0], "radius": 0.0}, 2, "radius must be > 0"),
    ({"shape": "circle", "center": [0, 0], "radius": True}, 2, "must be a number"),
    ({"shape": "circle", "center": "origin", "radius": 1}, 2, "list of 2 numbers"),
    ({"shape": "circle", "center": [0, math.nan], "radius": 1}, 2, "must be finite"),
    ({"shape": "circle", "center": [0, 0], "radius": 1, "raduis": 2}, 2, "unknown key"),
    ({"shape": "ellipse", "center": [0, 0], "semi_axes": [1, -2]}, 2, "must be > 0"),
    ({"shape": "plane", "normal": [0, 0, 0], "offset": 1}, 3, "normal must not be zero"),
    ({"shape": "sphere", "center": [0, 0], "radius": 1}, 3, "must have 3 values"),
    ({"shape": "circle", "center": [0, 0], "radius": 1}, 3, "cannot describe a space path"),
    ({"shape": "plane", "normal": [0, 0, 1], "offset": 1}, 2, "cannot describe a planar path"),
    ({"shape": "expression", "expression": 3.0}, 2, "must be a string"),
    ({"shape": "expression", "expression": "x + q"}, 2, "unknown symbol 'q'"),
])
def test_bad_specs_raise_path_errors_naming_the_path(spec, dim: int, problem: str) -> None:
    with pytest.raises(PathError) as info:
        field_from_spec(spec, dim, "segment 'phi3'")
    message = str(info.value)
    assert message.startswith("segment 'phi3'"), message
    assert problem in message, message


def test_field_from_spec_ignores_segment_and_other_shape_keys() -> None:
    spec = {"shape": "circle", "center": [1, 2], "radius": 3, "switch": "time",
            "duration": 60.0, "tolerance": 0.1, "angle": 0.5}
    assert field_from_spec(spec, 2, "s").value([1, 2]) == pytest.approx(-9.0)


def test_path_from_spec_planar_and_space() -> None:
    planar = path_from_spec("phi1", {"shape": "circle", "center": [-7, -5], "radius": 2.5}, 2)
    assert isinstance(planar, PlanarPath) and planar.name == "phi1"
    space_spec = {"surface1": {"shape": "cylinder", "center": [0, 0], "radius": 20},
                  "surface2": {"shape": "plane", "normal": [0, 1, 1], "offset": -10},
                  "switch": "time", "duration": 0.0}
    curve = path_from_spec("ellipse", space_spec, 3)
    assert isinstance(curve, SpaceCurve)
    assert curve.phi1.value([20, 0, 0]) == pytest.approx(0.0)
    assert curve.phi2.value([0, 5, 5]) == pytest.approx(0.0)
    # ROS parameter names arrive flat: '<seg>.surface1.shape' -> {'surface1.shape': ...}.
    flat = {"surface1.shape": "cylinder", "surface1.center": [0, 0], "surface1.radius": 20,
            "surface2.shape": "plane", "surface2.normal": [0, 1, 1], "surface2.offset": -10}
    flat_curve = path_from_spec("ellipse", flat, 3)
    assert flat_curve.phi2.value([1, 2, 3]) == pytest.approx(curve.phi2.value([1, 2, 3]))


@pytest.mark.parametrize(("spec", "dim", "problem"), [
    ({"surface1": {"shape": "cylinder", "center": [0, 0], "radius": 20}}, 3,
     "needs 'surface2'"),
    ({"surface1": {"shape": "cylinder", "center": [0, 0], "radius": 20},
      "surface2": {"shape": "plane", "normal": [0, 1], "offset": 1}}, 3,
     "path 'helix' surface2: 'normal' must have 3 values"),
    ({"shape": "circle", "center": [0, 0], "radius": 1}, 4, "dim must be 2"),
    ("circle", 2, "expected a mapping"),
])
def test_path_from_spec_errors(spec, dim: int, problem: str) -> None:
    with pytest.raises(PathError) as info:
        path_from_spec("helix", spec, dim)
    assert str(info.value).startswith("path 'helix'")
    assert problem in str(info.value), str(info.value)
