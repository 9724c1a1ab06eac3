"""A lockstep run of one scenario, each node in its own process, recorded to a bag.

    ros2 launch trajstab_ros sim.launch.py scenario:=q2 record:=true bag:=runs/q2_bag
    ros2 launch trajstab_ros sim.launch.py live:=8765     # watch it in Foxglove
    ros2 launch trajstab_ros sim.launch.py --show-args      # every argument, described

Starts plant, trajectory_manager, translational_controller, attitude_controller (unless the
plant expects no torque, as in the planar q1 presets), the recorder, and with ``live:=PORT``
the live view (Foxglove WebSocket server on localhost:PORT). What runs with which
parameters is decided by ``trajstab_ros.app.launch_plan``; this file turns it into actions.

The run ends by itself when the plant exits (duration reached: exit 0; diverged: exit 1):
launch then sends SIGINT to the others and the recorder finalises its bag. ``ros2 launch``
returns 0 only if every process exited 0: launch 3.4 ignores its processes' exit codes, so a
non-zero one is raised as an exception from its exit handler, which launch reports in one
line, answers with a shutdown, and turns into its own return code 1.
"""
from __future__ import annotations

import signal
from functools import partial
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    OpaqueFunction,
    RegisterEventHandler,
)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.events.process import ProcessExited
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from trajstab_ros.app.launch_plan import PRESETS, parse_bool, sim_plan

PACKAGE = "trajstab_ros"

ARGUMENTS = [
    DeclareLaunchArgument(
        "scenario", default_value="q2",
        description=f"preset ({' | '.join(PRESETS)}: share/{PACKAGE}/config/<name>.yaml) or the "
                    "path of a params file (keys /**/<node>)"),
    DeclareLaunchArgument(
        "duration", default_value="",
        description="simulated seconds to run (the plant's duration; 0 = until Ctrl-C); "
                    "empty = the scenario's"),
    DeclareLaunchArgument(
        "record", default_value="true", choices=["true", "false"],
        description="start the recorder; the plant waits until it is subscribed"),
    DeclareLaunchArgument(
        "bag", default_value="",
        description="bag directory the recorder creates (must not exist); empty = "
                    "rosbag2_YYYY_MM_DD-HH_MM_SS in the current directory, as ros2 bag record"),
    DeclareLaunchArgument(
        "namespace", default_value="",
        description="namespace of every node and topic (e.g. robot1); empty = none"),
    DeclareLaunchArgument(
        "use_sim_time", default_value="false", choices=["true", "false"],
        description="node clocks (diagnostics, the bag's log times) follow the plant's "
                    "/clock; messages carry the simulated stamps either way"),
    DeclareLaunchArgument(
        "params", default_value="",
        description="a second params file merged on top of the scenario's (keys "
                    "/**/<node>): change gains without editing the preset"),
    DeclareLaunchArgument(
        "live", default_value="",
        description="a TCP port: also start live_view, the Foxglove WebSocket server on "
                    "localhost:PORT (0 = any free port); empty = no live view"),
    DeclareLaunchArgument(
        "overrides", default_value="",
        description="parameters on top of both files, as 'node.name:=value' items "
                    "separated by spaces, e.g. "
                    "\"trajectory_manager.k_s:=20.0 translational_controller.k_q:=1.0\""),
]


def _on_exit(event: ProcessExited, context: LaunchContext, *, plant: bool):
    """The plant's exit ends the run; any non-zero exit is the launch's failure."""
    if event.returncode != 0:
        # Raised from an event handler, this is what makes `ros2 launch` return 1 (it does
        # not look at its processes' codes); launch logs this one line and shuts down.
        raise RuntimeError(f"{event.process_name} exited with code {event.returncode}"
                           + (" (the run diverged)" if plant and event.returncode == 1
                              else ""))
    if plant and not context.is_shutdown:
        return [EmitEvent(event=Shutdown(reason="the plant finished its run"))]
    return None


def _setup(context: LaunchContext) -> list:
    value = {name: LaunchConfiguration(name).perform(context)
             for name in ("scenario", "duration", "record", "bag", "namespace",
                          "use_sim_time", "params", "overrides", "live")}
    config_dir = Path(get_package_share_directory(PACKAGE)) / "config"
    # A LaunchArgumentError raised here is logged by launch as one line; exit code 1.
    plan = sim_plan(value["scenario"], config_dir, params=value["params"],
                    overrides=value["overrides"], duration=value["duration"],
                    record=parse_bool("record", value["record"]), bag=value["bag"],
                    use_sim_time=parse_bool("use_sim_time", value["use_sim_time"]),
                    live=value["live"])
    actions: list = []
    for spec in plan.nodes:
        node = Node(package=PACKAGE, executable=spec.executable, name=spec.executable,
                    namespace=value["namespace"], parameters=spec.parameters,
                    arguments=spec.arguments, output="screen")
        actions += [node, RegisterEventHandler(
            OnProcessExit(target_action=node, on_exit=partial(
                _on_exit, plant=spec.executable == "plant")))]
    return actions


def _sigint_noted(signum, frame) -> None:
    """SIGINT reaches launch through the wakeup fd of its signal manager; this only keeps
    Python from also raising KeyboardInterrupt in launch's main thread."""


def generate_launch_description() -> LaunchDescription:
    # launch 3.4 handles SIGINT through signal.set_wakeup_fd but leaves Python's default
    # handler in place, which raises KeyboardInterrupt wherever launch's event loop is. Raised
    # at an unlucky moment it lost the Shutdown (ros2/launch_ros#199): a `kill -INT` to
    # `ros2 launch` alone, mid-run, left the graph running (test_launch, about 1 run in 10).
    # A handler that does nothing keeps the wakeup fd (and so launch's own handling).
    signal.signal(signal.SIGINT, _sigint_noted)
    return LaunchDescription([*ARGUMENTS, OpaqueFunction(function=_setup)])
