"""The run record a trajstab bag carries: everything needed to run it again (ROS-free).

A record is a JSON object::

    format       RECORD_FORMAT (an int; readers refuse a newer one)
    scenario     the run's name (preset, parameter file stem, or the bag's name)
    engine       "ros" or "reference" (``trajstab run --engine``)
    graph        how the engine ran: "in_process" (trajstab run, engine ros), "processes"
                 (a recorder in its own process, e.g. ros2 launch), "none" (reference)
    dt           the plant's step (s); ``parameters`` has it too
    parameters   {node: {parameter: value}}: the complete resolved parameter set of every
                 node (defaults filled in; for graphs, as the nodes report them)
    missing      nodes whose parameters the recorder could not obtain (normally [])
    package      {"name", "version"}
    source       {"commit", "dirty", "tree_sha256"}: the git revision of the source the
                 package was imported from (commit None outside a git checkout) and a hash
                 of its .py files, which exists in any installation
    runtime      {"python", "numpy", "scipy"} versions (bit-identity depends on them)
    created      UTC time the record was made (ISO 8601)
    overrides    the ``-p`` texts given (informational; ``parameters`` already has them)
    reproduced_from   the bag a ``trajstab run --from`` started from (else absent)

It is stored twice, so any reader finds it: in rosbag2's ``custom_data`` of metadata.yaml
under ``RUN_INFO_KEY`` (the JSON), and as an MCAP Metadata record named ``RUN_INFO_KEY``
(key ``record``: the same JSON, plus a few flat keys for people, e.g. in Foxglove's
metadata view), which a bare .mcap file keeps without its metadata.yaml.

JSON numbers keep every double exactly (``repr`` round trip); ``inf`` is written as
``Infinity`` (Python's json reads it back).
"""
from __future__ import annotations

import functools
import hashlib
import json
import platform
import subprocess
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from trajstab_ros import __version__

#: rosbag2 custom_data key and MCAP Metadata record name of the run record.
RUN_INFO_KEY = "trajstab.run"
#: The record's format; bump it when a field changes meaning.
RECORD_FORMAT = 1
#: The MCAP Metadata record's key holding the whole JSON.
RECORD_FIELD = "record"
_PACKAGE_DIR = Path(__file__).resolve().parents[1]


class RunRecordError(ValueError):
    """A run record that cannot be read (malformed JSON, a newer format)."""


# ---------------------------------------------------------------- where the code came from

