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

#: What the analysis raises for a geometry it cannot handle (no point of a path found, a
#: singular linearisation): ``trajstab analyze`` fails with one line, the pre-flight warns.
ANALYSIS_ERRORS = (ValueError, ArithmeticError, np.linalg.LinAlgError)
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
            "inside": bool(e.inside), "peak_speed": e.peak_speed,
            "diverged_at": e.diverged_at} for e in entries.entries]
        result["diverged"] = entries.diverged
        entered = {e.segment for e in entries.entries}
        result["not_entered"] = [s.name for s in loop.trajectory.segments
                                 if s.name not in entered]
        result["trajectory"] = entries.trajectory.tolist()
        for entry in entries.entries:
            if not entry.inside:
                what = "starts" if entry.time == 0.0 else f"is switched to at t = {entry.time:g} s"
                warnings.append(
                    f"segment {entry.segment} {what} with the robot "
                    f"{entry.distance:.3g} m off its path, outside the region stable at "
                    f"dt = {dt:g} s (there it needs ≥ {_rate(1.0 / entry.dt_max)})")
        if entries.diverged:
            warnings.append(f"the reference loop at this dt diverged: {entries.diverged}")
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
                       "yes" if e["inside"] else "NO",
                       f"{e['peak_speed']:.3g} m/s" + (
                           f", diverged at {e['diverged_at']:g} s" if e["diverged_at"]
                           is not None else "")]
                      for e in result["entries"]]
        lines += ["", "Start and switches (reference loop at this dt), local stability there, "
                  "and what the reference loop did next:",
                  text_table(["segment", "entered", "position [m]", "off path", "needs",
                              "inside", "then: peak speed"], entry_rows)]
        if result.get("not_entered"):
            lines.append("not entered by the reference loop (its run ended first): "
                         + ", ".join(result["not_entered"]))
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
                  extra_points: Sequence[tuple[str, np.ndarray, bool, bool]] = ()) -> Path:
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
    start = np.array(loop.plant.initial_state.position[:2])
    entries = list(result.get("entries", []))
    closed = [t for t in traced if len(t) > 2 and np.allclose(t[0], t[-1])]
    low, high = _square(*_box([start[None], *[np.array(e["position"][:2]) for e in entries],
                               *closed], 3.0))
    # One panel per segment over the whole scene, and (with switches) a close-up of the
    # last segment's map round the last switch, where the rate it needs changes fastest.
    panels = [(index, low, high) for index in range(len(segments))]
    if len(entries) > 1:
        focus = [np.array(entries[-1]["position"][:2])[None]]
        focus += [np.asarray(p)[None, :2] for _, p, _, _ in extra_points]
        panels.append((len(segments) - 1, *_square(*_box(focus, 1.5))))
    columns = 2 if len(panels) == 4 else len(panels)
    rows = math.ceil(len(panels) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5.6 * columns, 5.0 * rows), dpi=100,
                             squeeze=False)
    norm = LogNorm(vmin=1.0, vmax=1e6)
    trajectory = np.array(result.get("trajectory", []))
    image = None
    for number, (ax, (index, lo, hi)) in enumerate(zip(axes.ravel(), panels, strict=False)):
        segment = segments[index]
        xs = np.linspace(lo[0], hi[0], MAP_POINTS)
        ys = np.linspace(lo[1], hi[1], MAP_POINTS)
        grid_x, grid_y = np.meshgrid(xs, ys)
        local = core.local_dt_max_grid(loop, segment.path, np.c_[grid_x.ravel(),
                                                                 grid_y.ravel()])
        with np.errstate(divide="ignore"):
            needed = np.where(local > 0.0, 1.0 / local, 1e6).reshape(grid_x.shape)
        needed = np.clip(needed, 1.0, 1e6)
        image = ax.pcolormesh(xs, ys, needed, norm=norm, cmap="viridis", shading="auto")
        ax.contour(xs, ys, needed, levels=[rate], colors="w", linewidths=1.5)
        for other, points_on in zip(segments, traced, strict=True):
            ax.plot(points_on[:, 0], points_on[:, 1], "-" if other is segment else "--",
                    color="tab:red" if other is segment else "0.85",
                    lw=2.0 if other is segment else 1.0)
        if len(trajectory):
            ax.plot(trajectory[:, 0], trajectory[:, 1], color="k", lw=0.6, alpha=0.6,
                    label="reference loop (this start)")
        ax.plot(*start, "o", color="tab:orange", ms=8, mec="k", label="start")
        for entry in entries[1:]:
            ax.plot(*entry["position"][:2], "*", color="tab:orange" if entry["inside"]
                    else "tab:red", ms=13, mec="k",
                    label=f"switch to {display_name(entry['segment'])} ({entry['time']:g} s)")
        if index == len(segments) - 1:
            for k, (_label, point, inside, _diverged) in enumerate(extra_points):
                ax.plot(*np.asarray(point)[:2], "x", color="w" if inside else "tab:red",
                        ms=9, mew=2.0, label=None if k else
                        "last switch from other starts (red: outside)")
            ringed = [np.asarray(p)[:2] for _, p, _, diverged in extra_points if diverged]
            if ringed:
                ax.plot(*np.array(ringed).T, "o", mfc="none", mec="k", ms=15, mew=1.5,
                        label="… after which the reference loop diverged")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        zoom = " (close-up)" if number >= len(segments) else ""
        ax.set_title(f"{display_name(segment.name)}'s law{zoom}; white: {rate:.4g} Hz boundary")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        if number == len(panels) - 1:  # below the last panel: it covers no point
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize=7)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    fig.colorbar(image, ax=list(axes.ravel()[:len(panels)]), shrink=0.8,
                 label="control rate needed [Hz] (1 / largest stable dt; at rest there)")
    fig.suptitle(f"{result['scenario']}: where the sampled loop is stable at "
                 f"dt = {result['dt']:g} s")
    fig.savefig(path)
    plt.close(fig)
    return path


