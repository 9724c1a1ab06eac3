"""``trajstab analyze``: the sampled loop's stability, rates and steady state, before a run.

Everything is computed by ``core.stability`` from the core's laws; this module turns it
into the one-page report (text, rich), the JSON (the same fields), the figure
``stability_map.png`` and the pre-flight warnings of ``trajstab run``.

- ``analysis_dict(setup, full=True)``: the JSON-able result (``full``: with the start and
  switch points from the reference loop and the off-path map's data; the pre-flight skips
  those, it needs only the on-path check).
- ``format_report(result)``: the text report.
- ``preflight_warnings(setup)``: one line per loop predicted unstable at the configured dt.
- ``stability_map(setup, result, path)``: the figure.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trajstab_ros.app.console import text_table
from trajstab_ros.app.overrides import RunSetup

FIGURE_NAME = "stability_map.png"
JSON_NAME = "stability.json"
MAP_POINTS = 56  # grid points per axis of the planar map


# ---------------------------------------------------------------- numbers -> text/json


def _complex(value: complex | None) -> list[float] | None:
    return None if value is None else [float(value.real), float(value.imag)]


def _finite(value: float) -> float | None:
    """JSON has no inf: None stands for it (documented per field)."""
    return float(value) if math.isfinite(value) else None


def _pole(value: complex | None) -> str:
    if value is None:
        return "—"
    if abs(value.imag) < 1e-9 * max(1.0, abs(value.real)):
        return f"{value.real:.4g}"
    return f"{value.real:.4g}{'+' if value.imag >= 0 else '−'}{abs(value.imag):.3g}j"


def _rate(hz: float) -> str:
    if hz == 0.0:
        return "any"
    if math.isinf(hz):
        return "none (unstable in continuous time)"
    return f"{hz:.4g} Hz"


def _needed(dt_max: float | None) -> float:
    """The rate (Hz) a JSON dt_max asks for: None (any dt) -> 0, 0 -> inf."""
    if dt_max is None:
        return 0.0
    return math.inf if dt_max == 0.0 else 1.0 / dt_max


def _dt(seconds: float) -> str:
    if math.isinf(seconds):
        return "any"
    return f"{seconds * 1e3:.4g} ms"


def loop_dict(stability) -> dict[str, Any]:
    """One ``core.stability.LoopStability`` as JSON (complex numbers as [re, im]; dt_max
    None = any dt up to core.stability.DT_CEILING; rate_needed None = no rate suffices)."""
    return {
        "name": stability.name,
        "stable": bool(stability.stable),
        "spectral_radius": stability.spectral_radius,
        "margin": stability.margin,
        "dt_max": _finite(stability.dt_max),
        "rate_needed": _finite(stability.rate_needed),
        "discrete_eigenvalues": [_complex(v) for v in stability.discrete],
        "continuous_equivalents": [_complex(v) for v in stability.continuous_equivalents],
        "poles": [_complex(v) for v in stability.poles],
        "neutral_eigenvalue": _complex(stability.neutral),
        "neutral_poles": stability.neutral_poles,
        "slowest_pole": _complex(stability.slowest),
        "fastest_pole": _complex(stability.fastest),
        "time_constant": _finite(stability.time_constant),
        "settle_time": _finite(stability.settle_time),
        "worst_point": stability.worst_point,
        "spectral_radius_at_double_dt": stability.spectral_radius_at_double_dt,
    }


def _warning(name: str, stability, dt: float) -> str:
    needed = stability.rate_needed
    if math.isinf(needed):
        return (f"{name}: unstable at every dt (the continuous loop has an unstable mode, "
                f"pole {_pole(stability.slowest)} 1/s)")
    return (f"{name}: predicted unstable at dt = {dt:g} s ({1.0 / dt:.4g} Hz; spectral "
            f"radius {stability.spectral_radius:.4g}): it needs a control rate of at least "
            f"{needed:.4g} Hz (dt ≤ {stability.dt_max:.4g} s)")


def analysis_dict(setup: RunSetup, full: bool = True) -> dict[str, Any]:
    """The analysis of ``setup`` at its dt as JSON-able data (see the module docstring)."""
    from trajstab_ros.core import stability as core

    loop = setup.loop
    dt = loop.plant.dt
    analysis = core.analyse_loop(loop)
    warnings = [_warning(f"segment {s.segment}", s.translation, dt)
                for s in analysis.segments if not s.translation.stable]
    if analysis.attitude is not None and not analysis.attitude.stable:
        warnings.append(_warning("attitude", analysis.attitude, dt))
    segments = []
    for segment in analysis.segments:
        steady = segment.steady
        segments.append({
            "segment": segment.segment,
            "planar": segment.planar,
            **loop_dict(segment.translation),
            "steady": {"phi1": steady.phi1, "phi2": steady.phi2,
                       "distance": steady.distance, "speed": steady.speed,
                       "speed_error": steady.speed_error},
        })
    result: dict[str, Any] = {
        "scenario": setup.name, "dt": dt, "rate": 1.0 / dt,
        "law": loop.trajectory.law,
        "segments": segments,
        "attitude": None if analysis.attitude is None else loop_dict(analysis.attitude),
    }
    if full:
        entries = core.segment_entries(loop)
        result["entries"] = [{
            "segment": e.segment, "time": e.time, "position": e.position,
            "velocity": e.velocity, "distance": e.distance, "dt_max": _finite(e.dt_max),
            "inside": bool(e.inside)} for e in entries.entries]
        result["diverged"] = entries.diverged
        result["trajectory"] = entries.trajectory.tolist()
        for entry in entries.entries:
            if not entry.inside:
                what = "starts" if entry.time == 0.0 else f"is switched to at t = {entry.time:g} s"
                warnings.append(
                    f"segment {entry.segment} {what} with the robot "
                    f"{entry.distance:.3g} m off its path, outside the region stable at "
                    f"dt = {dt:g} s (there it needs ≥ {_rate(1.0 / entry.dt_max)})")
        if entries.diverged:
            warnings.append(f"the reference loop diverged before the last switch: "
                            f"{entries.diverged}")
        if not segments[0]["planar"]:
            approach = core.approach_profile(loop, 0, loop.plant.initial_state.position)
            result["approach"] = {"distance": approach.distance,
                                  "dt_max": [_finite(v) for v in approach.dt_max],
                                  "stable_within": approach.stable_within}
    result["warnings"] = warnings
    return result


def preflight_warnings(setup: RunSetup) -> list[str]:
    """The on-path check of ``trajstab run``: one line per loop predicted unstable."""
    return analysis_dict(setup, full=False)["warnings"]


def format_report(result: dict[str, Any]) -> str:
    """The one-page text report of ``analysis_dict``'s result."""
    dt = result["dt"]
    lines = [f"{result['scenario']}: the sampled closed loop at dt = {dt:g} s "
             f"({result['rate']:.4g} Hz), law {result['law']}; linearised about the steady "
             "motion on each path (worst of several points along it)"]
    rows = []
    loops = list(result["segments"]) + ([result["attitude"]] if result["attitude"] else [])
    for item in loops:
        slow = item["slowest_pole"]
        fast = item["fastest_pole"]
        rows.append([
            item["name"],
            "yes" if item["stable"] else "NO",
            f"{item['spectral_radius']:.4f} ({item['margin']:+.4f})",
            _dt(math.inf if item["dt_max"] is None else item["dt_max"]),
            _rate(_needed(item["dt_max"])),
            _pole(None if slow is None else complex(*slow)),
            _pole(None if fast is None else complex(*fast)),
            "—" if item["settle_time"] is None else f"{item['settle_time']:.3g} s",
        ])
    lines.append(text_table(["loop", "stable", "ρ (margin)", "largest dt", "needs",
                             "slowest pole [1/s]", "fastest pole [1/s]", "settle (1 %)"],
                            rows))
    for item in loops:
        needed = _needed(item["dt_max"])
        if needed == 0.0:
            continue
        from trajstab_ros.core.stability import UNSTABLE_TOLERANCE

        half = item["spectral_radius_at_double_dt"]
        here = "stable" if item["stable"] else "UNSTABLE"
        there = "stable" if half <= 1.0 + UNSTABLE_TOLERANCE else "UNSTABLE"
        lines.append(
            f"  {item['name']}: needs ≥ {_rate(needed)}; at {result['rate']:.4g} Hz {here} "
            f"(ρ = {item['spectral_radius']:.4g}), at {result['rate'] / 2:.4g} Hz {there} "
            f"(ρ = {half:.4g})")
    steady_rows = []
    for segment in result["segments"]:
        steady = segment["steady"]
        offset = (f"φ* = {steady['phi1']:.4g}" if segment["planar"]
                  else f"φ1*, φ2* = {steady['phi1']:.2g}, {steady['phi2']:.2g}")
        steady_rows.append([segment["segment"], offset, f"{steady['distance']:.4g} m",
                            f"{steady['speed']:.4g} m/s", f"{steady['speed_error']:.4g} m/s",
                            _pole(None if segment["neutral_eigenvalue"] is None
                                  else complex(*segment["neutral_eigenvalue"]))])
    lines += ["", "Predicted steady motion (what the run settles to):",
              text_table(["segment", "offset", "distance", "speed ‖v‖", "speed error",
                          "neutral μ (along path)"], steady_rows)]
    if result.get("attitude"):
        attitude = result["attitude"]
        poles = ", ".join(_pole(complex(*p)) for p in attitude["poles"])
        lines.append(f"\nattitude poles [1/s]: {poles}"
                     + (f" ({attitude['neutral_poles']} neutral: the linearisation does not "
                        "decide, the convergence there is nonlinear)"
                        if attitude["neutral_poles"] else ""))
    if "entries" in result:
        dim = 2 if result["segments"][0]["planar"] else 3
        entry_rows = [[e["segment"], f"{e['time']:g} s",
                       "(" + ", ".join(f"{v:.3f}" for v in e["position"][:dim]) + ")",
                       f"{e['distance']:.3g} m",
                       _rate(_needed(e["dt_max"])),
                       "yes" if e["inside"] else "NO"]
                      for e in result["entries"]]
        lines += ["", "Start and switches (reference loop at this dt), local stability there:",
                  text_table(["segment", "entered", "position [m]", "off path", "needs",
                              "inside"], entry_rows)]
        if "approach" in result:
            approach = result["approach"]
            lines.append(f"approach start → path: stable at this dt within "
                         f"{approach['stable_within']:.3g} m of the path (start "
                         f"{approach['distance'][-1]:.3g} m off)")
    if result["warnings"]:
        lines += [""] + [f"WARNING: {w}" for w in result["warnings"]]
    else:
        lines += ["", "No warnings: every loop is stable at this dt and every segment begins "
                  "inside its stable region."]
    return "\n".join(lines)


