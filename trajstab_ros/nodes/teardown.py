"""How a node process ends: it leaves the ROS graph, then the process exits at once.

Fast DDS 2.14 (the Jazzy RMW here) can deadlock while it destroys a participant if its
discovery thread is, at that moment, handling the removal of another process's endpoints
(``DomainParticipant::set_listener`` waits for a listener callback that waits on a lock the
destroying thread holds): what happens when the processes of one graph stop together. The
participant goes with its Context's last node (``rcl_node_fini``), and rclpy makes that call
holding the GIL, so a deadlock there stopped the whole process. ``leave_graph`` therefore:

1. destroys the node's publishers, subscriptions, services and timers (rclpy): peers see
   the endpoints go;
2. finalises the node itself (``rcl_node_fini``: the node's name leaves the graph, then the
   participant says goodbye and is destroyed) on a thread of its own, called through ctypes
   so that it runs without the GIL, and waits for it at most ``NODE_FINI_TIMEOUT`` s;
3. returns either way: the caller ends the process with ``exit_now`` (``os._exit``), with
   its own exit code. In the rare deadlock the participant goes with the process, and peers
   drop what is left of it (its node's name) when its DDS lease expires (Fast DDS: 20 s).

``TeardownWatchdog`` bounds the rest (the executor's shutdown, step 1): a tear-down still
running after ``TEARDOWN_TIMEOUT`` s is ended, with the stacks printed.
"""
from __future__ import annotations

import ctypes
import faulthandler
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

__all__ = ["NODE_FINI_TIMEOUT", "TEARDOWN_TIMEOUT", "TeardownWatchdog", "exit_now",
           "leave_graph"]

#: Longest the tear-down may take (wall s) once the node's work is done; launch sends
#: SIGTERM 5 s after its SIGINT and SIGKILL 10 s later.
TEARDOWN_TIMEOUT = 3.0
#: Longest wait (wall s) for ``rcl_node_fini``; it takes milliseconds unless it deadlocks.
NODE_FINI_TIMEOUT = 1.0
#: s before the timeout at which a tear-down still running has its native stacks taken.
NATIVE_STACK_LEAD = 1.0
#: s after the timeout at which faulthandler's own thread (no GIL needed) exits 1.
LAST_RESORT_DELAY = 1.0


def leave_graph(node: Any, timeout: float = NODE_FINI_TIMEOUT) -> bool:
    """Destroy ``node`` so that peers see it leave (see the module docstring); False if
    ``rcl_node_fini`` had not returned after ``timeout`` s (the process must end now)."""
    if not node.context.ok():  # shut down by someone else: the graph is gone already
        node.destroy_node()
        return True
    for destroy, entities in ((node.destroy_publisher, node.publishers),
                              (node.destroy_subscription, node.subscriptions),
                              (node.destroy_client, node.clients),
                              (node.destroy_service, node.services),
                              (node.destroy_timer, node.timers),
                              (node.destroy_guard_condition, node.guards)):
        for entity in list(entities):
            destroy(entity)
    rcl_node_fini = _rcl_node_fini()
    if rcl_node_fini is None:  # no librcl to call without the GIL: rclpy's own call
        node.destroy_node()
        return True
    pointer = node.handle.pointer
    finished = threading.Event()

    def finalise() -> None:
        rcl_node_fini(pointer)  # ctypes releases the GIL for the call
        finished.set()

    threading.Thread(target=finalise, name="rcl_node_fini", daemon=True).start()
    return finished.wait(timeout)


def _rcl_node_fini():
    """``rcl_node_fini`` of the librcl rclpy loaded, as a ctypes function; None if absent."""
    try:
        function = ctypes.CDLL("librcl.so").rcl_node_fini  # the loaded one, by its soname
    except (OSError, AttributeError):
        return None
    function.restype = ctypes.c_int
    function.argtypes = [ctypes.c_void_p]
    return function


def exit_now(code: int) -> None:
    """End the process with ``code`` at once (after ``leave_graph``): streams flushed, no
    interpreter finalization, no C++ static destructors (where Fast DDS also can hang,
    e.g. eProsima/Fast-DDS#1921)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can be said
            pass
    os._exit(code)


class TeardownWatchdog:
    """Ends a tear-down that has not returned ``TEARDOWN_TIMEOUT`` s after ``arm``.

    Three layers, because a hang may or may not hold the GIL:
    - at ``timeout - NATIVE_STACK_LEAD`` a child process takes this process's native stacks
      (py-spy, else gdb; one line saying so when neither is on the machine) to stderr;
    - at ``timeout`` a Python thread prints one line and every thread's Python stack and
      exits with the run's code (possible when the hang released the GIL);
    - at ``timeout + LAST_RESORT_DELAY`` faulthandler's C thread, which needs no GIL, prints
      the Python stacks and exits 1.
    """

    def __init__(self, timeout: float = TEARDOWN_TIMEOUT) -> None:
        self.timeout = timeout
        self._timer: threading.Timer | None = None
        self._native: subprocess.Popen | None = None

    def arm(self, executable: str, code: int) -> None:
        self.disarm()
        self._native = _native_stack_taker(max(0.0, self.timeout - NATIVE_STACK_LEAD),
                                           executable)
        self._timer = threading.Timer(self.timeout, self._expire, (executable, code))
        self._timer.daemon = True
        self._timer.start()
        faulthandler.dump_traceback_later(self.timeout + LAST_RESORT_DELAY, exit=True)

    def disarm(self) -> None:
        if self._timer is None:
            return
        faulthandler.cancel_dump_traceback_later()
        self._timer.cancel()
        self._timer = None
        if self._native is not None:
            self._native.kill()
            self._native.wait()
            self._native = None

    def _expire(self, executable: str, code: int) -> None:
        print(f"{executable}: the ROS tear-down had not returned {self.timeout:g} s after "
              "the node's work was done; exiting without it (stacks follow)",
              file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        exit_now(code)


def _native_stack_taker(delay: float, executable: str) -> subprocess.Popen | None:
    """A child that, after ``delay`` s, prints this process's native stacks to stderr."""
    pid = os.getpid()
    py_spy = Path(sys.executable).with_name("py-spy")
    tool = str(py_spy) if py_spy.exists() else shutil.which("py-spy")
    if tool is not None:
        take = f"'{tool}' dump --native --pid {pid}"
    elif shutil.which("gdb") is not None:
        take = f"gdb -p {pid} -batch -ex 'thread apply all bt'"
    else:
        take = (f"echo '{executable}: no py-spy or gdb on this machine: native stacks not "
                "taken'")
    script = (f"sleep {delay:.3f}; kill -0 {pid} 2>/dev/null || exit 0; "
              f"echo '{executable}: tear-down still running; native stacks:'; {take}")
    _allow_ptrace_by_children()
    try:
        return subprocess.Popen(["/bin/sh", "-c", script], stdin=subprocess.DEVNULL,
                                stdout=sys.stderr.fileno(), stderr=subprocess.STDOUT)
    except (OSError, ValueError):  # no /bin/sh, or stderr is not a file: no native stacks
        return None


def _allow_ptrace_by_children() -> None:
    """Let a child attach to this process where Yama restricts ptrace to ancestors."""
    try:
        import ctypes

        pr_set_ptracer, pr_set_ptracer_any = 0x59616D61, -1
        ctypes.CDLL(None).prctl(pr_set_ptracer, ctypes.c_ulong(pr_set_ptracer_any), 0, 0, 0)
    except (OSError, AttributeError):
        pass