def _square(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    side = float(max(high - low))
    centre = (low + high) / 2.0
    return centre - side / 2.0, centre + side / 2.0


# ---------------------------------------------------------------- docs/stability.md material


def alternative_entries(setup: RunSetup, count: int = 8, outside: float = 0.5
                        ) -> list[tuple[str, np.ndarray, bool, bool]]:
    """For docs/stability.md's map: the robot's position at the last switch from ``count`` other
    starts (at rest, ``outside`` m outside the first path's circle, evenly round it; the
    first path must be a circle), each with whether the configured dt is stable there
    (``core.stability.segment_entries``) and whether the reference loop then diverged.
    Returns (label, position, inside, diverged)."""
    import dataclasses

    from trajstab_ros.core import stability as core
    from trajstab_ros.core.plant import make_state

    loop = setup.loop
    first = loop.trajectory.segments[0].path.phi
    centre, radius = np.asarray(first.center, dtype=float), float(first.radius)
    initial = loop.plant.initial_state
    result = []
    for angle in np.linspace(0.0, 2.0 * math.pi, count, endpoint=False):
        position = np.zeros(3)
        position[:2] = centre + (radius + outside) * np.array([math.cos(angle),
                                                                math.sin(angle)])
        state = make_state(position, np.zeros(3), initial.quaternion, np.zeros(3))
        moved = dataclasses.replace(loop, plant=dataclasses.replace(loop.plant,
                                                                    initial_state=state))
        last = core.segment_entries(moved).entries[-1]
        result.append((f"{math.degrees(angle):.0f}°", np.array(last.position), last.inside,
                       last.diverged_at is not None))
    return result


def readme_table(names: Sequence[str] = ("q1", "q1_fast", "q2", "q3")) -> str:
    """docs/stability.md's table of the presets' on-path analysis at their configured dt."""
    from trajstab_ros.app.overrides import build_setup

    header = ["preset", "loop", "stable at the preset's rate", "spectral radius",
              "largest stable dt (rate needed)", "slowest / fastest pole [1/s]",
              "settle (1 %)", "steady offset, speed"]
    rows = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name in names:
        result = analysis_dict(build_setup(name), full=False)
        loops = list(result["segments"]) + ([result["attitude"]] if result["attitude"]
                                            else [])
        for item in loops:
            steady = item.get("steady")
            if steady is None:
                offset = (f"{item['neutral_poles']} neutral poles" if item["neutral_poles"]
                          else "—")
            elif item.get("planar"):
                offset = f"φ* = {steady['phi1']:.4g}, ‖v‖ = {steady['speed']:.4g} m/s"
            else:
                offset = f"on the path, ‖v‖ = {steady['speed']:.4g} m/s"
            slow, fast = item["slowest_pole"], item["fastest_pole"]
            rows.append("| " + " | ".join([
                f"`{name}`", item["name"].replace("phi", "φ"),
                f"{'yes' if item['stable'] else 'no'} ({result['rate']:.4g} Hz)",
                f"{item['spectral_radius']:.4f}",
                f"{_dt(math.inf if item['dt_max'] is None else item['dt_max'])} "
                f"({_rate(_needed(item['dt_max']))})",
                f"{_pole(None if slow is None else complex(*slow))} / "
                f"{_pole(None if fast is None else complex(*fast))}",
                "—" if item["settle_time"] is None else f"{item['settle_time']:.3g} s",
                offset]) + " |")
    return "\n".join(rows)


def _main(argv: Sequence[str] | None = None) -> int:
    """``python -m trajstab_ros.app.analyze --table``: docs/stability.md's table;
    ``--figure PATH``: docs/stability.md's Q1 map (with the switch points of other starts)."""
    import argparse

    from trajstab_ros.app.overrides import build_setup

    parser = argparse.ArgumentParser(prog="python -m trajstab_ros.app.analyze")
    parser.add_argument("--table", action="store_true")
    parser.add_argument("--figure", metavar="PATH")
    parser.add_argument("--scenario", default="q1")
    args = parser.parse_args(argv)
    if args.table:
        print(readme_table())
    if args.figure:
        setup = build_setup(args.scenario)
        result = analysis_dict(setup)
        stability_map(setup, result, Path(args.figure), alternative_entries(setup))
        print(args.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
