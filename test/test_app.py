"""The application's small parts (no ROS): surface drawings for every surface shape, ROS
domains, the progress line in a log, text tables."""
from __future__ import annotations

import io

import numpy as np
import pytest
from rich.console import Console

from trajstab_ros.app import plot, processes
from trajstab_ros.app.console import text_table
from trajstab_ros.app.progress import RunProgress
from trajstab_ros.core.paths import SURFACE_SHAPES


def test_every_surface_shape_has_a_label_and_every_closed_form_one_a_mesh() -> None:
    assert set(plot.SURFACE_LABELS) == set(SURFACE_SHAPES)
    assert set(plot.SURFACE_MESHES) == set(SURFACE_SHAPES) - {"expression"}


@pytest.mark.parametrize(("spec", "label"), [
    ({"shape": "cylinder", "center": [0.0, 0.0], "radius": 20.0}, "x² + y² = 400"),
    ({"shape": "cylinder", "center": [1.0, -2.0], "radius": 3.0}, "(x - 1)² + (y + 2)² = 9"),
    ({"shape": "sphere", "center": [0.0, 0.0, 5.0], "radius": 2.0}, "x² + y² + (z - 5)² = 4"),
    ({"shape": "plane", "normal": [0.0, 1.0, 1.0], "offset": -10.0}, "y + z = 10"),
    ({"shape": "plane", "normal": [-2.0, 0.0, 1.0], "offset": 3.0}, "-2x + z = -3"),
    ({"shape": "expression", "expression": "x**2 - z"}, "x**2 - z = 0"),
])
def test_surface_labels(spec, label) -> None:
    assert plot.surface_label(spec) == label


def test_surface_meshes_lie_on_their_surfaces() -> None:
    extent = np.array([[-30.0, -30.0, -30.0], [30.0, 30.0, 30.0]])
    cylinder = plot.surface_mesh("c", {"shape": "cylinder", "center": [1, 2], "radius": 5},
                                 extent)
    np.testing.assert_allclose((cylinder.x - 1) ** 2 + (cylinder.y - 2) ** 2, 25.0)
    plane = plot.surface_mesh("p", {"shape": "plane", "normal": [0, 1, 1], "offset": -10},
                              extent)
    np.testing.assert_allclose(plane.y + plane.z, 10.0)
    assert plot.surface_mesh("v", {"shape": "plane", "normal": [1, 0, 0], "offset": 0},
                             extent) is None  # parallel to z
    assert plot.surface_mesh("e", {"shape": "expression", "expression": "x"}, extent) is None


def test_domains_come_from_the_environment_or_the_range(monkeypatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert processes.pick_domain(processes.DomainRange(60, 40)) == 42
    for bad in ("forty", "233", "-1"):
        monkeypatch.setenv("ROS_DOMAIN_ID", bad)
        with pytest.raises(processes.DomainError, match="ROS_DOMAIN_ID"):
            processes.pick_domain(processes.DomainRange(60, 40))
    monkeypatch.delenv("ROS_DOMAIN_ID")
    domains = processes.DomainRange.parse("101:5")
    taken = [processes.pick_domain(domains) for _ in range(5)]
    assert sorted(taken) == [101, 102, 103, 104, 105]  # each once, then it wraps
    with pytest.raises(processes.DomainError):
        processes.DomainRange.parse("101")


def test_progress_in_a_log_is_a_line_per_period_starting_with_a_bracket() -> None:
    console = Console(file=io.StringIO(), force_terminal=False, width=100)
    progress = RunProgress(2.0, console=console, log_period=3600.0)
    progress.update(0.0, None, force=True)
    progress.update(0.5, 1.0)  # within the period: not shown
    progress.update(2.0, 0.25, force=True)
    progress.update(2.0, 0.25, force=True)  # the same line again: not shown
    progress.done()
    lines = console.file.getvalue().splitlines()
    assert len(lines) == 2 and all(line.startswith("[") for line in lines), lines
    assert "t =    2.00 / 2 s" in lines[1] and "path error 0.25" in lines[1]
    assert "path error —" in lines[0]
    assert progress.sim_time == 2.0


def test_text_table_aligns_columns_and_takes_cells_literally() -> None:
    text = text_table(["segment", "mean |v| [m/s]"], [("phi1", "0.283"), ("phi22", "[x]")])
    header, rule, first, second = text.splitlines()
    assert header == "segment  mean |v| [m/s]"
    assert set(rule) == {"─"} and len(rule) == len(header)
    assert first == "phi1     0.283" and second == "phi22    [x]"
