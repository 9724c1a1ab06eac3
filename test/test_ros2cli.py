"""The `ros2` command line on the colcon-built package: `ros2 run`, `ros2 param` /
`ros2 topic` (echo, hz, pub) on a live graph, and `ros2 interface show` of the contract's
message types.

The live graph is one `ros2 launch ... sim.launch.py` for the module, in the namespace
robot1, endless, in real-time mode at 100 Hz (light on a shared machine, and a rate that
`ros2 topic hz` can check). Every `ros2` call uses --no-daemon: the ROS 2 daemon would
outlive the test. Skipped without the ROS 2 tools (conftest.ros2_executable), failed
instead under CI.
"""
from __future__ import annotations

import math
import re
import signal
from collections.abc import Iterator

import numpy as np
import pytest
from conftest import Ros2, Ros2Process, Spinner, next_domain_id, skip_or_fail

RATE_HZ = 100.0
TIMEOUT = "10"  # s the ros2 param verbs wait for the node to show up in the graph
NS = "/robot1"


@pytest.fixture(scope="module")
def live(ros2_executable, colcon_workspace, tmp_path_factory
         ) -> Iterator[tuple[Ros2, Ros2Process]]:
    """`ros2` on the live graph's domain, and the `ros2 launch` that runs the graph."""
    tool = Ros2(ros2_executable, colcon_workspace[1], next_domain_id(),
                tmp_path_factory.mktemp("live"))
    try:
        graph = tool.start(
            "launch", "trajstab_ros", "sim.launch.py", "namespace:=robot1", "record:=false",
            "duration:=0", f"overrides:=plant.mode:=realtime plant.rate:={RATE_HZ}",
            name="graph")
        graph.wait_for(lambda: "segment 'curve' from t =" in graph.output, 60.0,
                       "the trajectory manager's first answer")
        yield tool, graph
        graph.interrupt()
        graph.wait(timeout=30.0)
    finally:
        tool.close()


def param(tool: Ros2, verb: str, node: str, *args: str) -> str:
    """`ros2 param VERB /robot1/NODE ARGS...`; its output (a refusal is on stderr, exit code
    0 either way), less Fast DDS's shared-memory port notices."""
    done = tool.run("param", verb, "--no-daemon", "--timeout", TIMEOUT, f"{NS}/{node}", *args)
    assert done.returncode == 0, done.stdout + done.stderr
    return "".join(line for line in (done.stdout + done.stderr).splitlines(keepends=True)
                   if "RTPS_TRANSPORT_SHM" not in line)


def require_rosidl_runtime_py() -> None:
    """`ros2 topic` and `ros2 interface` import rosidl_runtime_py (among the ROS 2 tools
    that `make ros-tools` installs): a skip without it, a failure under CI."""
    import importlib.util

    if importlib.util.find_spec("rosidl_runtime_py") is None:
        skip_or_fail("`ros2 topic` needs rosidl_runtime_py; install the ROS 2 tools with "
                     "make ros-tools, or source a ROS 2 Jazzy install")


def test_ros2_run_plant_help(ros2) -> None:
    done = ros2.run("run", "trajstab_ros", "plant", "--help")
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.startswith("usage: plant"), done.stdout
    assert "wait_for_subscribers (integer, default 1)" in done.stdout
    assert "Traceback" not in done.stderr


def test_param_set_then_get_a_gain(live) -> None:
    tool, graph = live
    assert "Set parameter successful" in param(tool, "set", "trajectory_manager", "k2_e2",
                                               "20.0")
    assert param(tool, "get", "trajectory_manager", "k2_e2").strip() == \
        "Double value is: 20.0"
    graph.wait_for(lambda: "parameters changed: k2_e2=20.0" in graph.output, 10.0,
                   "the node's log of the change")


def test_param_describe_shows_description_and_range(live) -> None:
    tool, _ = live
    described = param(tool, "describe", "translational_controller", "k_q")
    assert "Type: double" in described
    assert "Description: velocity-error gain k_q in F = m(a_ff - k_q (v - v_d))" in described
    assert "Min value: 0.0" in described and "Max value: inf" in described, described


def test_param_set_refuses_an_invalid_value_with_the_reason(live) -> None:
    tool, _ = live
    refused = param(tool, "set", "translational_controller", "mass", "0.0")
    assert "Setting parameter failed: translational_controller: parameter 'mass': must be > 0"\
        in refused, refused
    assert param(tool, "get", "translational_controller", "mass").strip() == \
        "Double value is: 2.3"


def test_topic_echo_once(live) -> None:
    require_rosidl_runtime_py()
    tool, _ = live
    # The type given: a fresh --no-daemon process that has not yet discovered the publisher
    # would otherwise fail at once ("Could not determine the type").
    done = tool.run("topic", "echo", "--no-daemon", "--once", "--timeout", "30",
                    f"{NS}/plant/pose", "geometry_msgs/msg/PoseStamped")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "frame_id: world" in done.stdout and "orientation:" in done.stdout, done.stdout


