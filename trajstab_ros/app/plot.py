"""The seed's figures from a run's time series (matplotlib, Agg backend, no display needed).

``make_figures(run_bag, out, title)`` draws every figure of a bag read by ``app.runbag``;
the ``plot_*`` functions draw one each from an ``analysis.Series``. Each takes several runs
as well (a sequence of ``Trace``: label and series, e.g. ``trajstab compare``): they are
drawn over each other, one line style per run (solid, dashed, ...), quantities keeping
their colours, the run's label in the legend.

Every figure is ``FIGURE_SIZE`` inches at ``DPI`` dots per inch, i.e. ``FIGURE_PIXELS``
(800 × 600 px), saved without tight bounding boxes so the size never changes:

- ``trajectory.png``: the robot trajectory against the reference curves (dashed). Planar
  paths (Q1): x-y plot, equal axes, legend 'Robot trajectory', 'φ1', 'φ2', 'φ3' (the
  segment names). Space curves (Q2/Q3): 3D, the two surfaces translucent, the curve dashed.
- ``error.png``: the path error over time (the seed's e = φ; φ1 and φ2 on space curves)
  and, below, |e| and the distance to the path on a log scale with the settling tolerance.
- ``speed.png``: ‖v‖ and the speed error ṡ_des − ṡ over time.
- ``attitude.png`` (when the run has an attitude target): the geodesic attitude error, log.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from trajstab_ros.app.analysis import ReferenceCurve, Series, Tolerances  # noqa: E402
from trajstab_ros.app.errors import CliError  # noqa: E402

if TYPE_CHECKING:
    from trajstab_ros.app.runbag import RunBag

FIGURE_SIZE = (8.0, 6.0)  # inches
DPI = 100
FIGURE_PIXELS = (int(FIGURE_SIZE[0] * DPI), int(FIGURE_SIZE[1] * DPI))  # width, height
MAX_3D_POINTS = 4000  # 3D lines are drawn point by point; more adds time, not detail
LOG_FLOOR = 1e-16  # exact zeros shown at this level on log axes


@dataclass(frozen=True)
class Trace:
    """One run of a figure with several: its legend ``label`` and its ``series``."""

    label: str
    series: Series


#: Line style of the first, second, ... run of a figure with several.
RUN_STYLES = ("-", "--", ":", "-.")
#: Trajectory colour of each run (one run: the seed's colours).
RUN_COLORS = ("tab:red", "tab:blue", "tab:green", "tab:purple")


def _traces(series: Series | Sequence[Trace]) -> list[Trace]:
    """One series or several runs as a list of traces."""
    return [Trace("", series)] if isinstance(series, Series) else list(series)


def _style(index: int) -> str:
    return RUN_STYLES[index % len(RUN_STYLES)]


def _label(text: str, trace: Trace, several: bool) -> str:
    """The legend entry of a quantity: with several runs, the run's label added."""
    return f"{text} ({trace.label})" if several else text


@dataclass(frozen=True)
class SurfaceMesh:
    """A surface patch to draw translucently: grids ``x``, ``y``, ``z`` (m) of equal shape."""

    name: str
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray


# ---------------------------------------------------------------- surfaces
# A space curve is drawn on its two surfaces (core.paths.SURFACE_SHAPES): each shape has a
# legend label and, unless it is an expression, a mesh.

def _number(x: float) -> str:
    return f"{x:g}"


def _round_label(spec: Mapping[str, Any]) -> str:
    """'x² + y² = 400', '(x - 1)² + y² + (z + 2)² = 9' for a cylinder (axis ∥ z) or a sphere."""
    axes = "xy" if spec["shape"] == "cylinder" else "xyz"
    terms = [f"{axis}²" if c == 0 else f"({axis} {'-' if c > 0 else '+'} {_number(abs(c))})²"
             for axis, c in zip(axes, list(spec.get("center", ())), strict=False)]
    return f"{' + '.join(terms)} = {_number(float(spec['radius']) ** 2)}"


