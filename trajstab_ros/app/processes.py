"""DDS hygiene, ROS domains and node processes: the one helper ``trajstab run``, the bench
and the tests share.

- ``keep_discovery_local()`` before rclpy initialises, ``node_environment(domain)`` for a
  child process: discovery stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
- ``pick_domain(fallback)``: $ROS_DOMAIN_ID if set, else the next domain of a
  ``DomainRange`` (two lockstep graphs on one domain answer each other's topics, so every
  run, benchmark and test takes a domain of its own).
- ``NodeProcess``: a node executable as a child process with stdout and stderr in files
  (no pipe can fill up and block it); ``NodeProcesses``: several on one domain, stopped
  together.

No rclpy import here: the test harness imports this before any test starts rclpy.
"""
from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

#: Valid DDS domain ids are 0..232 (Fast DDS derives the ports from it).
MAX_DOMAIN_ID = 232
DISCOVERY_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DOMAIN_ID = "ROS_DOMAIN_ID"


# ---------------------------------------------------------------- DDS hygiene

def keep_discovery_local() -> None:
    """Limit DDS discovery to this host, for this process and every child it starts.

    Must run before rclpy (and Fast DDS) initialise: they read the variable once."""
    os.environ[DISCOVERY_RANGE] = "LOCALHOST"


def node_environment(domain_id: int) -> dict[str, str]:
    """Environment of a child process that starts rclpy: this one's, with discovery on this
    host, ``domain_id`` and unbuffered Python output (logs complete when it is killed)."""
    return {**os.environ, DISCOVERY_RANGE: "LOCALHOST", DOMAIN_ID: str(domain_id),
            "PYTHONUNBUFFERED": "1"}


# ---------------------------------------------------------------- domains

class DomainError(ValueError):
    """A ROS domain id that is not an integer in 0..MAX_DOMAIN_ID (the text says which)."""


def check_domain(domain_id: int, what: str = "the ROS domain id") -> int:
    """``domain_id`` if it is in 0..MAX_DOMAIN_ID; DomainError naming ``what`` otherwise."""
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise DomainError(f"{what} must be in 0..{MAX_DOMAIN_ID}, got {domain_id}")
    return domain_id


def domain_from_environment() -> int | None:
    """$ROS_DOMAIN_ID as an int, None if unset or empty; DomainError if it is not a valid
    domain id."""
    text = os.environ.get(DOMAIN_ID, "").strip()
    if not text:
        return None
    try:
        value = int(text)
    except ValueError:
        raise DomainError(f"{DOMAIN_ID}={text!r} is not an integer") from None
    return check_domain(value, DOMAIN_ID)


class DomainRange:
    """ROS domains ``first`` .. ``first + count - 1``, handed out in turn (wrapping).

    The first one handed out depends on the process id, so that two processes started at
    the same time (two test suites, two runs) are unlikely to take the same domain."""

    def __init__(self, first: int, count: int) -> None:
        check_domain(first)
        check_domain(first + count - 1)
        self.first, self.count = first, count
        self._turn = itertools.count((os.getpid() * 7) % count)

    @classmethod
    def parse(cls, text: str) -> DomainRange:
        """From ``FIRST:COUNT`` (e.g. the tests' TRAJSTAB_TEST_DOMAINS=101:100)."""
        try:
            first, count = (int(part) for part in text.split(":"))
        except ValueError:
            raise DomainError(f"{text!r}: expected FIRST:COUNT, e.g. 101:100") from None
        return cls(first, count)

    def next(self) -> int:
        """A domain not handed out by this range before (until it wraps)."""
        return self.first + next(self._turn) % self.count


def pick_domain(fallback: DomainRange) -> int:
    """$ROS_DOMAIN_ID if set (DomainError if invalid), else ``fallback.next()``."""
    from_environment = domain_from_environment()
    return fallback.next() if from_environment is None else from_environment


def domain_after(domain_id: int, offset: int) -> int:
    """The ``offset``-th domain after ``domain_id``, wrapping within 1..MAX_DOMAIN_ID (0,
    everyone's default, is never picked)."""
    return (domain_id - 1 + offset) % MAX_DOMAIN_ID + 1


# ---------------------------------------------------------------- node processes

def node_command(executable: str) -> list[str]:
    """How to start a node executable: the console script beside this interpreter (the
    venv's bin dir), else on PATH, else ``python -m trajstab_ros.nodes.<name>``."""
    beside = Path(sys.executable).parent / executable
    if beside.exists():
        return [str(beside)]
    found = shutil.which(executable)
    if found:
        return [found]
    return [sys.executable, "-m", f"trajstab_ros.nodes.{executable}"]


class NodeProcess:
    """A node executable (``name``) started with ``args``, its stdout and stderr in
    ``directory/<name><tag>.stdout`` and ``.stderr``; ``popen`` is the child."""

    def __init__(self, name: str, args: Sequence[str], env: dict[str, str], directory: Path,
                 tag: str = "", command: Sequence[str] | None = None) -> None:
        self.name = name
        self.stdout_path = Path(directory) / f"{name}{tag}.stdout"
        self.stderr_path = Path(directory) / f"{name}{tag}.stderr"
        with open(self.stdout_path, "wb") as stdout, open(self.stderr_path, "wb") as stderr:
            self.popen = subprocess.Popen([*(command or node_command(name)), *args], env=env,
                                          stdout=stdout, stderr=stderr,
                                          stdin=subprocess.DEVNULL)

    def wait(self, timeout: float) -> int:
        return self.popen.wait(timeout=timeout)

    def running(self) -> bool:
        return self.popen.poll() is None

    @property
    def stderr(self) -> str:
        """Everything the process wrote to stderr so far (its log and errors)."""
        return self.stderr_path.read_text(errors="replace")

    def log_tail(self, lines: int = 15) -> str:
        """The last ``lines`` lines of stderr."""
        return "\n".join(self.stderr.splitlines()[-lines:])

    def kill(self) -> None:
        """SIGKILL if still running (a failed test leaves nothing behind)."""
        if self.running():
            self.popen.kill()
            self.popen.wait()


class NodeProcesses:
    """Node executables started on one domain, logs in ``directory``; ``stop()`` ends them
    all: SIGINT (a clean exit), SIGKILL after a grace period."""

    def __init__(self, directory: Path, domain_id: int) -> None:
        self._directory = Path(directory)
        self._env = node_environment(domain_id)
        self.started: dict[str, NodeProcess] = {}

    def start(self, name: str, args: Sequence[str], command: Sequence[str] | None = None
              ) -> NodeProcess:
        """Start ``name`` (a node executable, or ``command``) with ``args``."""
        process = NodeProcess(name, args, self._env, self._directory, command=command)
        self.started[name] = process
        return process

    def exited(self) -> list[NodeProcess]:
        """The processes that are no longer running."""
        return [process for process in self.started.values() if not process.running()]

    def stop(self, grace: float = 10.0) -> None:
        for process in self.started.values():
            if process.running():
                process.popen.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace  # one grace period for all of them
        for process in self.started.values():
            try:
                process.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
