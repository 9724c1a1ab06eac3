"""Stability of the *sampled* closed loop, predicted from the core's own laws.

The map linearised is the lockstep step itself (``reference.loop_step`` without gates):
measure → the law's setpoint → the commands → one zero-order-hold ``plant.step`` of dt.
Its Jacobian is taken by the chain rule of two numerically differentiated stages, both the
core's functions:

    x_k+1 = S_dt(x_k, u(x_k))   →   J(dt) = ∂S_dt/∂x + ∂S_dt/∂u · ∂u/∂x

u(x) = ``reference.state_commands`` (the controllers' answer, no dt in it) is differentiated
once per point; S_dt = ``plant.step`` once per dt (for the translation it does not depend on
the point: the plant is linear in p, v, F). So a bisection on dt or a map over the plane
costs linear algebra, not law evaluations; ``direct_jacobian`` differentiates the whole
step at once, and the tests keep both equal.

Coordinates. Translation: (x, y, ẋ, ẏ) on planar paths (the Q1 loop acts in the plane;
z is not part of it), (p, v) on space curves, with the attitude held at its target (the
translational laws do not read the attitude; the attitude laws do not read the position,
so the two loops are analysed apart). Attitude: (δ, ω), R = R_target exp(S(δ)), δ and ω in
the body frame, about the target at rest.

Steady motion on a path (what the linearisation is about): the velocity loop converged
(q̇ = the law's velocity setpoint) and no motion across the path. On a planar path that is
the offset point on each normal where the setpoint has no normal component (for the seed's
field φ*‖∇φ‖² = -ṡ_d sin θ / k_e); on a space curve the path itself (e = ė = 0, ṡ = ṡ_des).
The motion along the path is time-varying: the step's Jacobian is evaluated at
``POINTS_PER_PATH`` points spread along the path and the worst case is taken. This is the
frozen-time (slowly varying) approximation: per step the point moves ṡ·dt, ~1e-4 of the
curvature radius in the presets, and on lines and circles the field is invariant under
the motion along the path, so the frozen eigenvalues are the step's exact Floquet factors
up to a rotation by ṡ·dt/r. Along the path the position is neutral (a shift along the orbit
is another orbit): the one eigenvalue whose eigenvector is the path tangent (≈ 1) is
reported as ``neutral`` and left out of the spectral radius.

Continuous-time poles are the dt → 0 limit of the same map, (J(h) - I)/h with one
Richardson step: no second copy of the plant's equations. The discrete eigenvalues' own
continuous equivalents are log(μ)/dt (principal branch; a negative real μ gives Im = π/dt,
the sign that the mode alternates every step).

Off the path (``local_stability``): the same linearisation at any state, and the sampled
loop counted as stable there at dt when sampling adds no unstable mode: as many
eigenvalues |μ| > 1 as continuous poles with Re s > 0 (inside a circle the continuous field
itself spreads trajectories along it; that is not the sampling's doing).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from trajstab_ros.core import attitude as so3
from trajstab_ros.core.config import LoopConfig
from trajstab_ros.core.controllers import law_setpoint
from trajstab_ros.core.curves import sample_path
from trajstab_ros.core.paths import Path, PlanarPath
from trajstab_ros.core.plant import RigidBodyState, make_state, measure, step
from trajstab_ros.core.reference import path_step, state_commands
from trajstab_ros.core.schedule import path_distance
from trajstab_ros.core.vec3 import ZERO, xyz

#: Points along each path at which the step is linearised (the worst is reported).
POINTS_PER_PATH = 8
#: A mode counts as unstable when |μ| exceeds 1 by more than this (exactly neutral modes,
#: such as the Q3 attitude's rotation, stay at |μ| = 1 to the finite differences' ~1e-9).
UNSTABLE_TOLERANCE = 1e-6
#: A continuous pole with |Re s| below this fraction of the largest |s| counts as neutral
#: (the finite differences leave ~1e-6 of it on exactly neutral modes).
NEUTRAL_FRACTION = 1e-4
#: Relative precision of the largest stable dt (bisection on log dt).
DT_PRECISION = 1e-4
#: Largest dt searched (s): a loop stable up to here is reported as stable "for any dt".
DT_CEILING = 10.0
#: The reference loop of ``segment_entries`` runs this long (s) past the last switch.
AFTER_ENTRY = 3.0
#: Settle time: the slowest mode's error falls to this fraction of its initial size.
SETTLE_FRACTION = 0.01


# ---------------------------------------------------------------- linearisation


def _jacobian(function: Callable[[np.ndarray], np.ndarray], x: np.ndarray,
              relative_step: float = 1e-6) -> np.ndarray:
    """Central differences, step relative_step·max(1, |x_i|) per coordinate."""
    x = np.asarray(x, dtype=float)
    columns = []
    for i in range(len(x)):
        h = relative_step * max(1.0, abs(float(x[i])))
        up, down = x.copy(), x.copy()
        up[i] += h
        down[i] -= h
        columns.append((np.asarray(function(up)) - np.asarray(function(down))) / (2.0 * h))
    return np.array(columns).T


class Coordinates:
    """How a sub-loop's coordinates x become a plant state, its commands u(x) and back.

    ``embed(x)`` -> RigidBodyState; ``commands(x)`` -> u; ``after(x, u, dt)`` -> the
    coordinates of ``plant.step`` from embed(x) under u; ``extract(state)`` -> x."""

    def __init__(self, loop: LoopConfig, path: Path) -> None:
        self.loop = loop
        self.path = path

    def embed(self, x: np.ndarray) -> RigidBodyState:
        raise NotImplementedError

    def extract(self, state: RigidBodyState) -> np.ndarray:
        raise NotImplementedError

    def commands(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def after(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        raise NotImplementedError


class Translation(Coordinates):
    """(x, y, ẋ, ẏ) on a planar path, (p, v) on a space curve (m, m/s, world); the attitude
    at its target (or the initial attitude without an attitude loop), at rest."""

    def __init__(self, loop: LoopConfig, path: Path) -> None:
        super().__init__(loop, path)
        self.dim = 2 if isinstance(path, PlanarPath) else 3
        initial = loop.plant.initial_state
        self._quaternion = (initial.quaternion if loop.attitude is None else
                            so3.matrix_to_quat(loop.attitude.target_rotation))

    def embed(self, x: np.ndarray) -> RigidBodyState:
        p, v = np.zeros(3), np.zeros(3)
        p[:self.dim], v[:self.dim] = x[:self.dim], x[self.dim:]
        return make_state(p, v, self._quaternion, np.zeros(3))

    def extract(self, state: RigidBodyState) -> np.ndarray:
        return np.array(state.position[:self.dim] + state.velocity[:self.dim])

    def commands(self, x: np.ndarray) -> np.ndarray:
        return np.array(state_commands(self.loop, self.path, self.embed(x))[0][:self.dim])

    def after(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        force = np.zeros(3)
        force[:self.dim] = u
        return self.extract(step(self.embed(x), self.loop.plant.params, xyz(force), ZERO, dt))


class Attitude(Coordinates):
    """(δ, ω): R = R_target exp(S(δ)), δ (rad) and ω (rad/s) in the body frame."""

    def __init__(self, loop: LoopConfig, path: Path) -> None:
        super().__init__(loop, path)
        assert loop.attitude is not None
        self._target = np.asarray(loop.attitude.target_rotation, dtype=float)
        self._position = loop.plant.initial_state.position  # m, world

    def embed(self, x: np.ndarray) -> RigidBodyState:
        rotation = self._target @ so3.rotvec_to_matrix(np.asarray(x[:3], dtype=float))
        return make_state(self._position, np.zeros(3), so3.matrix_to_quat(rotation), x[3:])

    def extract(self, state: RigidBodyState) -> np.ndarray:
        relative = self._target.T @ so3.quat_to_matrix(state.quaternion)
        return np.concatenate([so3.matrix_to_rotvec(relative), state.angular_velocity])

    def commands(self, x: np.ndarray) -> np.ndarray:
        return np.array(state_commands(self.loop, self.path, self.embed(x))[1])

    def after(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        return self.extract(step(self.embed(x), self.loop.plant.params, ZERO, xyz(u), dt))


@dataclass
class Linearization:
    """The step's Jacobian at one state: J(dt) = S_x(dt) + S_u(dt) U_x."""

    coordinates: Coordinates
    x: np.ndarray
    command_jacobian: np.ndarray  # U_x = ∂u/∂x
    _plant_cache: dict = field(default_factory=dict, repr=False)

    @classmethod
    def at(cls, coordinates: Coordinates, x: np.ndarray) -> Linearization:
        x = np.asarray(x, dtype=float)
        return cls(coordinates, x, _jacobian(coordinates.commands, x))

    def plant_jacobians(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(∂S/∂x, ∂S/∂u) of ``plant.step`` over dt at (x, u(x))."""
        if dt not in self._plant_cache:
            u = np.asarray(self.coordinates.commands(self.x), dtype=float)
            s_x = _jacobian(lambda y: self.coordinates.after(y, u, dt), self.x)
            s_u = _jacobian(lambda w: self.coordinates.after(self.x, w, dt), u)
            self._plant_cache[dt] = (s_x, s_u)
        return self._plant_cache[dt]

    def step_jacobian(self, dt: float) -> np.ndarray:
        s_x, s_u = self.plant_jacobians(dt)
        return s_x + s_u @ self.command_jacobian

    def continuous_jacobian(self) -> np.ndarray:
        """A = lim (J(h) - I)/h, one Richardson step (the error is O(h²‖A‖³))."""
        n = len(self.x)
        rough = (self.step_jacobian(1e-7) - np.eye(n)) / 1e-7
        h = 1e-3 / max(1.0, float(np.abs(rough).max()))
        coarse = (self.step_jacobian(h) - np.eye(n)) / h
        fine = (self.step_jacobian(h / 2) - np.eye(n)) / (h / 2)
        return 2.0 * fine - coarse


def direct_jacobian(loop: LoopConfig, coordinates: Coordinates, x: np.ndarray,
                    dt: float) -> np.ndarray:
    """The Jacobian of the whole step ``reference.path_step`` by central differences (the
    check of the chain rule above)."""
    def whole(y: np.ndarray) -> np.ndarray:
        return coordinates.extract(path_step(loop, coordinates.path, coordinates.embed(y), dt))
    return _jacobian(whole, x)


# ---------------------------------------------------------------- steady motion


def steady_state(loop: LoopConfig, path: Path, point: np.ndarray) -> np.ndarray:
    """The steady motion's translation coordinates near ``point`` (on the path): planar:
    moved along the normal to where the law's velocity setpoint has no normal component,
    velocity = that setpoint; space: the point, velocity = the setpoint (ṡ_des t̂ there)."""
    coordinates = Translation(loop, path)
    dim = coordinates.dim
    base = np.asarray(point, dtype=float)[:dim]

    def setpoint_velocity(q: np.ndarray) -> np.ndarray:
        x = np.concatenate([q, np.zeros(dim)])
        return np.array(law_setpoint(loop.trajectory, path,
                                     measure(coordinates.embed(x))).velocity[:dim])

    if dim == 2:
        gradient = np.asarray(path.phi.gradient(base), dtype=float)
        normal = gradient / np.linalg.norm(gradient)

        def across(s: float) -> float:
            return float(normal @ setpoint_velocity(base + s * normal))

        offset = 0.0
        for _ in range(50):  # Newton on the normal velocity (smooth, nearly linear here)
            value = across(offset)
            h = 1e-7 * max(1.0, abs(offset))
            slope = (across(offset + h) - across(offset - h)) / (2.0 * h)
            if slope == 0.0 or not math.isfinite(slope):
                break
            change = value / slope
            offset -= change
            if abs(change) < 1e-14 * max(1.0, abs(offset)):
                break
        base = base + offset * normal
    return np.concatenate([base, setpoint_velocity(base)])


def path_points(path: Path, count: int = POINTS_PER_PATH,
                near: np.ndarray | None = None) -> np.ndarray:
    """``count`` points spread along the path (m, world); an open path (a line) is sampled
    within 20 m of ``near`` (default: the traced stretch's middle)."""
    points = sample_path(path, step=0.25, extent=200.0)
    if len(points) == 0:
        raise ValueError(f"path '{path.name}': no point of it found within 200 m")
    closed = len(points) > 2 and np.allclose(points[0], points[-1])
    if closed:
        points = points[:-1]
    else:
        centre = points[len(points) // 2] if near is None else np.asarray(near, float)
        distance = np.linalg.norm(points[:, :len(centre)] - centre[:3], axis=1)
        points = points[distance <= distance.min() + 20.0]
    index = np.linspace(0, len(points), count, endpoint=False).astype(int)
    return points[index]


# ---------------------------------------------------------------- modes


@dataclass
class Modes:
    """Eigenvalues of the step at dt (discrete), which one is neutral, and the spectrum."""

    dt: float
    discrete: np.ndarray  # complex, all modes
    neutral: int | None  # index of the along-path neutral mode (None: none taken out)

    @property
    def active(self) -> np.ndarray:
        """The eigenvalues without the neutral one."""
        keep = np.ones(len(self.discrete), dtype=bool)
        if self.neutral is not None:
            keep[self.neutral] = False
        return self.discrete[keep]

    @property
    def spectral_radius(self) -> float:
        active = self.active
        return float(np.abs(active).max()) if len(active) else 0.0

    @property
    def stable(self) -> bool:
        return self.spectral_radius <= 1.0 + UNSTABLE_TOLERANCE

    @property
    def continuous_equivalents(self) -> np.ndarray:
        """log(μ)/dt (1/s), principal branch."""
        with np.errstate(divide="ignore"):
            return np.log(self.active.astype(complex)) / self.dt


def _modes(jacobian: np.ndarray, dt: float, tangent: np.ndarray | None) -> Modes:
    eigenvalues, vectors = np.linalg.eig(jacobian)
    neutral = None
    if tangent is not None:
        alignment = np.abs(tangent.conj() @ vectors) / np.linalg.norm(vectors, axis=0)
        neutral = int(np.argmax(alignment))
    return Modes(dt, eigenvalues, neutral)


def _tangent_vector(coordinates: Translation, x: np.ndarray) -> np.ndarray:
    """(t̂, 0): the along-path direction in translation coordinates (velocity direction)."""
    velocity = x[coordinates.dim:]
    norm = float(np.linalg.norm(velocity))
    tangent = np.zeros(len(x))
    if norm > 0.0:
        tangent[:coordinates.dim] = velocity / norm
    return tangent


# ---------------------------------------------------------------- one loop on one path


@dataclass
class LoopStability:
    """One sub-loop (a segment's translation, or the attitude) at the configured dt.

    Rates in 1/s, dt in s. ``poles``: continuous-time poles (dt → 0) at the worst point,
    the neutral one left out; ``discrete``: the step's eigenvalues at dt there;
    ``continuous_equivalents`` log(μ)/dt of those; ``neutral`` the along-path eigenvalue;
    ``dt_max`` the largest stable dt (inf: stable up to DT_CEILING; 0: the continuous loop
    itself is unstable); ``slowest``/``fastest`` the poles of smallest and largest |s|
    (neutral modes |Re s| ≈ 0 aside, ``neutral_poles`` counts them)."""

    name: str
    dt: float
    stable: bool
    spectral_radius: float
    dt_max: float
    discrete: list[complex]
    continuous_equivalents: list[complex]
    poles: list[complex]
    neutral: complex | None
    slowest: complex | None
    fastest: complex | None
    neutral_poles: int
    worst_point: list[float]
    #: The spectral radius at half the configured rate (2 dt): how the loop fares there.
    spectral_radius_at_double_dt: float = math.nan

    @property
    def margin(self) -> float:
        """1 - spectral radius (> 0 stable)."""
        return 1.0 - self.spectral_radius

    @property
    def rate_needed(self) -> float:
        """1/dt_max (Hz): the smallest control rate for these gains (0: any)."""
        if self.dt_max == 0.0:
            return math.inf
        return 0.0 if math.isinf(self.dt_max) else 1.0 / self.dt_max

    @property
    def time_constant(self) -> float:
        """1/|Re s| of the slowest non-neutral pole (s; inf if none)."""
        if self.slowest is None or self.slowest.real >= 0.0:
            return math.inf
        return -1.0 / self.slowest.real

    @property
    def settle_time(self) -> float:
        """Time (s) for the slowest mode to fall to SETTLE_FRACTION of its size."""
        return math.log(1.0 / SETTLE_FRACTION) * self.time_constant


class _Analysis:
    """Linearisations of one sub-loop at several points, with the worst case per dt."""

    def __init__(self, coordinates: Coordinates, states: Sequence[np.ndarray],
                 tangents: Sequence[np.ndarray | None]) -> None:
        self.coordinates = coordinates
        self.linearizations = [Linearization.at(coordinates, x) for x in states]
        self.tangents = list(tangents)

    def modes(self, dt: float) -> list[Modes]:
        return [_modes(lin.step_jacobian(dt), dt, tangent)
                for lin, tangent in zip(self.linearizations, self.tangents, strict=True)]

    def worst(self, dt: float) -> tuple[int, Modes]:
        modes = self.modes(dt)
        index = int(np.argmax([m.spectral_radius for m in modes]))
        return index, modes[index]

    def stable(self, dt: float) -> bool:
        return self.worst(dt)[1].stable

    def poles(self, index: int) -> tuple[np.ndarray, complex | None]:
        lin = self.linearizations[index]
        a = lin.continuous_jacobian()
        eigenvalues, vectors = np.linalg.eig(a)
        tangent = self.tangents[index]
        if tangent is None:
            return eigenvalues, None
        alignment = np.abs(tangent @ vectors) / np.linalg.norm(vectors, axis=0)
        neutral = int(np.argmax(alignment))
        return np.delete(eigenvalues, neutral), complex(eigenvalues[neutral])

    def largest_stable_dt(self, start: float) -> float:
        """Bisection (on log dt) between a stable and an unstable dt."""
        lo = start
        while not self.stable(lo):
            lo /= 4.0
            if lo < 1e-9:
                return 0.0
        hi = lo * 2.0
        while self.stable(hi):
            lo, hi = hi, hi * 2.0
            if hi > DT_CEILING:
                return math.inf
        while hi / lo > 1.0 + DT_PRECISION:
            middle = math.sqrt(lo * hi)
            if self.stable(middle):
                lo = middle
            else:
                hi = middle
        return lo


def _summarise(name: str, analysis: _Analysis, dt: float) -> LoopStability:
    index, modes = analysis.worst(dt)
    poles, neutral_pole = analysis.poles(index)
    scale = max(1.0, float(np.abs(poles).max())) if len(poles) else 1.0
    neutral_mask = np.abs(poles.real) <= NEUTRAL_FRACTION * scale
    moving = poles[~neutral_mask]
    order = np.argsort(np.abs(moving))
    dt_max = analysis.largest_stable_dt(dt)
    if len(moving) and moving.real.max() > 0.0:
        dt_max = 0.0  # the continuous loop itself has an unstable mode here
    neutral = (complex(modes.discrete[modes.neutral]) if modes.neutral is not None
               else (complex(neutral_pole) if neutral_pole is not None else None))
    return LoopStability(
        name=name, dt=dt, stable=modes.stable and dt_max > 0.0,
        spectral_radius=modes.spectral_radius, dt_max=dt_max,
        discrete=[complex(v) for v in modes.active],
        continuous_equivalents=[complex(v) for v in modes.continuous_equivalents],
        poles=[complex(v) for v in poles], neutral=neutral,
        slowest=complex(moving[order[0]]) if len(moving) else None,
        fastest=complex(moving[order[-1]]) if len(moving) else None,
        neutral_poles=int(neutral_mask.sum()),
        worst_point=[float(v) for v in analysis.linearizations[index].x],
        spectral_radius_at_double_dt=analysis.worst(2.0 * dt)[1].spectral_radius)


# ---------------------------------------------------------------- segments and the loop


@dataclass
class SteadyMotion:
    """The predicted steady motion on a path: φ* (the law's φ there; φ1, φ2 on a space
    curve), distance (m, first order |φ|/‖∇φ‖), speed ‖q̇‖ (m/s) and the law's speed
    error ṡ_d - ṡ (m/s; the seed's ṡ = J's first row · q̇). Averages over the points."""

    phi1: float
    phi2: float
    distance: float
    speed: float
    speed_error: float


@dataclass
class SegmentStability:
    """A segment: its translation's stability and its predicted steady motion."""

    segment: str
    planar: bool
    translation: LoopStability
    steady: SteadyMotion


def _steady_motion(loop: LoopConfig, path: Path, states: Sequence[np.ndarray],
                   coordinates: Translation) -> SteadyMotion:
    rows = []
    for x in states:
        sp = law_setpoint(loop.trajectory, path, measure(coordinates.embed(x)))
        rows.append((sp.phi1, sp.phi2, path_distance(path, coordinates.embed(x).position),
                     float(np.linalg.norm(x[coordinates.dim:])), sp.speed_error))
    mean = np.mean(np.array(rows), axis=0)
    return SteadyMotion(*(float(v) for v in mean))


def analyse_segment(loop: LoopConfig, index: int, dt: float | None = None,
                    points: int = POINTS_PER_PATH) -> SegmentStability:
    """The segment's translation at dt (default: the plant's)."""
    dt = loop.plant.dt if dt is None else float(dt)
    segment = loop.trajectory.segments[index]
    coordinates = Translation(loop, segment.path)
    near = loop.plant.initial_state.position[:coordinates.dim]
    states = [steady_state(loop, segment.path, p)
              for p in path_points(segment.path, points, near)]
    tangents = [_tangent_vector(coordinates, x) for x in states]
    analysis = _Analysis(coordinates, states, tangents)
    return SegmentStability(segment.name, coordinates.dim == 2,
                            _summarise(segment.name, analysis, dt),
                            _steady_motion(loop, segment.path, states, coordinates))


def analyse_attitude(loop: LoopConfig, dt: float | None = None) -> LoopStability | None:
    """The attitude loop about its target at rest (None without an attitude controller)."""
    if loop.attitude is None:
        return None
    dt = loop.plant.dt if dt is None else float(dt)
    coordinates = Attitude(loop, loop.trajectory.segments[0].path)
    analysis = _Analysis(coordinates, [np.zeros(6)], [None])
    return _summarise("attitude", analysis, dt)


@dataclass
class LoopAnalysis:
    """Every segment's translation and the attitude loop at dt."""

    dt: float
    segments: list[SegmentStability]
    attitude: LoopStability | None

    @property
    def loops(self) -> list[LoopStability]:
        return [s.translation for s in self.segments] + (
            [self.attitude] if self.attitude is not None else [])

    @property
    def unstable(self) -> list[LoopStability]:
        return [loop for loop in self.loops if not loop.stable]


def analyse_loop(loop: LoopConfig, dt: float | None = None) -> LoopAnalysis:
    """The on-path analysis of every segment (and the attitude) at dt (default: plant's):
    what ``trajstab run`` checks before it starts."""
    dt = loop.plant.dt if dt is None else float(dt)
    segments = [analyse_segment(loop, i, dt) for i in range(len(loop.trajectory.segments))]
    return LoopAnalysis(dt, segments, analyse_attitude(loop, dt))


# ---------------------------------------------------------------- off the path


def local_dt_max(loop: LoopConfig, path: Path, position: np.ndarray,
                 velocity: np.ndarray | None = None, dts: np.ndarray | None = None) -> float:
    """The largest dt (s) at which sampling adds no unstable mode to the translation at
    this state (velocity default: at rest). At rest the linearisation's poles are exactly
    the field's own local rates (the eigenvalues of ∂v̄/∂q for Q1) and the velocity loop's
    (-k_q): the stiffness the sampled loop must resolve there; a moving state adds the
    feed-forward's ∇²v̄·q̇ terms (the start and the switches are checked at their actual
    velocities). ``dts``: candidate
    steps (ascending); the answer is the last before the first that fails (0 if the first
    fails, inf if none does)."""
    dts = dt_candidates(count=2401) if dts is None else dts  # 0.6 % apart
    return float(local_dt_max_grid(loop, path, np.atleast_2d(position),
                                   None if velocity is None else np.atleast_2d(velocity),
                                   dts)[0])


def dt_candidates(low: float = 1e-6, high: float = 1.0, count: int = 241) -> np.ndarray:
    """Log-spaced candidate steps (s) for the maps (241 over six decades: 6 % apart)."""
    return np.geomspace(low, high, count)


def local_dt_max_grid(loop: LoopConfig, path: Path, positions: np.ndarray,
                      velocities: np.ndarray | None = None,
                      dts: np.ndarray | None = None) -> np.ndarray:
    """``local_dt_max`` at many positions (n, dim) at once: the commands' Jacobian per point,
    the plant's per candidate dt (the translation's step does not depend on the point),
    then batched eigenvalues."""
    dts = dt_candidates() if dts is None else np.asarray(dts, dtype=float)
    coordinates = Translation(loop, path)
    dim = coordinates.dim
    positions = np.asarray(positions, dtype=float)[:, :dim]
    u_x = []
    for i, q in enumerate(positions):
        v = np.zeros(3) if velocities is None else np.asarray(velocities[i], dtype=float)
        x = np.concatenate([q, v[:dim]])
        u_x.append(_jacobian(coordinates.commands, x))
    u_x = np.array(u_x)  # (n, dim, 2 dim)
    reference = Linearization(coordinates, np.zeros(2 * dim), u_x[0])
    n = 2 * dim
    eye = np.eye(n)

    def closed(dt: float, gains: np.ndarray) -> np.ndarray:
        s_x, s_u = reference.plant_jacobians(dt)
        return s_x + s_u @ gains

    # Continuous poles: the same step in the dt → 0 limit (one Richardson step, h scaled
    # to the stiffest point so that h·‖A‖ ≤ 1e-3 everywhere).
    rough = (closed(1e-7, u_x) - eye) / 1e-7
    h = 1e-3 / max(1.0, float(np.abs(rough).max()))
    a = 2.0 * (closed(h / 2, u_x) - eye) / (h / 2) - (closed(h, u_x) - eye) / h
    poles = np.linalg.eigvals(a)  # (n_points, n)
    scale = np.maximum(1.0, np.abs(poles).max(axis=1))
    unstable_c = np.sum(poles.real > NEUTRAL_FRACTION * scale[:, None], axis=1)
    plant = [reference.plant_jacobians(float(dt)) for dt in dts]
    s_x = np.array([p[0] for p in plant])  # (m, n, n)
    s_u = np.array([p[1] for p in plant])  # (m, n, dim)
    result = np.empty(len(positions))
    chunk = max(1, 200_000 // (len(dts) * n * n))
    for begin in range(0, len(positions), chunk):
        gains = u_x[begin:begin + chunk]  # (c, dim, n)
        jac = s_x[None] + np.einsum("mij,cjk->cmik", s_u, gains)  # (c, m, n, n)
        radius = np.abs(np.linalg.eigvals(jac))  # (c, m, n)
        unstable_d = np.sum(radius > 1.0 + UNSTABLE_TOLERANCE, axis=2)  # (c, m)
        failing = unstable_d > unstable_c[begin:begin + chunk, None]
        for offset, row in enumerate(failing):
            first = int(np.argmax(row)) if row.any() else -1
            result[begin + offset] = (math.inf if first < 0 else
                                      float(dts[first - 1]) if first > 0 else 0.0)
    return result


# ---------------------------------------------------------------- start and switches


@dataclass
class Entry:
    """The state in which a segment begins (the start for the first, else the robot's
    position at the switch, from ``reference.run_discrete``), and the local stability there:
    ``dt_max`` the largest dt at which sampling adds no unstable mode at that state for the
    segment's law (``local_dt_max``), ``inside`` whether the configured dt is below it."""

    segment: str
    time: float
    position: list[float]
    velocity: list[float]
    distance: float  # m, first order, to the segment's path
    dt_max: float
    inside: bool
    peak_speed: float = math.nan  # m/s, the reference loop's, until the next entry
    diverged_at: float | None = None  # s, when the reference loop left the envelope on it


@dataclass
class Entries:
    """Every segment entry reached; ``diverged`` the reference loop's message if it left
    the envelope before the last switch (None otherwise)."""

    entries: list[Entry]
    diverged: str | None
    trajectory: np.ndarray  # (n, 3) positions (m, world) of the reference run, subsampled


def _last_switch_time(loop: LoopConfig) -> float | None:
    """The last scheduled switch (s) when every switch is by time, else None."""
    segments = loop.trajectory.segments
    if any(s.switch != "time" for s in segments[:-1]):
        return None
    return float(sum(s.duration for s in segments[:-1]))


def segment_entries(loop: LoopConfig, dt: float | None = None,
                    horizon: float = 600.0) -> Entries:
    """The start and every switch of the schedule, from the reference loop at the plant's dt
    run to ``AFTER_ENTRY`` s past the last switch (``horizon`` s at most when a switch is by
    event), each checked at dt (default: the plant's). Each entry also says what the
    reference loop did next: its peak speed until the next entry, and the time it left the
    envelope if it did so on that segment (the local check is a linearisation; the run is
    the large-signal answer)."""
    from trajstab_ros.core.reference import LoopDiverged, run_discrete

    dt = loop.plant.dt if dt is None else float(dt)
    segments = loop.trajectory.segments
    last = _last_switch_time(loop)
    duration = (last + AFTER_ENTRY if last is not None else
                min(horizon, loop.plant.duration or horizon))
    diverged = diverged_at = None
    try:
        run = run_discrete(loop, duration=duration)
    except LoopDiverged as error:
        run, diverged, diverged_at = error.run, str(error), error.t
    initial = loop.plant.initial_state
    states = [(0, 0, initial.position, initial.velocity)]
    for index in range(1, len(segments)):
        hits = np.flatnonzero(run.segment == index)
        if len(hits):
            k = int(hits[0])
            states.append((index, k, run.position[k], run.velocity[k]))
    entries = []
    speed = np.linalg.norm(run.velocity, axis=1)
    for number, (index, k, position, velocity) in enumerate(states):
        path = segments[index].path
        local = local_dt_max(loop, path, position, velocity)
        end = states[number + 1][1] if number + 1 < len(states) else len(run)
        on_this = diverged_at is not None and number == len(states) - 1
        entries.append(Entry(
            segments[index].name, float(run.t[k]) if len(run) else 0.0,
            [float(v) for v in position], [float(v) for v in velocity],
            float(path_distance(path, position)), local, dt <= local,
            peak_speed=float(speed[k:end].max()) if end > k else math.nan,
            diverged_at=float(diverged_at) if on_this else None))
    trajectory = run.position[::max(1, len(run) // 4000)]
    return Entries(entries, diverged, trajectory)


@dataclass
class Approach:
    """Local stability along the straight line from a point to the nearest traced point of
    a path (space curves): distances (m from the path) and dt_max (s) along it, and the
    distance within which the configured dt is stable all the way to the path."""

    distance: list[float]
    dt_max: list[float]
    stable_within: float


def approach_profile(loop: LoopConfig, index: int, start: np.ndarray,
                     dt: float | None = None, count: int = 60) -> Approach:
    """``local_dt_max`` (at rest) along start → the path's nearest traced point."""
    dt = loop.plant.dt if dt is None else float(dt)
    path = loop.trajectory.segments[index].path
    traced = sample_path(path, step=0.1, extent=200.0)
    start = np.asarray(start, dtype=float)
    dim = 2 if isinstance(path, PlanarPath) else 3
    nearest = traced[int(np.argmin(np.linalg.norm(traced[:, :dim] - start[:dim], axis=1)))]
    fractions = np.linspace(0.0, 1.0, count)
    points = nearest[None, :dim] + fractions[:, None] * (start[None, :dim] - nearest[:dim])
    local = local_dt_max_grid(loop, path, points)
    distances = [float(path_distance(path, np.pad(q, (0, 3 - dim)))) for q in points]
    within = 0.0
    for distance, value in zip(distances, local, strict=True):
        if value < dt:
            break
        within = distance
    return Approach(distances, [float(v) for v in local], within)
