"""Plain-float 3-vector arithmetic: the one cross product and dot product of the core.

On single 3-vectors numpy's per-call overhead dominates the arithmetic (``np.cross`` is
~10x slower than these expressions, creating a (3,) array costs as much as a dozen float
operations), so the core computes on tuples of floats and its per-step values (states,
measurements, setpoints, commands) are float tuples too; arrays appear only at the edges
(analysis, linearisation, a test's expectation). The arguments are fixed tuples (``Vec3``,
``Quat``), not any sequence: the modules compiled with mypyc (setup.py) then pass them as
unboxed C structs, not Python objects.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Vec3 = tuple[float, float, float]
# A quaternion (x, y, z, w) as 4 floats.
Quat = tuple[float, float, float, float]
# What the laws take as a vector: an array, or a tuple of floats as the codec decodes it (a
# union of both, so the compiled build does not insist on one of them).
Vector = Sequence[float] | np.ndarray
# A 3x3 matrix as its 9 values row by row (r00, r01, ..., r22).
Rows = tuple[float, float, float, float, float, float, float, float, float]


def xyz(v: Vector) -> Vec3:
    """The three components of an array, tuple or list as Python floats."""
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else v
    return (float(x), float(y), float(z))


def xyzw(q: Vector) -> Quat:
    """The four components of a quaternion (x, y, z, w) array, tuple or list as floats."""
    x, y, z, w = q.tolist() if isinstance(q, np.ndarray) else q
    return (float(x), float(y), float(z), float(w))


ZERO: Vec3 = (0.0, 0.0, 0.0)


def dot(a: Vec3, b: Vec3) -> float:
    """a · b."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    """a × b."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def scaled(k: float, a: Vec3) -> Vec3:
    """k a."""
    return (k * a[0], k * a[1], k * a[2])
