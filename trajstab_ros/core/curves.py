"""The reference paths as points, traced on the implicit curve (for markers and figures).

One tracer for both kinds of path: project a seed onto the curve {F(q) = 0} (F = φ for a
planar path, F = (φ1, φ2) for a space curve) by Gauss-Newton, then walk along the tangent
(∇φ rotated by 90° in the plane, ∇φ1 × ∇φ2 in space) with a fixed step, re-projecting after
every step. A closed curve ends when the walk returns to its start; an open curve (a line)
is traced both ways until it leaves the box |q_i| <= extent. Only values and gradients of
the fields are used, so built-ins and expressions are handled alike. Visualisation only:
no control law uses these points.
"""
from __future__ import annotations

import numpy as np

from trajstab_ros.core.paths import PlanarPath, SpaceCurve

Path = PlanarPath | SpaceCurve

# Seeds tried in turn (3D; planar paths use x, y). Off the origin so that the common
# centred shapes (whose gradient vanishes at their centre) do not stall the projection.
_SEEDS = np.array([[0.3, 0.7, 0.5], [7.0, -3.0, 2.0], [-11.0, 13.0, -5.0], [30.0, 25.0, 10.0]])


def _residual_and_jacobian(path: Path, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(path, PlanarPath):
        point = q[:2]
        residual = np.array([path.phi.value(point)])
        jacobian = np.zeros((1, 3))
        jacobian[0, :2] = path.phi.gradient(point)
        return residual, jacobian
    residual = np.array([path.phi1.value(q), path.phi2.value(q)])
    jacobian = np.vstack([path.phi1.gradient(q), path.phi2.gradient(q)])
    return residual, jacobian


def _tangent(path: Path, q: np.ndarray) -> np.ndarray | None:
    _, jacobian = _residual_and_jacobian(path, q)
    if isinstance(path, PlanarPath):
        gx, gy = jacobian[0, 0], jacobian[0, 1]
        tangent = np.array([gy, -gx, 0.0])
    else:
        tangent = np.cross(jacobian[0], jacobian[1])
    norm = float(np.linalg.norm(tangent))
    return tangent / norm if norm > 1e-12 and np.isfinite(norm) else None


def _project(path: Path, q: np.ndarray, iterations: int = 50) -> np.ndarray | None:
    """Gauss-Newton (minimum-norm) projection of q onto the curve; None if it fails."""
    q = q.astype(float).copy()
    if isinstance(path, PlanarPath):
        q[2] = 0.0
    for _ in range(iterations):
        residual, jacobian = _residual_and_jacobian(path, q)
        gram = jacobian @ jacobian.T
        if not np.all(np.isfinite(gram)) or abs(np.linalg.det(gram)) < 1e-18:
            return None
        q = q - jacobian.T @ np.linalg.solve(gram, residual)
        if not np.all(np.isfinite(q)):
            return None
        if np.linalg.norm(residual) < 1e-10:
            return q
    residual, _ = _residual_and_jacobian(path, q)
    return q if np.linalg.norm(residual) < 1e-6 else None


def _walk(path: Path, start: np.ndarray, direction: float, step: float, extent: float,
          max_points: int) -> tuple[list[np.ndarray], bool]:
    """Points from ``start`` along ±tangent; (points, closed)."""
    points = [start]
    q = start
    travelled = 0.0
    for _ in range(max_points):
        tangent = _tangent(path, q)
        if tangent is None:
            return points, False
        candidate = _project(path, q + direction * step * tangent)
        if candidate is None:
            return points, False
        travelled += float(np.linalg.norm(candidate - q))
        q = candidate
        if travelled > 3.0 * step and np.linalg.norm(q - start) < 0.75 * step:
            points.append(start.copy())
            return points, True
        if np.max(np.abs(q)) > extent:
            return points, False
        points.append(q)
    return points, False


def sample_path(path: Path, step: float = 0.25, extent: float = 100.0,
                max_points: int = 5000) -> np.ndarray:
    """Points (n, 3) on ``path`` about ``step`` m apart, in order; empty if none was found
    within the box |q_i| <= ``extent`` m (z = 0 for planar paths)."""
    for seed in _SEEDS:
        start = _project(path, seed)
        if start is None or np.max(np.abs(start)) > extent:
            continue
        forward, closed = _walk(path, start, +1.0, step, extent, max_points)
        if closed:
            return np.array(forward)
        backward, _ = _walk(path, start, -1.0, step, extent, max_points)
        return np.array(backward[::-1] + forward[1:])
    return np.zeros((0, 3))


def tangent_orientations(points: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4; x, y, z, w) that turn the x axis onto the direction of travel at
    each of ``points`` (n, 3): towards the next point, the last one keeping the one before.

    The shortest rotation from x = (1, 0, 0) to the unit direction d: q ∝ (x × d, 1 + x·d)
    = (0, −d_z, d_y, 1 + d_x); for d = −x (no unique shortest rotation) half a turn about z.
    A repeated point keeps the previous orientation (identity at the start)."""
    count = len(points)
    result = np.tile([0.0, 0.0, 0.0, 1.0], (count, 1))
    if count < 2:
        return result
    steps = np.diff(np.asarray(points, dtype=float), axis=0)
    steps = np.vstack([steps, steps[-1:]])
    for index, step in enumerate(steps):
        norm = float(np.linalg.norm(step))
        if norm < 1e-12:
            if index:
                result[index] = result[index - 1]
            continue
        dx, dy, dz = step / norm
        quaternion = np.array([0.0, -dz, dy, 1.0 + dx])
        size = float(np.linalg.norm(quaternion))
        result[index] = quaternion / size if size > 1e-9 else (0.0, 0.0, 1.0, 0.0)
    return result
