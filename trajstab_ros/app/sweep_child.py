"""A sweep's runs in a persistent child process of the Dask worker that got them.

``run_in_child(spec)`` is what ``trajstab sweep`` and ``tune`` submit: on the worker it
hands the run to a plain child process of that worker (spawned on the first run, kept for
the next ones) and waits for its row. The run's thread then has an interpreter of its own,
not shared with the worker's event loop, heartbeats, profiler and their allocations: a
run in a worker's own thread cost +12 % CPU and +20 % wall against the same run in a
plain process (docs/sweeps.md, "Scale"); in the child it costs what bare does.

A child that dies (a crash, a kill) is the run's error row, and the next run gets a new
child. The child exits when its worker closes their socket (atexit, or the worker's
exit) and also when the worker dies in the middle of a run (it watches its parent's pid),
so a sweep, an interrupted one too, leaves no process behind.

No Dask here: the child imports this module and ``sweep``, not ``distributed``.
"""
from __future__ import annotations

import atexit
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from trajstab_ros.app.processes import DOMAIN_ID
from trajstab_ros.app.sweep_run import ERROR, RunSpec, execute

#: The worker's environment a run reads when it starts rclpy (the ROS domain the worker's
#: ``RosDomainPlugin`` set, localhost discovery): sent with every run, so the child follows
#: the worker even when the plugin was registered after the child started.
RUN_ENVIRONMENT = (DOMAIN_ID, "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS",
                   "ROS_LOCALHOST_ONLY")
#: How often (s) the child looks whether its worker is still its parent.
PARENT_POLL = 0.5

RunTarget = Callable[[RunSpec], dict[str, Any]]


# ---------------------------------------------------------------- the child's side

def _exit_when_orphaned(parent: int) -> None:
    """Daemon thread of the child: exit at once when the worker died (reparented), even
    in the middle of a run, whose row nobody would read."""
    while os.getppid() == parent:
        time.sleep(PARENT_POLL)
    os._exit(1)


def serve(conn: Connection, parent: int) -> None:
    """The child's main loop: the worker's ``sys.path`` first (so that a target pickled by
    reference imports as it did there), then (target, spec, environment) in and the row
    out, until EOF."""
    # Ctrl-C reaches the whole process group; the child's end is its worker's decision.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_when_orphaned, args=(parent,), daemon=True,
                     name="trajstab-orphan-watch").start()
    try:
        sys.path[:] = conn.recv()
        while True:
            target, spec, environment = conn.recv()
            for name, value in environment.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
            conn.send(target(spec))
    except (EOFError, OSError):  # the worker closed its end or exited
        return


# ---------------------------------------------------------------- the worker's side

class RunProcess:
    """One child process (``python -m trajstab_ros.app.sweep_child FD``: a Dask worker is
    a daemonic process, which ``multiprocessing`` lets have no children) and the socket
    to it; one run at a time."""

    def __init__(self) -> None:
        mine, theirs = socket.socketpair()
        self.process = subprocess.Popen(
            [sys.executable, "-m", __name__, str(theirs.fileno()), str(os.getpid())],
            pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL)
        theirs.close()  # only the child holds its end: its EOF is ours closing
        self.conn = Connection(mine.detach())
        self.conn.send(sys.path)

    def run(self, target: RunTarget, spec: RunSpec) -> dict[str, Any]:
        """``target(spec)`` in the child; raises EOFError/OSError if the child died."""
        environment = {name: os.environ.get(name) for name in RUN_ENVIRONMENT}
        self.conn.send((target, spec, environment))
        return self.conn.recv()

    def death(self) -> str:
        """Why the child is gone, once it is (its exit code or signal)."""
        try:
            code = self.process.wait(5.0)
        except subprocess.TimeoutExpired:
            return "did not answer"
        if code < 0:
            return f"was killed by {signal.Signals(-code).name}"
        return f"exited with code {code}"

    def close(self, timeout: float = 5.0) -> None:
        """EOF to the child, then wait; a child that hangs is killed."""
        self.conn.close()
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


#: The worker's children not running a run now (one per run at once: a worker of N threads
#: has up to N).
_idle: list[RunProcess] = []
_lock = threading.Lock()


def _close_children() -> None:
    with _lock:
        children = list(_idle)
        _idle.clear()
    for child in children:
        child.close()


atexit.register(_close_children)


def run_in_child(spec: RunSpec, target: RunTarget = execute) -> dict[str, Any]:
    """On a Dask worker: the run's row (``target``, default ``sweep_run.execute``) from a
    child of this process, started on the first call and kept for the next. A child that
    died is an error row and is not used again."""
    with _lock:
        child = _idle.pop() if _idle else None
    if child is None:
        child = RunProcess()
    try:
        row = child.run(target, spec)
    except (EOFError, OSError):
        reason = child.death()
        child.close(0.0)
        return {"key": spec.key, "status": ERROR, "reason": f"the run's process {reason}"}
    except BaseException:  # e.g. a spec that cannot be sent: the child's state unknown
        child.close(0.0)
        raise
    with _lock:
        _idle.append(child)
    return row


if __name__ == "__main__":  # the child: FD of its socket, the worker's pid
    serve(Connection(int(sys.argv[1])), int(sys.argv[2]))
