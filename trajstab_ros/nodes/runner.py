"""The common ``main()`` of every executable, and its signal handling.

Console scripts enter through the functions at the bottom of this module (``plant``,
``recorder``, ...): they install the SIGINT/SIGTERM handlers as their first statement, before
rclpy, numpy or the node's module are imported, so a signal at any moment after the
interpreter started the script ends the process cleanly with exit code 0 and no traceback.
Once the executable's ``main()`` has returned, further SIGINT/SIGTERM are ignored (see
``StopSignals.ignore_from_now``): a second Ctrl-C cannot turn a clean stop into -SIGINT; the
process then ends with ``os._exit`` (``nodes.teardown.exit_now``).

Why not rclpy's own handlers: they shut the Context down from a signal thread while the
executor may be inside a callback that uses it (the plant's 10 ms watchdog queries the
graph), which surfaces as ``RCLError: ... rcl node's context is invalid`` and exit 1. Here a
handler only notes the signal; a steady-clock timer on the node turns the note into the end
of the spin; the executor is shut down and the node leaves the graph (``nodes.teardown``:
its last step bounded, since Fast DDS can deadlock there), on the main thread, when
nothing else uses them. A handler never raises (a Python exception
raised inside rclpy's C++ spin surfaces as pybind's RuntimeError) and never takes a lock
(it runs on the main thread, possibly in the middle of code that holds one).

``run_node`` parses the node's own command line (after ``remove_ros_args``) so ``--help``
works without starting rclpy, builds the node, spins it with an EventsExecutor, and exits
cleanly: 0 on SIGINT, SIGTERM or when the node says it is done, 2 with one line on stderr
when the configuration (parameters) is unusable, and the node's ``exit_code`` when it ended
the run itself (the plant: 1 when the loop diverged, with its ``failure`` as the last line on
stderr).

A node that completes ``done`` may offer ``flush(timeout)``: called before the node is
destroyed, so its last messages reach the subscribers of other processes.
"""
from __future__ import annotations

# Only what the signal handlers need is imported here: a console script installs them
# before anything else is imported (argparse, re, rclpy come later, inside the functions).
import faulthandler
import signal
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import argparse

    from rclpy.node import Node

    from trajstab_ros.nodes.teardown import TeardownWatchdog

EXIT_OK = 0
EXIT_RUNTIME_ERROR = 1
EXIT_CONFIG_ERROR = 2
SPIN_SLICE = 0.1  # s wall; longest spin between two looks at the stop flag
STOP_POLL_PERIOD = 0.02  # s wall (steady clock); how soon a signal ends a busy spin
FLUSH_TIMEOUT = 1.0  # s wall; longest wait for the last messages to be acknowledged
#: s after the first SIGINT/SIGTERM after which a process that is still alive dumps every
#: thread's stack and exits 1 (``StopSignals``).
STOP_BACKSTOP = 12.0


class StopSignals:
    """SIGINT and SIGTERM, noted and nothing else: ``requested`` is the first signal's number
    (None before one arrived). The process's one instance is ``STOP``."""

    def __init__(self) -> None:
        self.requested: int | None = None
        self._installed = False

    def install(self) -> StopSignals:
        """Take SIGINT and SIGTERM over from Python's defaults (idempotent)."""
        if not self._installed:
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, self._note)
            self._installed = True
        return self

    def _note(self, signum: int, frame: object) -> None:
        # Runs on the main thread between two bytecodes of whatever runs there (possibly a
        # callback inside the C++ spin): an attribute store, no raise, no lock.
        if self.requested is None:
            self.requested = signum
            # A backstop that needs no GIL (faulthandler's own C thread): a process still
            # alive STOP_BACKSTOP s after the signal prints every thread's stack and exits
            # 1, before launch's SIGKILL (15 s) would end it without a word. Twice in CI a
            # node ignored SIGINT and SIGTERM and the tear-down watchdog never fired, so
            # the hang is somewhere a Python thread cannot run (or before the tear-down).
            # (faulthandler is imported with this module: an import inside a handler that
            # interrupted another import broke importlib's module lock, test_signals.)
            faulthandler.dump_traceback_later(STOP_BACKSTOP, exit=True)

    def ignore_from_now(self) -> None:
        """SIGINT and SIGTERM are ignored from here on: the process is only exiting.

        Python's finalization resets a signal that Python code handled to SIG_DFL, so a
        second signal during the interpreter's tear-down (a second Ctrl-C, or launch's own
        SIGINT after the terminal's) would kill a cleanly stopped process with -SIGINT; an
        ignored one stays ignored. SIGKILL still ends a process that hangs there."""
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)

    def __bool__(self) -> bool:
        return self.requested is not None


