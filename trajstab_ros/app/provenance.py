"""Runs reproducible from their bags: the run record ``trajstab run`` writes, and
``trajstab run --from BAG`` that runs a bag's record again.

The record's format is ``contract.run_record`` (the recorder node writes the same one for a
graph in other processes). Here: the resolved parameters of a run set-up (the reference
engine's; the ros engine reads its live nodes instead), reading a bag's record with one-line
errors, and the set-up a record (plus ``-p`` overrides) describes.
"""
from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from trajstab_ros.app.errors import EXIT_RUNTIME, EXIT_USAGE, CliError
from trajstab_ros.app.overrides import Parameters, RunSetup, setup_from_parameters
from trajstab_ros.contract import run_record
from trajstab_ros.contract.run_record import RUN_INFO_KEY, RunRecordError

#: Parameters that describe how the recorded graph was wired, not the run: the engine that
#: runs the record again sets its own (``wait_for_subscribers``), and rclpy's built-ins.
_WIRING = frozenset({"wait_for_subscribers"})


def resolved_parameters(parameters: Mapping[str, Mapping[str, Any]]) -> Parameters:
    """Every node's complete parameter set (``core.schema.validate_node``: the given
    values, validated, and the defaults of the rest), as the nodes would declare them."""
    from trajstab_ros.core import schema

    return {node: schema.validate_node(node, values) for node, values in parameters.items()}


def record_for(setup: RunSetup, engine: str, graph: str,
               parameters: Mapping[str, Mapping[str, Any]] | None = None,
               overrides: Sequence[str] = (),
               reproduced_from: str | None = None) -> dict[str, Any]:
    """The run record of ``setup`` run by ``engine``; ``parameters`` the nodes' own when
    known (engine ros), else the set-up's resolved ones."""
    return run_record.new_record(
        scenario=setup.name, engine=engine, graph=graph,
        parameters=parameters if parameters is not None else resolved_parameters(
            setup.parameters),
        overrides=overrides, reproduced_from=reproduced_from)


def read_record(path: Path) -> dict[str, Any]:
    """The run record of the bag at ``path`` (directory or .mcap): metadata.yaml's
    custom_data first, else the MCAP Metadata record. CliError (one line): exit 2 for a
    missing path, 1 for a bag that cannot be read or carries no (usable) record."""
    from trajstab_ros.bag import BagError, BagNotFoundError, BagReader

    if not path.exists():
        raise CliError(f"--from {path}: no such bag (a rosbag2 directory or .mcap file)",
                       EXIT_USAGE)
    try:
        reader = BagReader(path)
        record = None
        if reader.metadata is not None:
            record = run_record.from_custom_data(reader.metadata.custom_data)
        if record is None:
            record = run_record.from_mcap_metadata(reader.metadata_records())
    except BagNotFoundError as error:
        raise CliError(f"--from {path}: {error}", EXIT_USAGE) from None
    except (BagError, RunRecordError) as error:
        raise CliError(f"--from {path}: {error}", EXIT_RUNTIME) from None
    if record is None:
        raise CliError(f"--from {path}: the bag carries no run record ('{RUN_INFO_KEY}' in "
                       "custom_data or MCAP metadata): it was not recorded by trajstab run "
                       "or the trajstab_ros recorder, so it cannot be run again",
                       EXIT_RUNTIME)
    if "format" not in record or not isinstance(record.get("parameters"), dict):
        raise CliError(f"--from {path}: the bag's run record is from an older trajstab_ros "
                       "(no resolved parameters, no source revision); run its scenario "
                       "with trajstab run instead", EXIT_RUNTIME)
    return record


def record_parameters(record: Mapping[str, Any], where: str) -> Parameters:
    """The record's parameters as a run set-up takes them: rclpy's built-ins and the
    graph's wiring left out; CliError (exit 1) if a node the loop needs is missing."""
    from trajstab_ros.core import schema

    recorded = record["parameters"]
    missing = list(record.get("missing") or [])
    needed = [schema.PLANT, schema.TRAJECTORY_MANAGER, schema.TRANSLATIONAL_CONTROLLER]
    plant = recorded.get(schema.PLANT) or {}
    if plant.get("expect_torque", True):
        needed.append(schema.ATTITUDE_CONTROLLER)
    missing += [node for node in needed if node not in recorded and node not in missing]
    if missing:
        raise CliError(f"--from {where}: the run record lacks the parameters of "
                       f"{', '.join(missing)} (its recorder could not fetch them), so the "
                       "run cannot be repeated", EXIT_RUNTIME)
    return {node: {name: value for name, value in values.items()
                   if not schema.is_ros_builtin(name) and name not in _WIRING}
            for node, values in recorded.items() if node in schema.NODE_NAMES}


def setup_from_record(record: Mapping[str, Any], where: str, params_file: str | None = None,
                      overrides: Sequence[str] = (), duration: float | None = None,
                      rate: float | None = None) -> RunSetup:
    """The run set-up the record describes, with ``--params``, ``-p``, ``--duration`` and
    ``--rate`` applied over it and validated as for a scenario (usage errors). Warns on
    stderr when the recorded run had parameters changed while it ran."""
    parameters = record_parameters(record, where)
    changes = record.get("parameter_changes") or []
    if changes:
        first = changes[0]
        print(f"trajstab run: warning: {len(changes)} parameter change(s) while the recorded "
              f"run went on (first {first.get('node')}.{first.get('name')}); running it "
              "again with the values at its start", file=sys.stderr)
    name = str(record.get("scenario") or Path(where).stem)
    return setup_from_parameters(name, parameters, params_file, overrides, duration, rate)