def _plane_label(spec: Mapping[str, Any]) -> str:
    """'y + z = 10' for normal [0, 1, 1] and offset -10."""
    terms = []
    for axis, c in zip("xyz", spec["normal"], strict=True):
        if c == 0:
            continue
        coefficient = "" if abs(c) == 1 else _number(abs(c))
        terms.append(("-" if c < 0 else "+", f"{coefficient}{axis}"))
    text = ("-" if terms[0][0] == "-" else "") + terms[0][1]
    text += "".join(f" {sign} {term}" for sign, term in terms[1:])
    return f"{text} = {_number(-float(spec.get('offset', 0.0)))}"


def _cylinder_mesh(name: str, spec: Mapping[str, Any], lo: np.ndarray, hi: np.ndarray
                   ) -> SurfaceMesh | None:
    cx, cy = (float(v) for v in spec.get("center", (0.0, 0.0)))
    radius = float(spec["radius"])
    angle, z = np.meshgrid(np.linspace(0, 2 * np.pi, 61), np.linspace(lo[2], hi[2], 2))
    return SurfaceMesh(name, cx + radius * np.cos(angle), cy + radius * np.sin(angle), z)


def _plane_mesh(name: str, spec: Mapping[str, Any], lo: np.ndarray, hi: np.ndarray
                ) -> SurfaceMesh | None:
    a, b, c = (float(v) for v in spec["normal"])
    d = float(spec.get("offset", 0.0))
    if abs(c) < 1e-9:  # parallel to z: not a function z(x, y)
        return None
    x, y = np.meshgrid(np.linspace(lo[0], hi[0], 2), np.linspace(lo[1], hi[1], 2))
    return SurfaceMesh(name, x, y, -(a * x + b * y + d) / c)


def _sphere_mesh(name: str, spec: Mapping[str, Any], lo: np.ndarray, hi: np.ndarray
                 ) -> SurfaceMesh | None:
    cx, cy, cz = (float(v) for v in spec.get("center", (0.0, 0.0, 0.0)))
    radius = float(spec["radius"])
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 41), np.linspace(0, np.pi, 21))
    return SurfaceMesh(name, cx + radius * np.cos(u) * np.sin(v),
                       cy + radius * np.sin(u) * np.sin(v), cz + radius * np.cos(v))


#: Legend label of each surface shape (keys: core.paths.SURFACE_SHAPES, a test keeps them).
SURFACE_LABELS: dict[str, Callable[[Mapping[str, Any]], str]] = {
    "cylinder": _round_label,
    "plane": _plane_label,
    "sphere": _round_label,
    "expression": lambda spec: f"{spec.get('expression')} = 0",
}
#: Mesh of each surface shape that can be drawn (an expression is not: no closed form).
SURFACE_MESHES: dict[str, Callable[..., SurfaceMesh | None]] = {
    "cylinder": _cylinder_mesh,
    "plane": _plane_mesh,
    "sphere": _sphere_mesh,
}


def surface_label(spec: Mapping[str, Any]) -> str:
    """A legend label for a surface spec, e.g. 'x² + y² = 400', 'y + z = 10'."""
    label = SURFACE_LABELS.get(str(spec.get("shape")))
    return label(spec) if label is not None else str(spec.get("shape"))


def surface_mesh(name: str, spec: Mapping[str, Any], extent: np.ndarray) -> SurfaceMesh | None:
    """A mesh for a built-in surface ``spec`` (shape cylinder, plane or sphere and its keys, as
    in the trajectory manager's parameters) covering the box ``extent`` = [[min], [max]] (m).

    None for shapes it cannot draw (expressions), or a plane parallel to the z axis."""
    mesh = SURFACE_MESHES.get(str(spec.get("shape", "")))
    if mesh is None:
        return None
    return mesh(name, spec, np.asarray(extent[0], float), np.asarray(extent[1], float))


def display_name(name: str) -> str:
    """Segment names as the seed writes them: 'phi1' -> 'φ1'."""
    return name.replace("phi", "φ")