# ---------------------------------------------------------------- figure


def _box(points: Sequence[np.ndarray], margin: float) -> tuple[np.ndarray, np.ndarray]:
    stacked = np.vstack([np.atleast_2d(p)[:, :2] for p in points if len(p)])
    return stacked.min(axis=0) - margin, stacked.max(axis=0) + margin


def stability_map(setup: RunSetup, result: dict[str, Any], path: Path,
                  extra_points: Sequence[tuple[str, np.ndarray]] = ()) -> Path:
    """``stability_map.png``: planar paths: per segment, the control rate the sampled loop
    needs (1/largest stable dt, log colour) over the plane for that segment's law, the
    contour of the configured rate (inside it: stable), every path (the segment's solid),
    the reference trajectory, the start and the switch points; space curves: the rate
    needed along the approach start → path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    from trajstab_ros.app.plot import display_name
    from trajstab_ros.core import stability as core
    from trajstab_ros.core.curves import sample_path

    loop = setup.loop
    segments = loop.trajectory.segments
    rate = result["rate"]
    if not result["segments"][0]["planar"]:
        approach = result["approach"]
        fig, ax = plt.subplots(figsize=(8.0, 5.0), dpi=100)
        needed = [1.0 / v if v else np.nan for v in approach["dt_max"]]
        ax.semilogy(approach["distance"], needed, label="rate needed (1/largest stable dt)")
        ax.axhline(rate, color="k", ls="--", label=f"configured {rate:.4g} Hz")
        ax.axvline(approach["distance"][-1], color="tab:red", ls=":", label="start")
        ax.set_xlabel(f"distance from {display_name(segments[0].name)} along start → path [m]")
        ax.set_ylabel("control rate [Hz]")
        ax.set_title(f"{result['scenario']}: sampled-loop stability on the approach")
        ax.legend()
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)
        return path

    traced = [sample_path(s.path, step=0.1, extent=200.0) for s in segments]
    start = loop.plant.initial_state.position[:2]
    entries = [np.array(e["position"][:2]) for e in result.get("entries", [])]
    closed = [t for t in traced if len(t) > 2 and np.allclose(t[0], t[-1])]
    low, high = _box([start[None], *entries, *closed], 3.0)
    side = float(max(high - low))
    centre = (low + high) / 2.0
    low, high = centre - side / 2.0, centre + side / 2.0
    xs = np.linspace(low[0], high[0], MAP_POINTS)
    ys = np.linspace(low[1], high[1], MAP_POINTS)
    grid_x, grid_y = np.meshgrid(xs, ys)
    points = np.c_[grid_x.ravel(), grid_y.ravel()]
    count = len(segments)
    fig, axes = plt.subplots(1, count, figsize=(5.2 * count, 5.4), dpi=100, squeeze=False)
    norm = LogNorm(vmin=1.0, vmax=1e6)
    image = None
    trajectory = np.array(result.get("trajectory", []))
    for index, (ax, segment) in enumerate(zip(axes[0], segments, strict=True)):
        local = core.local_dt_max_grid(loop, segment.path, points)
        with np.errstate(divide="ignore"):
            needed = np.where(local > 0.0, 1.0 / local, 1e6).reshape(grid_x.shape)
        needed = np.clip(needed, 1.0, 1e6)
        image = ax.pcolormesh(xs, ys, needed, norm=norm, cmap="viridis", shading="auto")
        ax.contour(xs, ys, needed, levels=[rate], colors="w", linewidths=1.5)
        for other, points_on in zip(segments, traced, strict=True):
            inside = points_on[(points_on[:, 0] >= low[0]) & (points_on[:, 0] <= high[0])
                               & (points_on[:, 1] >= low[1]) & (points_on[:, 1] <= high[1])]
            ax.plot(inside[:, 0], inside[:, 1], "-" if other is segment else "--",
                    color="tab:red" if other is segment else "0.85",
                    lw=2.0 if other is segment else 1.0)
        if len(trajectory):
            ax.plot(trajectory[:, 0], trajectory[:, 1], color="k", lw=0.6, alpha=0.6)
        ax.plot(*start, "o", color="tab:orange", ms=8, mec="k", label="start")
        for entry in result.get("entries", [])[1:]:
            ax.plot(*entry["position"][:2], "*", color="tab:orange" if entry["inside"]
                    else "tab:red", ms=13, mec="k",
                    label=f"switch to {display_name(entry['segment'])} ({entry['time']:g} s)")
        for _label, point in extra_points:
            ax.plot(*np.asarray(point)[:2], "x", color="w", ms=7, mew=1.5)
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_aspect("equal")
        ax.set_title(f"{display_name(segment.name)}'s field: white = {rate:.4g} Hz boundary")
        ax.set_xlabel("x [m]")
        if index == 0:
            ax.set_ylabel("y [m]")
            ax.legend(loc="lower right", fontsize=7)
    fig.colorbar(image, ax=list(axes[0]), shrink=0.8,
                 label="control rate needed [Hz] (1 / largest stable dt)")
    fig.suptitle(f"{result['scenario']}: where the sampled loop is stable at "
                 f"dt = {result['dt']:g} s")
    fig.savefig(path)
    plt.close(fig)
    return path
