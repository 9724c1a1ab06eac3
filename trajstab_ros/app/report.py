"""What a bag says about a run, for ``trajstab run``, ``report`` and ``plot``: the bag read
with one-line errors, the JSON of the metrics, divergence against the plant's envelope."""
from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trajstab_ros.app.errors import EXIT_USAGE, CliError

if TYPE_CHECKING:
    from trajstab_ros.app.analysis import Report, Series
    from trajstab_ros.app.runbag import RunBag
    from trajstab_ros.core.validation import Envelope


def read_bag(path: Path) -> RunBag:
    """``runbag.read_run_bag`` with the bag errors turned into one-line CLI errors."""
    from trajstab_ros.app.runbag import RunBagError, read_run_bag
    from trajstab_ros.bag import BagError, BagNotFoundError

    if not path.exists():
        raise CliError(f"{path}: no such bag (a rosbag2 directory or .mcap file)", EXIT_USAGE)
    try:
        return read_run_bag(path)
    except BagNotFoundError as error:
        raise CliError(str(error), EXIT_USAGE) from None
    except (BagError, RunBagError) as error:
        raise CliError(f"{path}: {error}" if str(path) not in str(error) else str(error)) \
            from None


def bag_title(run_bag: RunBag) -> str:
    """'q2 (ros)' for a bag of ``trajstab run``, else the bag's name."""
    info = run_bag.info or {}
    if "scenario" in info:
        return f"{info['scenario']} ({info.get('engine', '?')})"
    return run_bag.path.name


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars as Python numbers and non-finite floats as None."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def report_dict(run_bag: RunBag, report: Report) -> dict[str, Any]:
    """The JSON of ``trajstab report --json`` (also the 'metrics' of summary.json)."""
    return jsonable({
        "bag": str(run_bag.path),
        "scenario": (run_bag.info or {}).get("scenario"),
        "engine": (run_bag.info or {}).get("engine"),
        "message_counts": run_bag.message_counts,
        **report.to_dict(),
    })


def divergence(series: Series, envelope: Envelope) -> str | None:
    """The first recorded state outside the plant's envelope (``core.validation``, the
    criterion of the reference loop), as the reference loop words it; None if inside."""
    from trajstab_ros.core.validation import first_outside_envelope

    angular = (series.angular_velocity if series.angular_velocity is not None
               else np.zeros_like(series.position))
    outside = first_outside_envelope(series.position, series.velocity, angular, envelope)
    if outside is None:
        return None
    k, reason = outside
    return (f"closed loop diverged at t = {series.t[k]:.6g} s: {reason}; a faster rate "
            "(smaller dt) or a speed limit may help")