def _new_figure(rows: int = 1):
    fig, axes = plt.subplots(rows, 1, figsize=FIGURE_SIZE, dpi=DPI, sharex=True,
                             squeeze=False)
    return fig, [ax for (ax,) in axes]


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _mark_segments(ax, series: Series) -> None:
    """Dotted vertical lines where the active segment changes, labelled with its name."""
    changes = np.flatnonzero(np.diff(series.segment) != 0) + 1
    for index in changes:
        ax.axvline(series.t[index], color="0.5", linestyle=":", linewidth=1)
        ax.annotate(display_name(series.segment_names[series.segment[index]]),
                    (series.t[index], 1.0),
                    xycoords=("data", "axes fraction"), xytext=(3, -12),
                    textcoords="offset points", fontsize=8, color="0.35")


def _positive(values: np.ndarray) -> np.ndarray:
    return np.maximum(np.abs(values), LOG_FLOOR)


def plot_trajectory(series: Series | Sequence[Trace], path: Path,
                    curves: Sequence[ReferenceCurve] = (),
                    surfaces: Sequence[SurfaceMesh] = (), planar: bool | None = None,
                    title: str = "") -> Path:
    """Robot trajectory (of each run) against the reference curves (2D for planar runs,
    else 3D)."""
    traces = _traces(series)
    several = len(traces) > 1
    positions = np.vstack([trace.series.position for trace in traces])
    if planar is None:
        planar = not surfaces and bool(np.all(positions[:, 2] == 0.0))
    if planar:
        fig, (ax,) = _new_figure()
        for index, trace in enumerate(traces):
            ax.plot(trace.series.position[:, 0], trace.series.position[:, 1], linewidth=2,
                    linestyle=_style(index),
                    color=RUN_COLORS[index % len(RUN_COLORS)] if several else None,
                    label=_label("Robot trajectory", trace, several))
        for curve in curves:
            ax.plot(curve.points[:, 0], curve.points[:, 1], "--", linewidth=1.5,
                    label=display_name(curve.name))
        _planar_limits(ax, positions, curves)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.3)
    else:
        fig = plt.figure(figsize=FIGURE_SIZE, dpi=DPI)
        ax = fig.add_subplot(projection="3d")
        for surface, color in zip(surfaces, ("tab:blue", "tab:orange", "tab:green"),
                                  strict=False):
            ax.plot_surface(surface.x, surface.y, surface.z, color=color, alpha=0.15,
                            linewidth=0, shade=False)
            # A proxy so the translucent surface has a legend entry.
            ax.plot([], [], color=color, alpha=0.4, linewidth=6, label=surface.name)
        for curve in curves:
            points = curve.points
            ax.plot(points[:, 0], points[:, 1], points[:, 2], "--", color="k", linewidth=1.2,
                    label=f"reference path ({display_name(curve.name)})")
        for index, trace in enumerate(traces):
            color = RUN_COLORS[index % len(RUN_COLORS)]
            stride = max(1, len(trace.series.t) // MAX_3D_POINTS)
            p = trace.series.position[::stride]
            ax.plot(p[:, 0], p[:, 1], p[:, 2], color=color, linewidth=2,
                    linestyle=_style(index), label=_label("Robot trajectory", trace, several))
            if index == 0 or not np.array_equal(trace.series.position[0],
                                                traces[0].series.position[0]):
                ax.scatter(*trace.series.position[0], color=color, s=20,
                           label=_label("start", trace, several))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        _equal_3d(ax, positions, curves)
    ax.legend(loc="upper left" if not planar else "best", fontsize=9)
    ax.set_title(title or "Robot trajectory and reference path")
    return _save(fig, path)


def _planar_limits(ax, position: np.ndarray, curves: Sequence[ReferenceCurve]) -> None:
    """Frame the trajectory and the closed reference curves; open curves (lines, traced to
    the edge of the marker box) are clipped instead of setting the scale."""
    closed = [c.points for c in curves
              if len(c.points) > 2 and np.allclose(c.points[0], c.points[-1], atol=1e-6)]
    points = np.vstack([position[:, :2], *(p[:, :2] for p in closed)])
    points = points[np.all(np.isfinite(points), axis=1)]
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.08 * max(float(np.max(hi - lo)), 1.0)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)