def test_topic_hz(live) -> None:
    require_rosidl_runtime_py()
    tool, _ = live
    # A window of 2 s of messages; the third report's window holds none of the first ones.
    hz = tool.start("topic", "hz", "--window", str(int(2 * RATE_HZ)), f"{NS}/plant/twist",
                    name="hz")
    hz.wait_for(lambda: hz.output.count("average rate:") >= 4, 60.0,
                "four rate reports from ros2 topic hz")
    hz.popen.send_signal(signal.SIGINT)
    hz.wait(timeout=30.0)
    rates = [float(rate) for rate in re.findall(r"average rate: ([0-9.]+)", hz.output)]
    assert 0.9 * RATE_HZ < rates[3] < 1.1 * RATE_HZ, hz.output


def test_interface_show_knows_every_message_type_of_the_contract(live) -> None:
    require_rosidl_runtime_py()
    from trajstab_ros.contract import topics

    tool, _ = live
    for message_type in sorted({topic.type for topic in topics.TOPICS}):
        done = tool.run("interface", "show", message_type)
        assert done.returncode == 0, (message_type, done.stdout + done.stderr)
        assert done.stdout.strip() and "Traceback" not in done.stderr, message_type


def test_topic_pub_of_an_attitude_setpoint_changes_the_torque(live) -> None:
    """`ros2 topic pub --once` of a target into the running graph: every torque the test
    sees is the core's attitude law for its state (pose + twist of that stamp) and either the
    scenario's target or the published one, the old one up to a stamp, the new one from
    there on, and the switch comes after the publication started."""
    require_rosidl_runtime_py()
    import rclpy
    from rclpy.node import Node

    from trajstab_ros.contract import codec, ports, topics
    from trajstab_ros.core import attitude, scenarios
    from trajstab_ros.core.config import attitude_config_from_parameters
    from trajstab_ros.core.controllers import attitude_command

    tool, _ = live
    config = attitude_config_from_parameters(
        scenarios.get_scenario("q2").parameters["attitude_controller"])
    half = math.sqrt(0.5)
    new_target = attitude.quat_to_matrix(np.array([0.0, 0.0, half, half]))  # 90° about z
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(tool.env["ROS_DOMAIN_ID"]))
    spinner = Spinner(context)
    try:
        seen: dict[topics.Topic, dict[int, codec.Stamped]] = {
            topic: {} for topic in (topics.PLANT_POSE, topics.PLANT_TWIST, topics.TORQUE)}
        listener = spinner.add(Node("torque_listener", namespace=NS, context=context))
        for topic, by_stamp in seen.items():
            ports.subscription(listener, topic, lambda data, topic=topic, by_stamp=by_stamp:
                               by_stamp.setdefault(codec.decode_stamp(data),
                                                   codec.decode(topic, data)))

        classified: dict[int, str] = {}

        def targets() -> list[str]:
            """Per stamp with pose, twist and torque, in order: which target the torque
            is the law's for ("old", "new"; each must be exactly one)."""
            for stamp in seen[topics.TORQUE].keys() - classified.keys():
                if stamp not in seen[topics.PLANT_POSE] or stamp not in seen[topics.PLANT_TWIST]:
                    continue
                state = codec.measurement_from_stamped(seen[topics.PLANT_POSE][stamp],
                                                       seen[topics.PLANT_TWIST][stamp])
                torque = np.array(seen[topics.TORQUE][stamp].values[3:6])
                old = np.asarray(attitude_command(config, state).torque)
                new = np.asarray(attitude_command(config, state, new_target).torque)
                assert np.linalg.norm(old - new) > 1e-3, (stamp, old, new)  # distinguishable
                matches = [name for name, law in (("old", old), ("new", new))
                           if np.allclose(torque, law, rtol=0, atol=1e-9)]
                assert len(matches) == 1, (stamp, torque.tolist(), old.tolist(), new.tolist())
                classified[stamp] = matches[0]
            return [classified[stamp] for stamp in sorted(classified)]

        assert spinner.spin_until(lambda: len(targets()) >= 20, timeout=60.0)
        assert set(targets()) == {"old"}
        published_after = len(targets())
        pub = tool.start("topic", "pub", "--once", "--keep-alive", "1.0",
                         f"{NS}/{topics.ATTITUDE_SETPOINT.name}", topics.ATTITUDE_SETPOINT.type,
                         f"{{header: {{frame_id: world}}, quaternion: {{z: {half}, w: {half}}}}}",
                         name="pub")
        assert spinner.spin_until(lambda: not pub.running(), timeout=60.0), pub.output
        assert pub.wait(timeout=10.0) == 0, pub.output
        assert spinner.spin_until(lambda: targets()[-20:] == ["new"] * 20, timeout=60.0), \
            targets()[-20:]
        sequence = targets()
        switch = sequence.index("new")
        assert switch >= published_after and sequence[switch:] == ["new"] * (
            len(sequence) - switch), sequence
    finally:
        spinner.close()
        context.try_shutdown()
