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

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from trajstab_ros.app.launch_actions import PACKAGE, launch_description, node_actions
from trajstab_ros.app.launch_plan import PRESETS, replay_plan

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


def _setup(context: LaunchContext) -> list:
    value = {name: LaunchConfiguration(name).perform(context)
             for name in ("bag", "out", "scenario", "params", "overrides", "rate")}
    config_dir = Path(get_package_share_directory(PACKAGE)) / "config"
    plan = replay_plan(value["bag"], value["scenario"], config_dir, params=value["params"],
                       overrides=value["overrides"], out=value["out"], rate=value["rate"])
    return node_actions(plan, last="recorder", reason="the recorder holds every answer")


def generate_launch_description() -> LaunchDescription:
    return launch_description(ARGUMENTS, _setup)