STOP = StopSignals()


def split_ros_args(args: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split command-line arguments into the tool's own and the ``--ros-args ... [--]`` ones.

    Only the ROS part goes to ``rclpy.init``: rcl would otherwise take a bare ``OLD:=NEW``
    (the player's ``--remap`` values) for a deprecated global remap rule.
    """
    own: list[str] = []
    ros: list[str] = []
    in_ros = False
    for arg in args:
        if arg == "--ros-args":
            in_ros = True
            ros.append(arg)
        elif in_ros:
            ros.append(arg)
            in_ros = arg != "--"
        else:
            own.append(arg)
    return own, ros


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


def run_node(executable: str, description: str, make_node: Callable[..., Node],
             args: Sequence[str] | None = None, parameters_help: str = "", *,
             parser: argparse.ArgumentParser | None = None,
             runtime_errors: tuple[type[BaseException], ...] = ()) -> int:
    """Run one node until a signal, or until the node is done; the process exit code.

    Nodes configured by ROS parameters (the four of the loop) give ``make_node`` (called
    after ``rclpy.init``, raising on a bad configuration: one line, exit 2) and
    ``parameters_help`` (appended to ``--help``). Tools with a command line of their own
    (recorder, player) give their ``parser``; ``make_node(args)`` then receives the parsed
    arguments, and ``runtime_errors`` it raises (a broken bag) give one line and exit 1.

    The node may offer ``done`` (a Future or a threading.Event: the run is over),
    ``exit_code`` (read at the end), ``flush(timeout)`` (called when done, so the last
    messages reach the subscribers of other processes) and ``finish()`` (called at the end
    in any case, e.g. to finalise a bag and print a summary; its int is the exit code).
    """
    STOP.install()
    import argparse

    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    if parser is None:
        epilog = ("ROS arguments follow --ros-args, e.g.\n  --ros-args --params-file "
                  "config/q2.yaml -p duration:=5.0 -r __ns:=/robot1")
        if parameters_help:
            epilog += "\n\nparameters:\n" + parameters_help
        parser = argparse.ArgumentParser(
            prog=executable, description=description, epilog=epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter)
        build = make_node
    else:
        def build() -> Node:
            return make_node(parsed)
    try:
        # A tool's own arguments may look like deprecated ROS remaps (player --remap a:=b),
        # which remove_ros_args would take away.
        if build is make_node:
            own_args, init_args = remove_ros_args(argv)[1:], argv
        else:  # only the ROS part goes to rclpy.init
            own_args, ros_args = split_ros_args(argv[1:])
            init_args = [argv[0], *ros_args]
    except _config_exceptions() as error:  # e.g. an unreadable or malformed --params-file
        print(f"{executable}: error: {_one_line(error)}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    parsed = parser.parse_args(own_args)  # --help exits 0 here, before rclpy starts
    from trajstab_ros.nodes.teardown import TeardownWatchdog, leave_graph

    watchdog = TeardownWatchdog()

    node = None
    code = EXIT_RUNTIME_ERROR  # the exit code so far (the tear-down watchdog exits with it)
    try:
        try:
            rclpy.init(args=init_args, signal_handler_options=SignalHandlerOptions.NO)
            node = build()
        except runtime_errors as error:
            print(f"{executable}: error: {_one_line(error)}", file=sys.stderr)
            return EXIT_RUNTIME_ERROR
        except _config_exceptions() as error:
            print(f"{executable}: error: {_one_line(error)}", file=sys.stderr)
            code = EXIT_CONFIG_ERROR
            return code
        # STOP: a signal came while the node was built
        code = EXIT_OK if STOP else _spin(node, watchdog)
        finish = getattr(node, "finish", None)
        if finish is not None:
            code = int(finish())
        failure = getattr(node, "failure", None)
        if failure and code != EXIT_OK:
            print(f"{executable}: error: {failure}", file=sys.stderr)
        return code
    finally:
        # The caller then ends the process with exit_now (nodes.teardown), as the console
        # scripts and ``python -m`` do.
        watchdog.arm(executable, code)
        if node is not None:
            leave_graph(node)
        watchdog.disarm()


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    import re

    text = re.sub(r"(, at /\S+:\d+)+", "", text)  # rcl's source locations
    return text or type(error).__name__


def _is_done(done: object) -> bool:
    """A Future's ``done()`` or a threading.Event's ``is_set()``."""
    return done.done() if hasattr(done, "done") else done.is_set()


def _spin(node: Node, watchdog: TeardownWatchdog) -> int:
    """Spin ``node`` until ``STOP`` or its ``done``; its exit code (0 on a signal)."""
    from rclpy.clock import Clock, ClockType
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    done = getattr(node, "done", None) or Future()
    finished = Future()  # touched only by callbacks of this executor, never by a handler

    def on_stop_poll() -> None:
        if (STOP or _is_done(done)) and not finished.done():
            finished.set_result(None)

    # A busy lockstep graph keeps the executor's queue full, so spin_until_future_complete
    # would not return at its timeout: the timer, a callback among the others, ends it.
    stop_timer = node.create_timer(STOP_POLL_PERIOD, on_stop_poll,
                                   clock=Clock(clock_type=ClockType.STEADY_TIME))
    try:
        while not (STOP or _is_done(done)) and node.context.ok():
            executor.spin_until_future_complete(finished, timeout_sec=SPIN_SLICE)
        flush = getattr(node, "flush", None)
        if _is_done(done) and not STOP and node.context.ok() and flush is not None:
            flush(FLUSH_TIMEOUT)
    except ExternalShutdownException:  # someone else shut the Context down
        pass
    finally:
        if getattr(node, "finish", None) is None:  # nothing of the node's left to do
            watchdog.arm(node.get_name(), EXIT_OK if STOP and not _is_done(done)
                          else int(getattr(node, "exit_code", EXIT_OK)))
        executor.shutdown()
        node.destroy_timer(stop_timer)
        watchdog.disarm()
    if STOP and not _is_done(done):
        return EXIT_OK
    return int(getattr(node, "exit_code", EXIT_OK))


# ------------------------------------------------------------------ console-script entries


def _entry(module: str) -> Callable[[], int]:
    """A console script's target: the handlers first, then the executable's module."""

    def main() -> int:
        STOP.install()
        try:
            import importlib

            code = int(importlib.import_module(module).main() or 0)
        finally:
            STOP.ignore_from_now()
        from trajstab_ros.nodes.teardown import exit_now

        exit_now(code)
        return code  # not reached

    main.__doc__ = f"Entry point: ``{module}.main()`` with the stop handlers installed first."
    return main


plant = _entry("trajstab_ros.nodes.plant")
trajectory_manager = _entry("trajstab_ros.nodes.trajectory_manager")
translational_controller = _entry("trajstab_ros.nodes.translational_controller")
attitude_controller = _entry("trajstab_ros.nodes.attitude_controller")
recorder = _entry("trajstab_ros.nodes.recorder")
player = _entry("trajstab_ros.nodes.player")
live_view = _entry("trajstab_ros.nodes.live_view")
