"""Runs reproducible from their bags (``trajstab run --from``) and compared
(``trajstab compare``).

The run record is read back independently of the package's reader where it matters: the
metadata.yaml with PyYAML, the MCAP Metadata record with the ``mcap`` library, the source
revision with ``git`` itself. Reproduction is checked on the numbers (summary metrics
exactly equal, every chain message byte for byte); the comparison of a q2 run against
K_s = 20 on what the law implies: the speed error decays as e^(−K_s t) from ṡ_des = 5 m/s,
so over T = 1 s its mean is (5/K_s)(1 − e^(−K_s T)), and the attitude loop, which does
not see K_s, is unchanged to the bit.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import next_domain_id

from trajstab_ros.app import cli
from trajstab_ros.bag import BagReader, BagWriter
from trajstab_ros.contract import qos, topics
from trajstab_ros.contract.run_record import RUN_INFO_KEY
from trajstab_ros.core import scenarios, schema

ROOT = Path(__file__).resolve().parents[1]
TRAJSTAB = Path(sys.executable).with_name("trajstab")
DURATION = "1"  # simulated s: the speed error (K_s = 20: 1/K_s = 50 ms) is long gone
CHAIN = [topic.resolved() for topic in topics.STEP_TOPICS]


def trajstab(*argv: str) -> int:
    """``trajstab ARGV`` in this process, on a ROS domain of its own."""
    saved = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = str(next_domain_id())
    try:
        return cli.main(list(argv))
    finally:
        if saved is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = saved


def summary(directory: Path) -> dict:
    return json.loads((directory / "summary.json").read_text())


def yaml_record(bag: Path) -> dict:
    """The run record from metadata.yaml, read with PyYAML."""
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return json.loads(info["custom_data"][RUN_INFO_KEY])


def mcap_record(bag: Path) -> dict[str, str]:
    """The MCAP Metadata record of the run, read with the mcap library."""
    from mcap.reader import make_reader

    (file,) = bag.glob("*.mcap")
    with open(file, "rb") as stream:
        records = {m.name: dict(m.metadata) for m in make_reader(stream).iter_metadata()}
    return records[RUN_INFO_KEY]


def chain_messages(bag: Path) -> dict[str, list[bytes]]:
    """The CDR bytes of every chain message, per topic, in log-time order."""
    found: dict[str, list[bytes]] = {name: [] for name in CHAIN}
    for message in BagReader(bag).messages(CHAIN):
        found[message.topic].append(message.data)
    return found


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True,
                          text=True).stdout.strip()


@pytest.fixture(scope="module")
def q2_runs(tmp_path_factory) -> dict[str, Path]:
    """q2 for 1 s with each engine, recorded."""
    out = {}
    for engine in ("ros", "reference"):
        directory = tmp_path_factory.mktemp(f"q2_{engine}")
        assert trajstab("run", "q2", "--duration", DURATION, "--engine", engine, "--out",
                        str(directory)) == 0
        out[engine] = directory
    return out


@pytest.mark.parametrize("engine", ["ros", "reference"])
def test_the_bag_carries_the_complete_run_record(q2_runs, engine) -> None:
    bag = q2_runs[engine] / "bag"
    record = yaml_record(bag)
    flat = mcap_record(bag)
    assert json.loads(flat["record"]) == record  # the same record in both places
    assert (flat["scenario"], flat["engine"], flat["dt"]) == ("q2", engine, "0.001")
    assert record["engine"] == engine and record["dt"] == 0.001
    assert record["graph"] == ("in_process" if engine == "ros" else "none")
    assert record["package"]["version"] == __import__("trajstab_ros").__version__
    assert record["source"]["commit"] == git("rev-parse", "HEAD")
    assert record["source"]["dirty"] == bool(git("status", "--porcelain", "--", "trajstab_ros"))
    assert record["missing"] == []
    # Every parameter every node declares, with the preset's values where it sets them.
    preset = scenarios.get_scenario("q2").parameters
    assert set(record["parameters"]) == set(schema.NODE_NAMES)
    for node, values in record["parameters"].items():
        resolved = schema.validate_node(node, preset[node])
        declared = {name for name in values if not schema.is_ros_builtin(name)}
        assert declared == set(resolved), node
        for name, value in preset[node].items():
            if (node, name) not in (("plant", "duration"), ("plant", "wait_for_subscribers")):
                expected = list(value) if isinstance(value, (list, tuple)) else value
                assert values[name] == expected, (node, name)
    assert record["parameters"]["plant"]["duration"] == 1.0
    if engine == "ros":  # the nodes' own parameters, rclpy's built-ins included
        assert record["parameters"]["plant"]["use_sim_time"] is False


@pytest.mark.parametrize("engine", ["ros", "reference"])
def test_run_from_the_bag_reproduces_the_run_exactly(q2_runs, engine, tmp_path) -> None:
    original = q2_runs[engine]
    again = tmp_path / "again"
    assert trajstab("run", "--from", str(original / "bag"), "--out", str(again)) == 0
    first, second = summary(original), summary(again)
    assert second["engine"] == engine  # the recorded engine
    assert second["metrics"] == first["metrics"]  # exactly: every float of the report
    assert second["parameters"] == first["parameters"]
    assert chain_messages(again / "bag") == chain_messages(original / "bag")
    record = yaml_record(again / "bag")
    assert record["reproduced_from"] == str(original / "bag")
    # A bare .mcap file keeps the record in its MCAP metadata: the same run again.
    (mcap_file,) = (original / "bag").glob("*.mcap")
    from_file = tmp_path / "from_file"
    assert trajstab("run", "--from", str(mcap_file), "--out", str(from_file)) == 0
    assert summary(from_file)["metrics"] == first["metrics"]


def test_run_from_the_bag_with_the_other_engine_gives_the_same_numbers(q2_runs,
                                                                       tmp_path) -> None:
    """The other engine: the same report, the same messages to 1e-9."""
    again = tmp_path / "again"
    assert trajstab("run", "--from", str(q2_runs["ros"] / "bag"), "--engine", "reference",
                    "--out", str(again)) == 0
    assert summary(again)["engine"] == "reference"

    def numbers(directory: Path) -> dict:  # what differs by engine: its name, /diagnostics
        return {key: value for key, value in summary(directory)["metrics"].items()
                if key not in ("engine", "message_counts")}

    assert numbers(again) == numbers(q2_runs["ros"])
    # The messages' values to the package's 1e-9 (the graph and the discrete loop compute
    # the same functions; their bytes may differ in the last bit of a few values).
    from trajstab_ros.contract import codec

    ours, theirs = chain_messages(again / "bag"), chain_messages(q2_runs["ros"] / "bag")
    for topic in topics.STEP_TOPICS:
        (ta, va), (tb, vb) = (codec.decode_many(topic, found[topic.resolved()])
                              for found in (ours, theirs))
        np.testing.assert_array_equal(ta, tb, topic.name)
        np.testing.assert_allclose(va, vb, rtol=0, atol=1e-9, err_msg=topic.name)


def test_compare_shows_the_larger_speed_gain_and_overlays_the_runs(q2_runs, tmp_path,
                                                                   capsys) -> None:
    a = q2_runs["reference"]
    b = tmp_path / "q2_ks20"
    assert trajstab("run", "--from", str(a / "bag"), "-p", "trajectory_manager.k_s:=20",
                    "--out", str(b)) == 0
    assert summary(b)["parameters"]["trajectory_manager"]["k_s"] == 20.0
    capsys.readouterr()
    figures = tmp_path / "figures"
    assert trajstab("compare", str(a / "bag"), str(b / "bag"), "--out", str(figures),
                    "--json") == 0
    result = json.loads(capsys.readouterr().out)
    assert result["parameters"] == [{"name": "trajectory_manager.k_s", "a": 50.0, "b": 20.0}]
    speed_error = {(row["metric"]): (row["a"], row["b"]) for row in result["metrics"]}
    mean_a, mean_b = speed_error["speed_error_mean"]
    # e(t) = 5 e^(−K_s t): its mean over 1 s (the run never settles on d in 1 s, so the
    # mean is over the whole segment), to the 1 kHz sampling (≈ 0.1 %).
    for mean, gain in ((mean_a, 50.0), (mean_b, 20.0)):
        assert mean == pytest.approx(5.0 / gain * (1 - math.exp(-gain)), rel=5e-3), gain
    assert mean_b > 2.0 * mean_a  # the larger gain converges faster
    differences = {row["topic"]: row for row in result["topics"]}
    assert differences["trajectory/error"]["max_abs"] > 0.5  # the speed error itself
    assert differences["trajectory/error"]["common"] == 1001
    assert differences["control/torque"]["max_abs"] == 0.0  # K_s does not reach attitude
    assert sorted(Path(f).name for f in result["figures"]) == \
        ["attitude.png", "error.png", "speed.png", "trajectory.png"]
    # The text form has the same parameter line.
    assert trajstab("compare", str(a / "bag"), str(b / "bag"), "--out", str(figures)) == 0
    text = capsys.readouterr().out
    assert "trajectory_manager.k_s" in text and "mean ṡ_des-ṡ" in text


def test_figures_of_several_runs_draw_each_run(q2_runs, tmp_path, monkeypatch) -> None:
    """make_figures with two runs: every time plot has each run's line of each quantity
    (its data the run's own), labelled with the run."""
    from trajstab_ros.app import plot
    from trajstab_ros.app.report import read_bag

    drawn = {}

    def keep(fig, path: Path) -> Path:
        drawn[path.name] = [[(line.get_label(), np.asarray(line.get_ydata()))
                             for line in ax.get_lines()] for ax in fig.axes]
        plot.plt.close(fig)
        return path

    monkeypatch.setattr(plot, "_save", keep)
    a, b = read_bag(q2_runs["reference"] / "bag"), read_bag(q2_runs["ros"] / "bag")
    b_series = b.series.__class__(**{**b.series.__dict__, "error": b.series.error * 2})
    b = b.__class__(**{**b.__dict__, "series": b_series})
    plot.make_figures([("A", a), ("B", b)], tmp_path, "A vs B")
    speed_error = dict(drawn["speed.png"][1])
    np.testing.assert_array_equal(speed_error["ṡ_des − ṡ (A)"], a.series.error[:, 2])
    np.testing.assert_array_equal(speed_error["ṡ_des − ṡ (B)"], b.series.error[:, 2])
    errors = dict(drawn["error.png"][0])
    assert {"e1 = φ1 (A)", "e2 = φ2 (A)", "e1 = φ1 (B)", "e2 = φ2 (B)"} <= set(errors)
    assert {"attitude error (A)", "attitude error (B)"} <= {
        label for label, _ in drawn["attitude.png"][0]}


# ---------------------------------------------------------------- bags it cannot run again

def _foreign_bag(tmp_path: Path, custom_data: dict[str, str] | None = None) -> Path:
    """A bag with our topics but written by someone else (no or an older record)."""
    from trajstab_ros.contract import codec

    bag = tmp_path / "foreign"
    with BagWriter(bag, custom_data=custom_data) as writer:
        for topic in (topics.PLANT_POSE, topics.PLANT_TWIST, topics.PATH_ERROR):
            writer.add_topic(topic.resolved(), topic.type, [qos.offered(topic)])
            writer.write(topic.resolved(), codec.encode_many(
                topic, np.array([0]), np.zeros((1, 7 if topic is topics.PLANT_POSE else 6
                                                if topic is topics.PLANT_TWIST else 3)),
                "world")[0], 0)
    return bag


def _older_bag(tmp_path: Path) -> Path:
    """As trajstab run wrote them before run records: scenario, engine, given parameters."""
    preset = scenarios.get_scenario("q2").parameters
    info = {"scenario": "q2", "engine": "ros",
            "parameters": json.loads(json.dumps({n: dict(v) for n, v in preset.items()}))}
    return _foreign_bag(tmp_path, {RUN_INFO_KEY: json.dumps(info)})


def _record_without_a_node(tmp_path: Path) -> Path:
    """A record from a recorder that never got the attitude controller's parameters."""
    from trajstab_ros.contract.run_record import new_record, to_custom_data

    parameters = {n: schema.validate_node(n, v)
                  for n, v in scenarios.get_scenario("q2").parameters.items()
                  if n != schema.ATTITUDE_CONTROLLER}
    record = new_record(scenario="q2", engine="ros", graph="processes", parameters=parameters,
                        missing=[schema.ATTITUDE_CONTROLLER])
    return _foreign_bag(tmp_path, to_custom_data(record))


BAD = [
    (["run", "--from", _foreign_bag], 1, ["no run record", RUN_INFO_KEY]),
    (["run", "--from", _older_bag], 1, ["older trajstab_ros"]),
    (["run", "--from", _record_without_a_node], 1, ["attitude_controller"]),
    (["run", "--from", lambda p: p / "nothing"], 2, ["no such bag"]),
    (["run", "q2", "--from", _foreign_bag], 2, ["either SCENARIO or --from"]),
    (["run"], 2, ["either SCENARIO or --from"]),
    (["compare", _foreign_bag, lambda p: p / "nothing"], 2, ["no such bag"]),
]


@pytest.mark.parametrize(("arguments", "code", "words"), BAD,
                         ids=[" ".join(a if isinstance(a, str) else a.__name__.strip("_")
                                       for a in case[0]) for case in BAD])
def test_a_bag_that_cannot_be_run_again_gives_one_line(arguments, code, words, tmp_path,
                                                       subprocess_env) -> None:
    from conftest import assert_one_line_failure

    assert_one_line_failure(arguments, code, words, tmp_path, subprocess_env)


def test_overrides_over_a_record_are_validated_and_the_source_is_kept(q2_runs, tmp_path,
                                                                      subprocess_env) -> None:
    bag = q2_runs["reference"] / "bag"
    bad = subprocess.run([str(TRAJSTAB), "run", "--from", str(bag), "-p",
                          "trajectory_manager.k_s:=-1", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, env=subprocess_env, timeout=120)
    assert bad.returncode == 2 and "k_s" in bad.stderr, bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    # --out onto the source run would replace the bag being run again: refused.
    same = subprocess.run([str(TRAJSTAB), "run", "--from", str(bag), "--out",
                           str(q2_runs["reference"])], capture_output=True, text=True,
                          env=subprocess_env, timeout=120)
    assert same.returncode == 2 and "would replace" in same.stderr, same.stderr
    assert (bag / "metadata.yaml").is_file()


def test_the_parameter_collector_asks_again_when_an_answer_is_lost(spinner) -> None:
    """A node whose parameter services are up but whose first answer never comes (here:
    a node nobody spins, gone with the request, and a spinning one of the same name in its
    place; on a loaded machine, rmw_fastrtps dropping a response to a client it has not yet
    discovered): the collector asks again and gets the values."""
    from rclpy.node import Node

    from trajstab_ros.nodes import run_info

    owner = spinner.add(Node("collector_owner", context=spinner.context))
    collector = run_info.ParameterCollector(owner, [schema.PLANT])
    silent = Node(schema.PLANT, context=spinner.context)  # not spun: it never answers
    silent.declare_parameter("dt", 0.002)

    def polled(predicate):
        collector.poll()
        return predicate()

    # The collector's clients (on its owner) see the silent node's services: the next poll
    # sends its first request, to the silent node.
    clients = [client for client in owner.clients
               if client.srv_name.startswith(f"/{schema.PLANT}/")]
    assert len(clients) == 2
    assert spinner.spin_until(lambda: all(client.service_is_ready() for client in clients),
                              timeout=30)
    collector.poll()
    sent_at = time.monotonic()
    silent.destroy_node()
    answering = spinner.add(Node(schema.PLANT, context=spinner.context))
    answering.declare_parameter("dt", 0.004)
    assert spinner.spin_until(lambda: polled(lambda: schema.PLANT in collector.parameters),
                              timeout=30 + run_info.RESEND_AFTER)
    # Answered by a request sent again: not before RESEND_AFTER had passed.
    assert time.monotonic() - sent_at >= run_info.RESEND_AFTER
    assert collector.parameters[schema.PLANT]["dt"] == 0.004  # the answering node's
    collector.destroy()


def test_a_recorder_collects_the_parameters_and_notes_a_change_during_the_run(
        spinner, tmp_path, subprocess_env) -> None:
    """A recorder that makes its own record (as the ``recorder`` executable does), beside
    a graph it did not build: it has every node's parameters from their services, and a
    parameter set while the run goes on is noted (the record keeps the values at the
    start); ``run --from`` says so."""
    from rclpy.parameter import Parameter

    from trajstab_ros.nodes.graph import build_graph, run_lockstep
    from trajstab_ros.nodes.recorder import Recorder

    bag = tmp_path / "bag"
    recorder = spinner.add(Recorder(bag, context=spinner.context, run_record=True))
    parameters = {node: dict(values) for node, values in scenarios.get_scenario("q2")
                  .with_parameters({"plant": {"duration": 3.0}}).parameters.items()}
    graph = build_graph(spinner.context, parameters)
    for node in graph.nodes:
        spinner.add(node)
    collector = recorder.parameter_collector
    assert spinner.spin_until(lambda: set(collector.parameters) == set(schema.NODE_NAMES),
                              timeout=60.0)
    # Asked as the nodes appear (the recorder polls the graph every 0.2 s), not at the end.
    assert graph.plant.step_count < 3000
    assert graph.trajectory_manager.set_parameters([Parameter("speed", value=4.0)])[0].successful
    assert spinner.spin_until(lambda: collector.changes, timeout=30.0)
    run = run_lockstep(graph, spinner.executor, timeout=120.0)
    assert run.failure is None
    recorder.close()

    record = yaml_record(bag)
    assert json.loads(mcap_record(bag)["record"]) == record
    assert (record["graph"], record["missing"]) == ("processes", [])
    for node in schema.NODE_NAMES:
        ours = {name: value for name, value in record["parameters"][node].items()
                if not schema.is_ros_builtin(name)}
        # The node's own values: the same as it reports itself now, but for the change.
        node_now = next(n for n in graph.nodes if n.get_name() == node)
        now = {name: p.value for name, p in node_now.get_parameters_by_prefix("").items()
               if not schema.is_ros_builtin(name)}
        now = {k: list(v) if not isinstance(v, (str, bool, int, float)) else v
               for k, v in now.items()}
        if node == schema.TRAJECTORY_MANAGER:
            assert (ours.pop("speed"), now.pop("speed")) == (5.0, 4.0)
        assert ours == now, node
    (change,) = record["parameter_changes"]
    assert (change["node"], change["name"], change["value"]) == \
        ("trajectory_manager", "speed", 4.0)

    again = subprocess.run([str(TRAJSTAB), "run", "--from", str(bag), "--engine", "reference",
                            "--duration", "0.1", "--out", str(tmp_path / "again")],
                           capture_output=True, text=True, env=subprocess_env, timeout=120)
    assert again.returncode == 0, again.stderr
    assert "1 parameter change(s) while the recorded run went on" in again.stderr
    assert summary(tmp_path / "again")["parameters"]["trajectory_manager"]["speed"] == 5.0
