"""Shared test harness.

Every test that starts rclpy gets its own Context on its own ROS domain, with discovery
limited to this host (set before rclpy initialises), and an in-process executor. Both are
torn down even when the test fails. Domains, the environment of child processes and the
node-process helper are the package's own (``trajstab_ros.app.processes``, which
``trajstab run`` and the bench use too).
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator

import pytest

from trajstab_ros.app import processes as _processes

# DDS hygiene: must be in the environment before rclpy (and Fast DDS) initialise, and is
# inherited by every subprocess a test starts.
_processes.keep_discovery_local()

# Domains 101..200 are ours (TRAJSTAB_TEST_DOMAINS=FIRST:COUNT moves them, e.g. for two
# suites run at once on one machine); each test (and each subprocess group) takes the next.
_DOMAINS = _processes.DomainRange.parse(os.environ.get("TRAJSTAB_TEST_DOMAINS", "101:100"))


def next_domain_id() -> int:
    """A ROS domain id not used by any earlier test of this session."""
    return _DOMAINS.next()


@pytest.fixture
def domain_id() -> int:
    """A fresh ROS domain id, for tests that start rclpy in subprocesses."""
    return next_domain_id()


#: Environment for child processes that start rclpy: own domain, localhost discovery.
subprocess_environment = _processes.node_environment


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


#: A node executable with stdout/stderr in files (no pipe can fill up and block it).
NodeProcess = _processes.NodeProcess


@pytest.fixture
def processes() -> Iterator[list[NodeProcess]]:
    """Node processes a test starts; killed afterwards so a failed test leaves none running."""
    started: list[NodeProcess] = []
    yield started
    for process in started:
        process.kill()
