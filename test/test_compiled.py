"""The compiled modules (mypyc, setup.py's COMPILED: the core and bag.recording) and their
Python source are one implementation: both builds compute the same numbers, bit for bit,
and write the same bag, and ``core.build`` runs the source when the compiled modules are
missing or older than an edited source."""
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


# A recording through bag.recording's per-message path (what Recorder.tap sets up): /clock
# and a chain topic with re-sends, log times from /clock, chunks by size; prints the build,
# the module's file, the duplicates dropped and the MCAP file's SHA-256.
_RECORDING = """
import hashlib, sys
from pathlib import Path
from trajstab_ros.bag import BagWriter, recording
from trajstab_ros.contract import codec, topics
from trajstab_ros.core import build

writer = BagWriter(sys.argv[1], chunk_size=4096, flush_period=None)
clock = recording.LogClock(lambda: 0)
clock.cached = True
paths = {}
for topic in (topics.CLOCK_TOPIC, topics.PLANT_POSE):
    name = topic.resolved()
    writer.add_topic(name, topic.type)
    paths[name] = recording.TopicPath(
        clock, writer.pending_chunk, enter=lambda name=name: writer.channel_id(name),
        chunk_due=writer.flush, is_clock=topic is topics.CLOCK_TOPIC,
        clock_time=codec.decode_clock,
        dedupe_prefix=codec.STAMP_END if topic is topics.PLANT_POSE else 0,
        has_stamp=codec.has_stamp)
sent = []
taps = {name: recording.PublisherTap(sent.append, path, bytes) for name, path in paths.items()}
for k in range(3000):
    stamp = k * 1_000_000
    taps["/clock"](codec.encode_clock(stamp))
    values = (0.5 * k,) * codec.doubles_of(topics.PLANT_POSE)
    pose = codec.encode(topics.PLANT_POSE, stamp, "world", values)
    for _ in range(1 + (k % 7 == 0)):  # every 7th state sent twice
        taps["/plant/pose"](pose)
writer.close()
(mcap,) = Path(sys.argv[1]).glob("*.mcap")
print(build.ACTIVE, recording.__file__, paths["/plant/pose"].duplicates, len(sent),
      hashlib.sha256(mcap.read_bytes()).hexdigest())
"""


def test_compiled_and_python_recording_paths_write_the_same_bag(tmp_path) -> None:
    """bag.recording compiled and as source: the same MCAP bytes, the re-sends dropped."""
    if build.compiled_problem() is not None:
        skip_or_fail(f"no usable compiled build here ({build.compiled_problem()}): "
                     "pip install -e . with a C compiler builds it")
    results = []
    for pure_python in (False, True):
        env = {key: value for key, value in os.environ.items() if key != build.PURE_PYTHON}
        if pure_python:
            env[build.PURE_PYTHON] = "1"
        bag = tmp_path / ("python" if pure_python else "compiled") / "bag"  # (one name)
        result = subprocess.run([sys.executable, "-c", _RECORDING, str(bag)], env=env,
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, result.stderr
        results.append(result.stdout.split())
    (active, module, duplicates, sent, digest), python = results
    assert active == "compiled" and not module.endswith(".py")
    assert python[0] == "python" and python[1].endswith("recording.py")
    assert duplicates == python[2] == str(len(range(0, 3000, 7)))  # every re-send, once
    assert sent == python[3] == str(3000 + 3000 + len(range(0, 3000, 7)))  # all published
    assert digest == python[4]


def _tree(tmp_path: Path) -> Path:
    """A package directory with a copy of the COMPILED sources and stand-ins for their
    extension modules."""
    directory = tmp_path / "trajstab_ros"
    suffix = build.importlib.machinery.EXTENSION_SUFFIXES[0]
    for name in build.COMPILED:
        source = build.source_file(directory, name)
        source.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(build.source_file(build.PACKAGE_DIR, name), source)
        source.with_name(source.stem + suffix).touch()
    return directory


def test_the_source_runs_without_a_build_with_a_module_missing_or_a_source_edited(
        tmp_path) -> None:
    directory = _tree(tmp_path)
    assert build.compiled_problem(directory) == "no compiled build"
    manifest = build.manifest_file(directory)
    manifest.write_text(json.dumps(build.source_hashes(directory)))
    assert build.compiled_problem(directory) is None
    for name in ("core.plant", "bag.recording"):
        source = build.source_file(directory, name)
        original = source.read_text()
        source.write_text(original + "\n# edited after the build\n")
        problem = build.compiled_problem(directory)
        assert problem is not None and problem.startswith("sources changed"), problem
        assert name in problem
        source.write_text(original)
    assert build.compiled_problem(directory) is None
    suffix = build.importlib.machinery.EXTENSION_SUFFIXES[0]
    (directory / "core" / f"vec3{suffix}").unlink()
    assert build.compiled_problem(directory) == "compiled modules missing: core.vec3"
