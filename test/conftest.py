"""Shared test harness.

Every test that starts rclpy gets its own Context on its own ROS domain, with discovery
limited to this host (set before rclpy initialises), and an in-process executor. Both are
torn down even when the test fails.
"""
from __future__ import annotations

import itertools
import os
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

# DDS hygiene: must be in the environment before rclpy (and Fast DDS) initialise, and is
# inherited by every subprocess a test starts.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

# Domains 101..200 are ours (TRAJSTAB_TEST_DOMAINS=FIRST:COUNT moves them, e.g. for two
# suites run at once on one machine); each test (and each subprocess group) takes the next.
_DOMAIN_BASE, _DOMAIN_COUNT = (int(v) for v in os.environ.get(
    "TRAJSTAB_TEST_DOMAINS", "101:100").split(":"))
_domains = itertools.count((os.getpid() * 7) % _DOMAIN_COUNT)


def next_domain_id() -> int:
    """A ROS domain id not used by any earlier test of this session."""
    return _DOMAIN_BASE + next(_domains) % _DOMAIN_COUNT


@pytest.fixture
def domain_id() -> int:
    """A fresh ROS domain id, for tests that start rclpy in subprocesses."""
    return next_domain_id()


def subprocess_environment(domain_id: int) -> dict[str, str]:
    """Environment for child processes that start rclpy: own domain, localhost discovery."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture
def subprocess_env(domain_id: int) -> dict[str, str]:
    """The environment of ``subprocess_environment`` on the test's own domain."""
    return subprocess_environment(domain_id)


@pytest.fixture
def ros_context(domain_id: int) -> Iterator[object]:
    """An initialised rclpy Context of the test's own; shut down afterwards."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        yield context
    finally:
        context.try_shutdown()


class Spinner:
    """An in-process executor bound to the test's Context, with helpers to drive it."""

    def __init__(self, context: object) -> None:
        from rclpy.experimental import EventsExecutor

        self.context = context
        self.executor = EventsExecutor(context=context)
        self.nodes: list[object] = []

    def add(self, node):
        """Add a node to the executor; it is destroyed at teardown."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 20.0) -> bool:
        """Spin until ``predicate()`` is true; False if the wall-clock timeout passed first.

        The timeout is a safety net against a hung test, not a timing assertion.
        """
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def close(self) -> None:
        for node in self.nodes:
            try:
                self.executor.remove_node(node)
            except Exception:  # noqa: BLE001 - teardown must go on
                pass
            node.destroy_node()
        self.executor.shutdown()


@pytest.fixture
def spinner(ros_context) -> Iterator[Spinner]:
    """An EventsExecutor on the test's own Context; nodes added to it are cleaned up."""
    spin = Spinner(ros_context)
    try:
        yield spin
    finally:
        spin.close()


def executable(name: str) -> str:
    """The console script installed next to the test interpreter (the venv's bin)."""
    import shutil
    import sys

    path = Path(sys.executable).parent / name
    found = str(path) if path.exists() else shutil.which(name)
    if found is None:
        pytest.skip(f"console script {name} is not installed")
    return found


class NodeProcess:
    """A node executable with stdout/stderr in files (no pipe can fill up and block it)."""

    def __init__(self, name: str, args: list[str], env: dict, directory: Path,
                 tag: str = "") -> None:
        self.name = name
        self.stderr_path = directory / f"{name}{tag}.stderr"
        with open(directory / f"{name}{tag}.stdout", "w") as stdout, \
                open(self.stderr_path, "w") as stderr:
            self.popen = subprocess.Popen([executable(name), *args], env=env, stdout=stdout,
                                          stderr=stderr)

    def wait(self, timeout: float) -> int:
        return self.popen.wait(timeout=timeout)

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text()

    def running(self) -> bool:
        return self.popen.poll() is None

    def kill(self) -> None:
        if self.running():
            self.popen.kill()
            self.popen.wait()


@pytest.fixture
def processes() -> Iterator[list[NodeProcess]]:
    """Node processes a test starts; killed afterwards so a failed test leaves none running."""
    started: list[NodeProcess] = []
    yield started
    for process in started:
        process.kill()
