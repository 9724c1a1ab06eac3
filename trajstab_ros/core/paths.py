"""Implicit paths: planar curves φ(x, y) = 0 and space curves φ1(q) = φ2(q) = 0.

Every field gives φ, ∇φ and ∇²φ in closed form (built-ins) or from sympy (expressions,
derived once at load time and compiled to numpy). Units: metres; φ in the unit its formula
implies (for a circle, m²).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class PathError(ValueError):
    """A path specification that cannot be used; the message names the path and the problem."""


class ScalarField(Protocol):
    """A smooth scalar field φ: R^dim -> R."""

    dim: int

    def value(self, q: np.ndarray) -> float: ...

    def gradient(self, q: np.ndarray) -> np.ndarray:  # shape (dim,)
        ...

    def hessian(self, q: np.ndarray) -> np.ndarray:  # shape (dim, dim)
        ...


# Built-ins (frozen dataclasses, each implementing ScalarField):
#   Circle(center=(cx, cy), radius=r)        φ = (x-cx)² + (y-cy)² - r²            (dim 2)
#   Line(angle=a, offset=c)                  φ = -sin(a) x + cos(a) y + c          (dim 2)
#   Ellipse(center=(cx, cy), semi_axes=(a, b), rotation=0.0)
#                                            φ = (x'/a)² + (y'/b)² - 1 in the rotated frame (dim 2)
#   Cylinder(center=(cx, cy), radius=r)      φ = (x-cx)² + (y-cy)² - r², axis ∥ z  (dim 3)
#   Plane(normal=(a, b, c), offset=d)        φ = a x + b y + c z + d (normal NOT normalised)
#   Sphere(center=(cx, cy, cz), radius=r)    φ = |q - c|² - r²                      (dim 3)
#   Expression(text, dim, name)              sympy; symbols x, y (dim 2) or x, y, z (dim 3)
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


def field_from_spec(spec: Mapping[str, Any], dim: int, where: str) -> ScalarField:
    """Build a field from a flat parameter mapping.

    ``spec`` has ``shape`` in {circle, line, ellipse, cylinder, plane, sphere, expression} and
    that shape's keys (``center``, ``radius``, ``angle``, ``offset``, ``semi_axes``,
    ``rotation``, ``normal``, ``expression``). ``where`` names the path in error messages,
    e.g. ``"segment 'phi1'"``. Raises PathError.
    """
    raise NotImplementedError


def path_from_spec(name: str, spec: Mapping[str, Any], dim: int) -> Path:
    """A PlanarPath (dim 2: the keys of one field directly in ``spec``) or a SpaceCurve
    (dim 3: ``spec['surface1']`` and ``spec['surface2']`` are field specs). Raises PathError."""
    raise NotImplementedError