@functools.lru_cache(maxsize=1)
def source_revision() -> dict[str, Any]:
    """{"commit": sha or None, "dirty": bool or None, "tree_sha256": hex} of the package
    source this process runs (cached: the source does not change under a running process).

    ``commit`` and ``dirty`` come from git when the package directory is inside a git
    checkout (dirty: a file of the package directory differs from the commit, or is new
    and not hidden by .gitignore); both are None
    elsewhere (a wheel, a colcon install without --symlink-install). ``tree_sha256``
    hashes the package's .py files (relative path and content, sorted), so two installs
    of the same source agree even without git."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE_DIR.rglob("*.py")):
        digest.update(path.relative_to(_PACKAGE_DIR).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    commit = dirty = None
    try:
        def git(*args: str) -> str:
            return subprocess.run(["git", "-C", str(_PACKAGE_DIR), *args], check=True,
                                  capture_output=True, text=True, timeout=10).stdout.strip()

        commit = git("rev-parse", "HEAD") or None
        if commit is not None:
            dirty = bool(git("status", "--porcelain", "--", "."))
    except (OSError, subprocess.SubprocessError):
        commit = dirty = None  # no git, or not a checkout
    return {"commit": commit, "dirty": dirty, "tree_sha256": digest.hexdigest()}


def runtime_versions() -> dict[str, str]:
    """Versions of what the numbers depend on: Python, numpy, scipy."""
    import numpy
    import scipy

    return {"python": platform.python_version(), "numpy": numpy.__version__,
            "scipy": scipy.__version__}


# ---------------------------------------------------------------- making and storing

def json_value(value: Any) -> Any:
    """A parameter value as JSON: sequences (tuples, array.array, numpy) as lists, numpy
    scalars as Python numbers; other values unchanged."""
    if isinstance(value, Mapping):
        return {str(k): json_value(v) for k, v in value.items()}
    if isinstance(value, (str, bytes)):
        return value
    if hasattr(value, "tolist"):  # numpy arrays and scalars, array.array
        return json_value(value.tolist())
    if isinstance(value, Sequence):
        return [json_value(v) for v in value]
    return value


def new_record(*, scenario: str, engine: str, graph: str,
               parameters: Mapping[str, Mapping[str, Any]],
               missing: Sequence[str] = (), overrides: Sequence[str] = (),
               reproduced_from: str | None = None) -> dict[str, Any]:
    """A run record (see the module docstring) of a run with these resolved parameters."""
    plant = parameters.get("plant", {})
    record: dict[str, Any] = {
        "format": RECORD_FORMAT,
        "scenario": scenario,
        "engine": engine,
        "graph": graph,
        "dt": plant.get("dt"),
        "parameters": json_value({node: dict(values) for node, values in parameters.items()}),
        "missing": list(missing),
        "package": {"name": "trajstab_ros", "version": __version__},
        "source": source_revision(),
        "runtime": runtime_versions(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "overrides": list(overrides),
    }
    if reproduced_from is not None:
        record["reproduced_from"] = reproduced_from
    return record


def dumps(record: Mapping[str, Any]) -> str:
    return json.dumps(record, sort_keys=True)


def to_custom_data(record: Mapping[str, Any]) -> dict[str, str]:
    """The rosbag2 ``custom_data`` entry of the record."""
    return {RUN_INFO_KEY: dumps(record)}


def to_mcap_metadata(record: Mapping[str, Any]) -> dict[str, str]:
    """The MCAP Metadata record's string map: the JSON under ``record`` and flat keys."""
    source = record.get("source") or {}
    flat = {
        "scenario": record.get("scenario"),
        "engine": record.get("engine"),
        "graph": record.get("graph"),
        "dt": record.get("dt"),
        "version": (record.get("package") or {}).get("version"),
        "commit": source.get("commit"),
        "dirty": source.get("dirty"),
    }
    return {RECORD_FIELD: dumps(record),
            **{key: "" if value is None else str(value) for key, value in flat.items()}}


def loads(text: str, where: str) -> dict[str, Any]:
    """A record from its JSON; RunRecordError naming ``where`` if it is not one we read."""
    try:
        record = json.loads(text)
    except (json.JSONDecodeError, TypeError) as error:
        raise RunRecordError(f"{where}: the run record is not valid JSON ({error})") from None
    if not isinstance(record, dict):
        raise RunRecordError(f"{where}: the run record is not a JSON object")
    version = record.get("format")
    if isinstance(version, int) and version > RECORD_FORMAT:
        raise RunRecordError(f"{where}: run record format {version} is newer than this "
                             f"trajstab_ros ({RECORD_FORMAT}); update the package")
    return record


def from_custom_data(custom_data: Mapping[str, str]) -> dict[str, Any] | None:
    """The record in a bag's ``custom_data``, or None if it has none."""
    if RUN_INFO_KEY not in custom_data:
        return None
    return loads(custom_data[RUN_INFO_KEY], f"custom_data {RUN_INFO_KEY}")


def from_mcap_metadata(records: Mapping[str, Mapping[str, str]]) -> dict[str, Any] | None:
    """The record among a file's MCAP Metadata records ({name: map}), or None."""
    entry = records.get(RUN_INFO_KEY)
    if entry is None or RECORD_FIELD not in entry:
        return None
    return loads(entry[RECORD_FIELD], f"MCAP metadata {RUN_INFO_KEY}")
