"""The compiled core (mypyc, setup.py's COMPILED) and its Python source are one implementation:
both builds compute the same numbers, bit for bit, and ``core.build`` runs the source when
the compiled modules are missing or older than an edited source."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from conftest import skip_or_fail

from trajstab_ros.core import build

PRESETS = ("q1", "q1_fast", "q2", "q3")
SECONDS = 3.0

# Runs in a fresh interpreter (the build is chosen at the first import of trajstab_ros.core):
# run_discrete on each preset, every field of each Run saved.
_RUNS = """
import sys
from dataclasses import fields

import numpy as np

from trajstab_ros.core import build, reference, scenarios
from trajstab_ros.core.config import loop_config_from_parameters

out, seconds = sys.argv[1], float(sys.argv[2])
arrays = {}
for name in sys.argv[3:]:
    parameters = {node: dict(values)
                  for node, values in scenarios.get_scenario(name).parameters.items()}
    run = reference.run_discrete(loop_config_from_parameters(parameters), seconds)
    for field in fields(run):
        arrays[f"{name}.{field.name}"] = getattr(run, field.name)
np.savez(out, active=build.ACTIVE, module=reference.__file__, **arrays)
"""


def _runs(tmp_path: Path, pure_python: bool) -> dict[str, np.ndarray]:
    env = {key: value for key, value in os.environ.items() if key != build.PURE_PYTHON}
    if pure_python:
        env[build.PURE_PYTHON] = "1"
    out = tmp_path / f"{'python' if pure_python else 'compiled'}.npz"
    result = subprocess.run([sys.executable, "-c", _RUNS, str(out), str(SECONDS), *PRESETS],
                            env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    with np.load(out) as data:
        return {key: data[key] for key in data.files}


def test_compiled_and_python_builds_agree_bit_for_bit(tmp_path) -> None:
    if build.compiled_problem() is not None:
        skip_or_fail(f"no usable compiled build here ({build.compiled_problem()}): "
                     "pip install -e . with a C compiler builds it")
    compiled, python = _runs(tmp_path, False), _runs(tmp_path, True)
    assert str(compiled.pop("active")) == "compiled"
    assert str(python.pop("active")) == "python"
    assert not str(compiled.pop("module")).endswith(".py")
    assert str(python.pop("module")).endswith("reference.py")
    assert compiled.keys() == python.keys()
    for key, values in python.items():
        assert values.dtype == compiled[key].dtype, key
        # bit for bit: the float64 values' bytes (NaN attitude errors of q1 included)
        assert values.tobytes() == compiled[key].tobytes(), key
    # the runs moved (not two empty or constant records)
    assert len(python["q2.t"]) == int(round(SECONDS / 0.001)) + 1
    assert np.ptp(python["q2.position"], axis=0).max() > 1.0


def _tree(tmp_path: Path) -> Path:
    """A copy of the COMPILED sources, with stand-ins for their extension modules."""
    directory = tmp_path / "core"
    directory.mkdir()
    here = Path(build.__file__).parent
    for name in build.COMPILED:
        shutil.copy(here / f"{name}.py", directory)
        (directory / f"{name}{build.importlib.machinery.EXTENSION_SUFFIXES[0]}").touch()
    return directory


def test_the_source_runs_without_a_build_with_a_module_missing_or_a_source_edited(
        tmp_path) -> None:
    directory = _tree(tmp_path)
    assert build.compiled_problem(directory) == "no compiled build"
    manifest = directory / build.MANIFEST
    manifest.write_text(json.dumps(build.source_hashes(directory)))
    assert build.compiled_problem(directory) is None
    plant = directory / "plant.py"
    plant.write_text(plant.read_text() + "\n# edited after the build\n")
    problem = build.compiled_problem(directory)
    assert problem is not None and problem.startswith("sources changed") and "plant" in problem
    manifest.write_text(json.dumps(build.source_hashes(directory)))
    next(directory.glob(f"vec3{build.importlib.machinery.EXTENSION_SUFFIXES[0]}")).unlink()
    assert build.compiled_problem(directory) == "compiled modules missing: vec3"
