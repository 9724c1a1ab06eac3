"""The launch side of ``launch/*.launch.py``: a ``launch_plan.SimPlan`` turned into
launch_ros ``Node`` actions and exit handlers, and the launch description around them.

Imported by the launch files only (it imports ``launch`` and ``launch_ros``, which the
package itself does not need); every decision is made in ``launch_plan``.
"""
from __future__ import annotations

import signal
from collections.abc import Callable
from functools import partial

from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.events.process import ProcessExited
from launch_ros.actions import Node

from trajstab_ros.app.launch_plan import SimPlan

PACKAGE = "trajstab_ros"


def _on_exit(event: ProcessExited, context: LaunchContext, *, ends_launch: str | None,
             code_1: str) -> list | None:
    """Any non-zero exit is the launch's failure; the exit of the process that ends the
    run (``ends_launch`` is the reason) shuts the launch down."""
    if event.returncode != 0:
        # Raised from an event handler, this is what makes `ros2 launch` return 1 (it does
        # not look at its processes' codes); launch logs this one line and shuts down.
        raise RuntimeError(f"{event.process_name} exited with code {event.returncode}"
                           + (f" ({code_1})" if code_1 and event.returncode == 1 else ""))
    if ends_launch is not None and not context.is_shutdown:
        return [EmitEvent(event=Shutdown(reason=ends_launch))]
    return None


def node_actions(plan: SimPlan, *, last: str, reason: str, namespace: str = "",
                 code_1: str = "") -> list:
    """A Node action per process of ``plan`` with its exit handler: ``last`` is the
    executable whose clean exit ends the launch (with ``reason``); ``code_1`` explains its
    exit code 1."""
    actions: list = []
    for spec in plan.nodes:
        node = Node(package=PACKAGE, executable=spec.executable, name=spec.executable,
                    namespace=namespace, parameters=spec.parameters,
                    arguments=spec.arguments, output="screen")
        ends = spec.executable == last
        actions += [node, RegisterEventHandler(OnProcessExit(
            target_action=node, on_exit=partial(
                _on_exit, ends_launch=reason if ends else None,
                code_1=code_1 if ends else "")))]
    return actions


def _sigint_noted(signum, frame) -> None:
    """SIGINT reaches launch through the wakeup fd of its signal manager; this only keeps
    Python from also raising KeyboardInterrupt in launch's main thread."""


def launch_description(arguments: list[DeclareLaunchArgument],
                       setup: Callable[[LaunchContext], list]) -> LaunchDescription:
    """The arguments, then ``setup``'s actions once launch has the arguments' values."""
    # launch 3.4 handles SIGINT through signal.set_wakeup_fd but leaves Python's default
    # handler in place, which raises KeyboardInterrupt wherever launch's event loop is. Raised
    # at an unlucky moment it lost the Shutdown (ros2/launch_ros#199): a `kill -INT` to
    # `ros2 launch` alone, mid-run, left the graph running (test_launch, about 1 run in 10).
    # A handler that does nothing keeps the wakeup fd (and so launch's own handling).
    signal.signal(signal.SIGINT, _sigint_noted)
    return LaunchDescription([*arguments, OpaqueFunction(function=setup)])
