"""Which build of the per-step modules runs: compiled with mypyc, or their Python source.

setup.py compiles ``COMPILED`` (the per-step core and a recording's per-message path,
``bag.recording``) with mypyc from this same source when it can (one implementation; the
compiled step is ~1.9x faster, docs/performance.md) and, after a successful build, writes
``MANIFEST`` beside the core: the SHA-256 of each source it compiled. At the first import
of ``trajstab_ros`` (whose ``__init__`` imports ``trajstab_ros.core``), ``select`` decides
for all of them at once (compiled modules call each other directly in C, so a mix would
still run the old code):

- ``TRAJSTAB_PURE_PYTHON=1`` in the environment: the source (the tests compare both);
- no manifest (a pure-Python install: no mypyc or no compiler at build time), a compiled
  module missing, or a source whose hash is not the manifest's (an editable install edited
  since its build; ``make venv`` rebuilds): the source, silently (the same numbers, slower;
  a warning on stderr would change what the command-line tools print);
- otherwise the compiled modules.

``ACTIVE`` says which ("compiled" or "python") and ``REASON`` why. Stdlib only: setup.py
reads ``COMPILED`` from this file before anything is installed.
"""
from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from pathlib import Path

#: The modules that setup.py compiles, named relative to the package ``trajstab_ros``.
COMPILED = ("core.vec3", "core.plant", "core.attitude", "core.paths", "core.guidance",
            "core.validation", "core.schedule", "core.controllers", "core.reference",
            "bag.recording")
#: The build's record of what it compiled: {module: sha256 of its source}, in the core.
MANIFEST = "compiled_sources.json"
#: The environment variable that selects the source at import (any non-empty value).
PURE_PYTHON = "TRAJSTAB_PURE_PYTHON"

ACTIVE = "python"
REASON = "not selected yet"

#: The package directory (``trajstab_ros/``), where COMPILED's names are rooted.
PACKAGE_DIR = Path(__file__).resolve().parent.parent


def source_file(directory: Path, name: str) -> Path:
    """The source of COMPILED module ``name`` in the package directory ``directory``."""
    return directory.joinpath(*name.split(".")).with_suffix(".py")


def source_hashes(directory: Path = PACKAGE_DIR) -> dict[str, str]:
    """{module: SHA-256 of its source in the package directory ``directory``} for
    COMPILED."""
    return {name: hashlib.sha256(source_file(directory, name).read_bytes()).hexdigest()
            for name in COMPILED}


def manifest_file(directory: Path = PACKAGE_DIR) -> Path:
    return directory / "core" / MANIFEST


def _compiled_file(directory: Path, name: str) -> Path | None:
    source = source_file(directory, name)
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        candidate = source.with_name(source.stem + suffix)
        if candidate.exists():
            return candidate
    return None


def compiled_problem(directory: Path = PACKAGE_DIR) -> str | None:
    """None if the compiled modules in the package directory ``directory`` are complete
    and built from the sources there; else why they cannot be used."""
    manifest = manifest_file(directory)
    if not manifest.exists():
        return "no compiled build"
    missing = [name for name in COMPILED if _compiled_file(directory, name) is None]
    if missing:
        return f"compiled modules missing: {', '.join(missing)}"
    recorded = json.loads(manifest.read_text())
    changed = [name for name, digest in source_hashes(directory).items()
               if recorded.get(name) != digest]
    if changed:
        return (f"sources changed since the compiled build: {', '.join(changed)} (rebuild: "
                "make venv, or pip install -e .)")
    return None


class _SourceFinder(importlib.abc.MetaPathFinder):
    """Finds COMPILED as their .py files, ahead of the extension modules beside them."""

    def __init__(self, directory: Path) -> None:
        self.modules = {f"{directory.name}.{name}": source_file(directory, name)
                        for name in COMPILED}

    def find_spec(self, fullname, path=None, target=None):
        source = self.modules.get(fullname)
        return None if source is None else importlib.util.spec_from_file_location(
            fullname, source)


def select() -> None:
    """Choose the build (see the module's docstring); call before importing COMPILED."""
    global ACTIVE, REASON
    if any(finder.__class__ is _SourceFinder for finder in sys.meta_path):
        return
    problem = "TRAJSTAB_PURE_PYTHON is set" if os.environ.get(PURE_PYTHON) else (
        compiled_problem())
    if problem is None:
        ACTIVE, REASON = "compiled", "compiled modules match their sources"
        return
    sys.meta_path.insert(0, _SourceFinder(PACKAGE_DIR))
    ACTIVE, REASON = "python", problem
