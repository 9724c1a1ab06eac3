"""The common ``main()`` of every node executable.

``run_node`` parses the node's own command line (after ``remove_ros_args``) so ``--help``
works without starting rclpy, builds the node, spins it with an EventsExecutor, and exits
cleanly: 0 on Ctrl-C (SIGINT), SIGTERM or when the node says it is done, 2 with one line on
stderr when the configuration (parameters) is unusable, and the node's ``exit_code`` when it
ended the run itself (the plant: 1 when the loop diverged, with its ``failure`` as the last
line on stderr).

A node that completes ``done`` may offer ``flush(timeout)``: called before the node is
destroyed, so its last messages reach the subscribers of other processes.
"""
from __future__ import annotations

import argparse
import re
import signal
import sys
from collections.abc import Callable, Sequence

from rclpy.node import Node

EXIT_OK = 0
EXIT_CONFIG_ERROR = 2
SPIN_SLICE = 0.1  # s wall; how soon a signal is noticed
FLUSH_TIMEOUT = 1.0  # s wall; longest wait for the last messages to be acknowledged


def _config_exceptions() -> tuple[type[BaseException], ...]:
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.exceptions import (
        InvalidParameterException,
        InvalidParameterTypeException,
        InvalidParameterValueException,
        ParameterException,
        ParameterUninitializedException,
    )

    from trajstab_ros.core.config import ConfigError

    return (ConfigError, RCLError, ParameterException, InvalidParameterException,
            InvalidParameterTypeException, InvalidParameterValueException,
            ParameterUninitializedException, ValueError, TypeError)


def run_node(executable: str, description: str, make_node: Callable[[], Node],
             args: Sequence[str] | None = None, parameters_help: str = "") -> int:
    """Run one node until shutdown (or until ``node.done`` (a Future) completes).

    ``make_node`` is called after ``rclpy.init``; it raises on a bad configuration.
    ``parameters_help`` is appended to ``--help``. Returns the process exit code.
    """
    import rclpy
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    epilog = ("ROS arguments follow --ros-args, e.g.\n  --ros-args --params-file "
              "config/q2.yaml -p duration:=5.0 -r __ns:=/robot1")
    if parameters_help:
        epilog += "\n\nparameters:\n" + parameters_help
    parser = argparse.ArgumentParser(
        prog=executable, description=description, epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    try:
        own_args = remove_ros_args(argv)[1:]
    except _config_exceptions() as error:  # e.g. an unreadable or malformed --params-file
        print(f"{executable}: error: {_one_line(error)}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    parser.parse_args(own_args)  # --help exits 0 here, before rclpy starts

    node = None
    try:
        try:
            # rclpy's signal handlers turn SIGINT/SIGTERM into a context shutdown, then call
            # the previous Python handler. Python's default SIGINT handler would raise
            # KeyboardInterrupt inside rclpy's C++ spin, which pybind turns into a
            # RuntimeError and a traceback; the shutdown alone ends the spin.
            signal.signal(signal.SIGINT, lambda signum, frame: None)
            rclpy.init(args=argv)
            node = make_node()
        except _config_exceptions() as error:
            print(f"{executable}: error: {_one_line(error)}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
        code = _spin(node)
        failure = getattr(node, "failure", None)
        if failure:
            print(f"{executable}: error: {failure}", file=sys.stderr)
        return code
    except KeyboardInterrupt:  # Ctrl-C while the node was being built
        return EXIT_OK
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    text = re.sub(r"(, at /\S+:\d+)+", "", text)  # rcl's source locations
    return text or type(error).__name__


def _spin(node: Node) -> int:
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    done = getattr(node, "done", None) or Future()
    try:
        # In slices: EventsExecutor.spin() does not return when a signal shuts the context
        # down; between slices the shutdown (and a Python KeyboardInterrupt) is seen.
        while node.context.ok() and not done.done():
            executor.spin_until_future_complete(done, timeout_sec=SPIN_SLICE)
        flush = getattr(node, "flush", None)
        if done.done() and node.context.ok() and flush is not None:
            flush(FLUSH_TIMEOUT)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
    return int(getattr(node, "exit_code", EXIT_OK))
