"""The run record of a recorder in its own process: ``ros2 launch trajstab_ros sim.launch.py
record:=true`` (each node a process, from a colcon build), and that record run again.

The recorder fetches the nodes' parameters from their parameter services; the launch
overrides K_s, so a record made from the preset (not from the nodes) would show. The colcon
build is a copy of the package without .git: the record names no commit, and the hash of
the package's sources equals this checkout's. Run again by the discrete loop, the record
gives the launched run's messages byte for byte. Skipped without the ROS 2 tools
(conftest.ros2_executable), failed instead under CI.
"""
from __future__ import annotations

import json
import subprocess

from test_provenance import (
    TRAJSTAB,
    chain_messages,
    mcap_record,
    summary,
    trajstab,
    yaml_record,
)

from trajstab_ros.contract.run_record import source_revision
from trajstab_ros.core import schema

RUN_TIMEOUT = 120.0  # s wall; a safety net, a 1 s q2 launch takes about 10 s here


def test_a_launched_recorder_records_the_nodes_parameters_and_the_run_repeats(
        ros2, tmp_path) -> None:
    bag = ros2.directory / "bag"
    process = ros2.start("launch", "trajstab_ros", "sim.launch.py", "scenario:=q2",
                         "duration:=1", "record:=true", f"bag:={bag}",
                         "overrides:=trajectory_manager.k_s:=20.0", name="launch")
    assert process.wait(timeout=RUN_TIMEOUT) == 0, process.output
    assert "run record: no parameters" not in process.output, process.output

    record = yaml_record(bag)
    assert json.loads(mcap_record(bag)["record"]) == record
    assert (record["engine"], record["graph"], record["dt"]) == ("ros", "processes", 0.001)
    assert record["missing"] == [] and record["parameter_changes"] == []
    parameters = record["parameters"]
    assert set(parameters) == set(schema.NODE_NAMES)
    for node, values in parameters.items():  # every parameter the node declares, valid
        declared = {name: value for name, value in values.items()
                    if not schema.is_ros_builtin(name)}
        assert set(declared) == set(schema.validate_node(node, declared)), node
        assert values["use_sim_time"] is False, node  # rclpy's own, as the node has it
    assert parameters["trajectory_manager"]["k_s"] == 20.0  # the launch's override
    assert parameters["trajectory_manager"]["curve.surface1.radius"] == 20.0  # the preset's
    assert parameters["plant"]["duration"] == 1.0
    assert parameters["plant"]["wait_for_subscribers"] == 3  # raised by the launch plan
    assert record["source"]["commit"] is None and record["source"]["dirty"] is None
    assert record["source"]["tree_sha256"] == source_revision()["tree_sha256"]

    # Run again from the bag alone with the discrete loop (which computes what the nodes
    # compute, in their order): the same report and every chain message byte for byte.
    # (The launch announces no attitude/setpoint, so neither bag has attitude metrics.)
    again = tmp_path / "again"
    assert trajstab("run", "--from", str(bag), "--engine", "reference", "--out",
                    str(again)) == 0
    assert summary(again)["parameters"]["trajectory_manager"]["k_s"] == 20.0
    report = subprocess.run([str(TRAJSTAB), "report", str(bag), "--json"],
                            capture_output=True, text=True, timeout=120, check=True)
    launched = json.loads(report.stdout)
    rerun = summary(again)["metrics"]
    for key in ("duration", "samples", "settle_on", "tolerances"):
        assert rerun[key] == launched[key], key
    for ours, theirs in zip(rerun["segments"], launched["segments"], strict=True):
        assert {k: v for k, v in ours.items() if not k.startswith("attitude")} == \
            {k: v for k, v in theirs.items() if not k.startswith("attitude")}
    assert chain_messages(again / "bag") == chain_messages(bag)
