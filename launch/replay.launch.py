"""Replay: a run's recorded states into fresh controllers with other gains, recording what
they answer (the README's "What would the commands have been with other gains?").

    ros2 launch trajstab_ros replay.launch.py bag:=runs/q2/bag out:=replay_q2 \
        overrides:="trajectory_manager.k_s:=20.0"
    ros2 launch trajstab_ros replay.launch.py --show-args      # every argument, described

Starts trajectory_manager, translational_controller, attitude_controller (unless the
scenario is planar), a recorder of their answers and a player of the bag's plant/pose and
plant/twist; no plant. What runs with which parameters is decided by
``trajstab_ros.app.launch_plan.replay_plan``. The launch ends by itself once the recorder
holds every answer up to the bag's last state (exit 0); any process exiting non-zero ends
it with exit 1, as in sim.launch.py.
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

from trajstab_ros.app.launch_plan import PRESETS, replay_plan

PACKAGE = "trajstab_ros"

ARGUMENTS = [
    DeclareLaunchArgument(
        "bag", description="the recorded run to replay (a bag directory or .mcap file with "
                           "plant/pose and plant/twist)"),
    DeclareLaunchArgument(
        "out", default_value="",
        description="bag directory the recorder creates for the answers (must not exist); "
                    "empty = rosbag2_YYYY_MM_DD-HH_MM_SS in the current directory"),
    DeclareLaunchArgument(
        "scenario", default_value="q2",
        description=f"the gains: a preset ({' | '.join(PRESETS)}) or the path of a params "
                    "file (keys /**/<node>); use the recorded run's to compare"),
    DeclareLaunchArgument(
        "params", default_value="",
        description="a second params file merged on top of the scenario's (keys /**/<node>)"),
    DeclareLaunchArgument(
        "overrides", default_value="",
        description="parameters on top of both files, as 'node.name:=value' items "
                    "separated by spaces, e.g. \"trajectory_manager.k_s:=20.0\""),
    DeclareLaunchArgument(
        "rate", default_value="1.0",
        description="playback speed factor (any rate loses nothing: the chain keeps every "
                    "message)"),
]


def _on_exit(event: ProcessExited, context: LaunchContext, *, recorder: bool):
    """The recorder's exit ends the replay; any non-zero exit is the launch's failure."""
    if event.returncode != 0:
        raise RuntimeError(f"{event.process_name} exited with code {event.returncode}")
    if recorder and not context.is_shutdown:
        return [EmitEvent(event=Shutdown(reason="the recorder holds every answer"))]
    return None


def _setup(context: LaunchContext) -> list:
    value = {name: LaunchConfiguration(name).perform(context)
             for name in ("bag", "out", "scenario", "params", "overrides", "rate")}
    config_dir = Path(get_package_share_directory(PACKAGE)) / "config"
    plan = replay_plan(value["bag"], value["scenario"], config_dir, params=value["params"],
                       overrides=value["overrides"], out=value["out"], rate=value["rate"])
    actions: list = []
    for spec in plan.nodes:
        node = Node(package=PACKAGE, executable=spec.executable, name=spec.executable,
                    parameters=spec.parameters, arguments=spec.arguments, output="screen")
        actions += [node, RegisterEventHandler(
            OnProcessExit(target_action=node, on_exit=partial(
                _on_exit, recorder=spec.executable == "recorder")))]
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
