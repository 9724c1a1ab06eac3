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

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from trajstab_ros.app.launch_actions import PACKAGE, launch_description, node_actions
from trajstab_ros.app.launch_plan import PRESETS, parse_bool, sim_plan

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
    return node_actions(plan, last="plant", reason="the plant finished its run",
                        namespace=value["namespace"], code_1="the run diverged")


def generate_launch_description() -> LaunchDescription:
    return launch_description(ARGUMENTS, _setup)