def _equal_3d(ax, position: np.ndarray, curves: Sequence[ReferenceCurve]) -> None:
    """Equal scale on the three axes, around the trajectory and the curves."""
    points = np.vstack([position, *(c.points for c in curves)])
    points = points[np.all(np.isfinite(points), axis=1)]
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 1e-3)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


def plot_error(series: Series | Sequence[Trace], path: Path,
               tolerances: Tolerances | None = None, planar: bool | None = None,
               title: str = "") -> Path:
    """Tracking error over time (of each run): φ (linear, as in the seed) and |e|, d
    (log)."""
    tolerances = tolerances or Tolerances()
    traces = _traces(series)
    several = len(traces) > 1
    if planar is None:
        planar = all(bool(np.all(trace.series.error[:, 1] == 0.0)) for trace in traces)
    fig, (top, bottom) = _new_figure(2)
    with_distance = False
    for index, trace in enumerate(traces):
        run, style = trace.series, _style(index)
        if planar:
            top.plot(run.t, run.error[:, 0], "C0", linestyle=style,
                     label=_label("e = φ", trace, several))
        else:
            top.plot(run.t, run.error[:, 0], "C0", linestyle=style,
                     label=_label("e1 = φ1", trace, several))
            top.plot(run.t, run.error[:, 1], "C1", linestyle=style,
                     label=_label("e2 = φ2", trace, several))
        bottom.semilogy(run.t, _positive(run.path_error), "C0", linestyle=style,
                        label=_label("|e|", trace, several))
        if run.distance is not None and np.any(np.isfinite(run.distance)):
            with_distance = True
            bottom.semilogy(run.t, _positive(run.distance), "C1", linestyle=style,
                            label=_label("distance d [m]", trace, several))
    top.set_ylabel("e [unit of φ]")
    top.set_title(title or "Tracking error")
    if with_distance:
        bottom.axhline(tolerances.distance, color="k", linestyle="--", linewidth=1,
                       label=f"settling tolerance {tolerances.distance:g} m")
    else:
        bottom.axhline(tolerances.path_error, color="k", linestyle="--", linewidth=1,
                       label=f"settling tolerance {tolerances.path_error:g}")
    bottom.set_ylabel("|e|, d (log)")
    bottom.set_xlabel("t [s]")
    return _finish_time_plots(fig, (top, bottom), traces[0].series, path)


def _finish_time_plots(fig, axes, series: Series, path: Path) -> Path:
    """Segment marks (of ``series``), grid and legend on each time axis; save the
    figure."""
    for ax in axes:
        _mark_segments(ax, series)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def plot_speed(series: Series | Sequence[Trace], path: Path,
               speed_setpoint: float | None = None, title: str = "") -> Path:
    """Speed ‖v‖ (with ṡ_des when known) and the speed error ṡ_des − ṡ over time (of each
    run)."""
    traces = _traces(series)
    several = len(traces) > 1
    fig, (top, bottom) = _new_figure(2)
    for index, trace in enumerate(traces):
        run, style = trace.series, _style(index)
        top.plot(run.t, run.speed, "C0", linestyle=style, label=_label("|v|", trace, several))
        bottom.plot(run.t, run.error[:, 2], color="tab:orange", linestyle=style,
                    label=_label("ṡ_des − ṡ", trace, several))
    if speed_setpoint is not None:
        top.axhline(speed_setpoint, color="k", linestyle="--", linewidth=1,
                    label=f"ṡ_des = {speed_setpoint:g} m/s")
    top.set_ylabel("speed [m/s]")
    top.set_title(title or "Speed along the path")
    bottom.set_ylabel("speed error [m/s]")
    bottom.set_xlabel("t [s]")
    return _finish_time_plots(fig, (top, bottom), traces[0].series, path)


