"""``trajstab analyze`` and the pre-flight check of ``trajstab run`` (in-process CLI)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from trajstab_ros.app import cli
from trajstab_ros.app.errors import EXIT_OK, EXIT_USAGE


def _phi3(result: dict) -> dict:
    return next(s for s in result["segments"] if s["segment"] == "phi3")


@pytest.fixture(scope="module")
def q1_result() -> dict:
    """`trajstab analyze q1 --json` (once: it runs the reference loop to the 80 s switch)."""
    import contextlib
    import io

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli.main(["analyze", "q1", "--json"]) == EXIT_OK
    return json.loads(printed.getvalue())


def test_analyze_q1_names_the_500_hz_instability_of_phi3_and_its_1_khz_stability(q1_result):
    from trajstab_ros.app.analyze import format_report

    text = format_report(q1_result)  # what `trajstab analyze q1` prints
    line = next(li for li in text.splitlines() if li.strip().startswith("phi3: needs"))
    assert "at 1000 Hz stable" in line and "at 500 Hz UNSTABLE" in line
    assert "No warnings" in text
    phi3 = _phi3(q1_result)
    assert phi3["stable"] and 500.0 < phi3["rate_needed"] < 1000.0
    assert phi3["spectral_radius_at_double_dt"] > 1.0
    assert q1_result["warnings"] == []
    assert [e["segment"] for e in q1_result["entries"]] == ["phi1", "phi2", "phi3"]
    assert all(e["inside"] for e in q1_result["entries"])
    last = q1_result["entries"][-1]
    assert last["time"] == 80.0 and last["diverged_at"] is None
    # the reference loop joins φ3 at path speed (1.414 m/s on φ2), no spike
    assert last["peak_speed"] < 1.5


def test_analyze_at_500_hz_warns_about_phi3_only(capsys):
    from trajstab_ros.app.analyze import format_report

    assert cli.main(["analyze", "q1", "-p", "plant.dt:=0.002", "--json"]) == EXIT_OK
    result = json.loads(capsys.readouterr().out)
    assert result["dt"] == 0.002
    unstable = [s["segment"] for s in result["segments"] if not s["stable"]]
    assert unstable == ["phi3"]
    assert any(w.startswith("segment phi3: predicted unstable") for w in result["warnings"])
    last = result["entries"][-1]
    assert last["segment"] == "phi3" and not last["inside"]
    assert last["diverged_at"] is not None and 80.0 < last["diverged_at"] < 83.0
    assert "WARNING: segment phi3: predicted unstable at dt = 0.002 s" in format_report(result)


def test_analyze_out_writes_the_json_and_the_map(tmp_path, capsys):
    out = tmp_path / "analysis"
    assert cli.main(["analyze", "q3", "--out", str(out), "--json"]) == EXIT_OK
    printed = json.loads(capsys.readouterr().out)
    assert json.loads((out / "stability.json").read_text()) == printed
    assert (out / "stability_map.png").stat().st_size > 10_000
    assert printed["attitude"]["neutral_poles"] == 3
    assert "approach" in printed


def test_analyze_rejects_an_unknown_scenario_with_one_line(capsys):
    assert cli.main(["analyze", "nosuch"]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "unknown scenario" in err


def _run(argv: list[str], tmp_path: Path) -> int:
    return cli.main(["run", *argv, "--engine", "reference", "--duration", "0.2",
                     "--out", str(tmp_path / "run")])


def test_run_warns_before_it_starts_when_the_rate_is_too_low(tmp_path, capsys):
    assert _run(["q1", "-p", "plant.dt:=0.002"], tmp_path) == EXIT_OK
    err = capsys.readouterr().err.splitlines()
    warnings = [i for i, line in enumerate(err) if ": warning: " in line]
    started = next(i for i, line in enumerate(err) if "engine reference" in line)
    assert len(warnings) == 1 and warnings[0] < started
    assert "phi3" in err[warnings[0]] and "Hz" in err[warnings[0]]


def test_run_strict_refuses_a_predicted_instability(tmp_path, capsys):
    assert _run(["q1", "-p", "plant.dt:=0.002", "--strict"], tmp_path) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "--strict" in err.splitlines()[-1]
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("scenario", ["q1", "q2"])
def test_run_at_the_presets_rate_gives_no_warning(tmp_path, capsys, scenario):
    assert _run([scenario, "--strict"], tmp_path) == EXIT_OK
    assert ": warning: " not in capsys.readouterr().err


def test_the_stability_page_shows_the_presets_analysis_table_and_the_q1_map():
    from trajstab_ros.app.analyze import readme_table

    page = (Path(__file__).resolve().parents[1] / "docs" / "stability.md").read_text()
    assert readme_table() in page, ("docs/stability.md's analysis table is stale: paste "
                                    "`python -m trajstab_ros.app.analyze --table`")
    assert page.startswith("# Stability analysis (`trajstab analyze`)")
    assert "](figures/q1_stability_map.png)" in page
