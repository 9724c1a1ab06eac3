"""The output directory of ``trajstab run``: ``DIR/bag`` (the rosbag2 bag), the figures
``DIR/*.png`` and ``DIR/summary.json`` (scenario, parameters, metrics, wall time)."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from trajstab_ros.app.errors import CliError
from trajstab_ros.app.report import jsonable

BAG_DIR = "bag"
SUMMARY_FILE = "summary.json"


def prepare_output(out: Path) -> Path:
    """Create ``out`` and make room for ``out/bag`` (returned); a bag from an earlier
    ``trajstab run`` there is replaced, anything else in the way is an error."""
    from trajstab_ros.app.runbag import RUN_INFO_KEY

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CliError(f"cannot create output directory {out}: {error.strerror}") from None
    if not out.is_dir():
        raise CliError(f"output {out} is not a directory")
    probe = out / f".trajstab-write-test-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise CliError(f"output directory {out} is not writable: {error.strerror}") from None
    bag = out / BAG_DIR
    if bag.exists() or bag.is_symlink():
        metadata = bag / "metadata.yaml"
        ours = False
        try:
            ours = RUN_INFO_KEY in metadata.read_text()
        except OSError:
            pass
        if not ours:
            raise CliError(f"{bag} exists and is not a bag of an earlier 'trajstab run'; "
                           "choose another --out")
        try:
            shutil.rmtree(bag)
        except OSError as error:
            raise CliError(f"cannot replace the earlier bag {bag}: {error.strerror}") from None
    return bag


def write_summary(out: Path, summary: dict[str, Any]) -> Path:
    """``out/summary.json`` (non-finite numbers as null); CliError if it cannot be written."""
    path = out / SUMMARY_FILE
    try:
        path.write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    except OSError as error:
        raise CliError(f"cannot write {path}: {error.strerror}") from None
    return path