def plot_attitude(series: Series | Sequence[Trace], path: Path,
                  tolerances: Tolerances | None = None, title: str = "") -> Path | None:
    """Geodesic attitude error to the target (log scale) of each run that has one; None
    if none has."""
    traces = [trace for trace in _traces(series) if trace.series.attitude_error is not None]
    if not traces:
        return None
    several = len(traces) > 1
    tolerances = tolerances or Tolerances()
    fig, (ax,) = _new_figure()
    for index, trace in enumerate(traces):
        ax.semilogy(trace.series.t, _positive(trace.series.attitude_error), "C0",
                    linestyle=_style(index), label=_label("attitude error", trace, several))
    ax.axhline(tolerances.attitude, color="k", linestyle="--", linewidth=1,
               label=f"{tolerances.attitude:g} rad")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("geodesic angle to target [rad]")
    ax.set_title(title or "Attitude error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def plot_all(series: Series | Sequence[Trace], out_dir: Path,
             curves: Sequence[ReferenceCurve] = (),
             surfaces: Sequence[SurfaceMesh] = (), speed_setpoint: float | None = None,
             tolerances: Tolerances | None = None, title: str = "") -> list[Path]:
    """Every figure (of one run, or of several overlaid) into ``out_dir`` (created);
    returns the files written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = [trace.series for trace in _traces(series)]
    planar = not surfaces and all(
        bool(np.all(run.position[:, 2] == 0.0)) and bool(np.all(run.error[:, 1] == 0.0))
        for run in runs)
    prefix = f"{title}: " if title else ""
    written = [
        plot_trajectory(series, out_dir / "trajectory.png", curves, surfaces, planar,
                        f"{prefix}robot trajectory and reference path"),
        plot_error(series, out_dir / "error.png", tolerances, planar,
                   f"{prefix}tracking error"),
        plot_speed(series, out_dir / "speed.png", speed_setpoint, f"{prefix}speed along the path"),
    ]
    attitude = plot_attitude(series, out_dir / "attitude.png", tolerances,
                             f"{prefix}attitude error")
    if attitude is not None:
        written.append(attitude)
    return written


# ---------------------------------------------------------------- a run's figures

def _surfaces(run_bag: RunBag, others: Sequence[RunBag] = ()) -> list[SurfaceMesh]:
    """The meshes of the run's space-curve surfaces, around the trajectories (of the run
    and ``others``) and its curves."""
    from trajstab_ros.app.runbag import surface_specs

    specs = surface_specs(run_bag.parameters)
    if not specs:
        return []
    points = [run_bag.series.position, *(other.series.position for other in others)] + \
        [c.points for c in run_bag.curves]
    points = np.vstack([p for p in points if len(p)])
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.15 * max(float(np.max(hi - lo)), 1.0)
    extent = np.array([lo - pad, hi + pad])
    meshes = [surface_mesh(surface_label(spec), spec, extent) for _, spec in specs]
    return [mesh for mesh in meshes if mesh is not None]


def make_figures(run_bag: RunBag | Sequence[tuple[str, RunBag]], out: Path,
                 title: str) -> list[Path]:
    """Every figure of ``run_bag`` into ``out`` (created); CliError if it cannot be written.

    Several (label, bag) pairs give the figures with the runs overlaid; the reference
    paths, surfaces and segment marks are the first run's."""
    from trajstab_ros.core.schema import TRAJECTORY_MANAGER

    runs = [("", run_bag)] if not isinstance(run_bag, Sequence) else list(run_bag)
    first = runs[0][1]
    values = (first.parameters or {}).get(TRAJECTORY_MANAGER, {})
    speed = values.get("speed", 2.0 if values else None)
    series: Series | list[Trace] = (first.series if len(runs) == 1 else
                                    [Trace(label, bag.series) for label, bag in runs])
    try:
        out.mkdir(parents=True, exist_ok=True)
        return plot_all(series, out, first.curves,
                        _surfaces(first, [bag for _, bag in runs[1:]]),
                        speed_setpoint=speed, title=title)
    except OSError as error:
        raise CliError(f"cannot write figures to {out}: {error.strerror}") from None
