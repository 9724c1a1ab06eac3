"""Shared test harness.

Every test that starts rclpy gets its own Context on its own ROS domain, with discovery
limited to this host (set before rclpy initialises), and an in-process executor. Both are
torn down even when the test fails. Domains, the environment of child processes and the
node-process helper are the package's own (``trajstab_ros.app.processes``, which
``trajstab run`` and the bench use too).
"""
from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import NoReturn

import pytest

from trajstab_ros.app import processes as _processes

# DDS hygiene: must be in the environment before rclpy (and Fast DDS) initialise, and is
# inherited by every subprocess a test starts.
_processes.keep_discovery_local()
# No test falls back to the one ROS_DOMAIN_ID that CI (or a shell) exports: a test that
# starts rclpy takes a domain of its own (below), and `trajstab run` without one picks from
# its own range.
os.environ.pop("ROS_DOMAIN_ID", None)

# Domains 101..232 are ours (TRAJSTAB_TEST_DOMAINS=FIRST:COUNT moves them, e.g. for two
# suites run at once on one machine); each test (and each subprocess group) takes the next.
_DOMAINS = _processes.DomainRange.parse(os.environ.get("TRAJSTAB_TEST_DOMAINS", "101:132"))
#: s before a domain is handed out again: longer than a DDS lease (Fast DDS: 20 s), so that
#: nothing of the test that had it (a killed process's endpoints) is left in its graph.
DOMAIN_REUSE_AFTER = 30.0
_LAST_HANDED_OUT: dict[int, float] = {}  # domain -> monotonic time it was last handed out
_HANDED_OUT = [0]  # how many times a domain was handed out


def next_domain_id() -> int:
    """A ROS domain id that no test of this session has had in the last
    DOMAIN_REUSE_AFTER s (the suite takes about 200; a range wraps after its count)."""
    for _ in range(_DOMAINS.count):
        domain = _DOMAINS.next()
        last = _LAST_HANDED_OUT.get(domain)
        if last is None or time.monotonic() - last >= DOMAIN_REUSE_AFTER:
            _LAST_HANDED_OUT[domain] = time.monotonic()
            _HANDED_OUT[0] += 1
            return domain
    raise RuntimeError(f"every test domain was handed out in the last {DOMAIN_REUSE_AFTER:g} "
                       "s; widen TRAJSTAB_TEST_DOMAINS")


def next_domain_pair() -> int:
    """The first of two consecutive domains handed out together (a two-worker cluster)."""
    while True:
        first = next_domain_id()
        if first + 1 < _DOMAINS.first + _DOMAINS.count and next_domain_id() == first + 1:
            return first


def pytest_terminal_summary(terminalreporter) -> None:
    terminalreporter.write_line(f"ROS domains handed out: {_HANDED_OUT[0]}"
                                f" (a range of {_DOMAINS.count}, each reused after "
                                f"{DOMAIN_REUSE_AFTER:g} s at the earliest)")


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

    def call_until_answered(self, call: Callable[[], object], timeout: float = 30.0,
                            resend_after: float = 5.0):
        """Send ``call()`` (a service request: it returns the rclpy Future) and spin until
        it is answered, sending it again when ``resend_after`` seconds pass without an
        answer; returns the done Future, or None at ``timeout``.

        A server that has not yet discovered its client's response reader drops the
        response after 100 ms (rmw_fastrtps, ros2/rmw_fastrtps#390 and #467), while
        ``wait_for_service`` looks only at the client's side: a first request can go
        unanswered when a loaded machine is slow at discovery. (For idempotent requests.)
        """
        deadline = time.monotonic() + timeout
        while True:
            future = call()
            answered = self.spin_until(
                future.done, timeout=min(resend_after, deadline - time.monotonic()))
            if answered:
                return future
            if time.monotonic() >= deadline:
                return None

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


def header_stamps(bag: Path, topics: Iterable[str]) -> dict[str, list[int]]:
    """Header stamps (ns) of ``topics`` in ``bag``, in bag order, read with ``rosbags`` (an
    independent reader that opens the directory through its metadata.yaml)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    wanted = set(topics)
    stamps: dict[str, list[int]] = {topic: [] for topic in wanted}
    with Reader(bag) as reader:
        for connection, _, data in reader.messages():
            if connection.topic in wanted:
                header = typestore.deserialize_cdr(data, connection.msgtype).header
                stamps[connection.topic].append(
                    header.stamp.sec * 1_000_000_000 + header.stamp.nanosec)
    return stamps


# ---------------------------------------------------------------- colcon and the ROS 2 tools

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "trajstab_ros"


def skip_or_fail(reason: str) -> NoReturn:
    """Skip the test, except under CI (CI=true), where a check that cannot run fails."""
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{reason} (CI=true: this must not be skipped)", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="session")
def colcon_workspace(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """`colcon build` of a copy of the package; returns the workspace and its environment
    (what a user gets from `source install/setup.sh`). Built once per session."""
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / PACKAGE
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "install", "log", "runs", "*.egg-info", "__pycache__",
        ".pytest_cache", ".ruff_cache", ".hypothesis"))
    colcon = Path(sysconfig.get_path("scripts")) / "colcon"
    result = subprocess.run(
        [str(colcon), "build", "--base-paths", "src"], cwd=ws, capture_output=True, text=True,
        timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    # The venv is the underlay (what /opt/ros/jazzy is on a ROS 2 install, sourced first):
    # its prefix holds the message packages' ament index, which `ros2 interface` reads.
    underlay = os.pathsep.join(filter(None, (sys.prefix, os.environ.get("AMENT_PREFIX_PATH"))))
    dump = subprocess.run(
        ["sh", "-c", ". install/setup.sh && env -0"], cwd=ws, capture_output=True, timeout=60,
        env={**os.environ, "AMENT_PREFIX_PATH": underlay})
    assert dump.returncode == 0, dump.stderr
    env = dict(item.split("=", 1) for item in dump.stdout.decode().split("\0") if "=" in item)
    return ws, env


# The ROS 2 Jazzy CLI and launch: test tooling, never a dependency of the package.
ROS_TOOL_MODULES = ("ros2cli", "ros2run", "ros2launch", "ros2param", "ros2topic", "launch",
                    "launch_ros")
ROS_TOOLS_HOW = ("make ros-tools (= .venv/bin/pip install osrf-pycommon lark, then "
                 ".venv/bin/pip install --no-deps ../shared/ros-tools/*.whl), or source a "
                 "ROS 2 Jazzy install")


def _importable(module: str) -> bool:
    spec = importlib.util.find_spec(module)
    # The repository's own launch/ folder is only a namespace package, not `launch`.
    return spec is not None and spec.origin not in (None, "namespace")


@pytest.fixture(scope="session")
def ros2_executable() -> str:
    """The `ros2` command; skips (fails under CI) when the ROS 2 tools are not installed."""
    missing = [module for module in ROS_TOOL_MODULES if not _importable(module)]
    path = Path(sys.executable).parent / "ros2"
    found = str(path) if path.exists() else shutil.which("ros2")
    if missing or found is None:
        skip_or_fail(f"the ROS 2 CLI/launch are not installed (missing: "
                     f"{', '.join(missing) or 'the ros2 command'}); install them with "
                     f"{ROS_TOOLS_HOW}")
    return found


class Ros2Process:
    """A long-running `ros2 ...` (launch, topic hz) in a session of its own, so that a
    Ctrl-C can be delivered to its whole process group as a terminal does; output in a
    file (no pipe can fill up and block it)."""

    def __init__(self, command: list[str], env: dict[str, str], output: Path,
                 cwd: Path) -> None:
        self.output_path = output
        with open(output, "w") as stream:
            self.popen = subprocess.Popen(command, env=env, cwd=cwd, stdin=subprocess.DEVNULL,
                                          stdout=stream, stderr=subprocess.STDOUT,
                                          start_new_session=True)

    @property
    def output(self) -> str:
        return self.output_path.read_text()

    def running(self) -> bool:
        return self.popen.poll() is None

    def wait(self, timeout: float) -> int:
        return self.popen.wait(timeout=timeout)

    def wait_for(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        """Poll ``condition`` until true; fail naming ``what`` if the process ended first or
        ``timeout`` (a safety net) passed."""
        deadline = time.monotonic() + timeout
        while not condition():
            assert self.running(), f"ended before {what}:\n{self.output}"
            assert time.monotonic() < deadline, f"no {what} within {timeout:g} s:\n{self.output}"
            time.sleep(0.02)  # polling period, not a synchronisation

    def interrupt(self, whole_group: bool = True) -> None:
        """SIGINT to the process group (Ctrl-C in a terminal) or to the process alone."""
        if whole_group:
            os.killpg(self.popen.pid, signal.SIGINT)
        else:
            self.popen.send_signal(signal.SIGINT)

    def kill(self) -> None:
        """SIGKILL to the whole group (the command and what it started), if still there."""
        try:
            os.killpg(self.popen.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.popen.wait()


class Ros2:
    """`ros2` with the colcon workspace sourced, on one ROS domain, localhost discovery;
    logs and files in ``directory``. ``start`` tracks what it starts; ``close`` kills it."""

    def __init__(self, executable: str, workspace_env: dict[str, str], domain: int,
                 directory: Path) -> None:
        self.executable = executable
        self.directory = directory
        self.env = {**workspace_env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                    "ROS_DOMAIN_ID": str(domain), "PYTHONUNBUFFERED": "1",
                    "ROS_LOG_DIR": str(directory / "ros_log")}
        self.started: list[Ros2Process] = []

    def run(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
        """Run ``ros2 *args`` to completion; stdout and stderr captured as text."""
        return subprocess.run([self.executable, *args], env=self.env, cwd=self.directory,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              timeout=timeout)

    def start(self, *args: str, name: str) -> Ros2Process:
        process = Ros2Process([self.executable, *args], self.env,
                              self.directory / f"{name}.out", self.directory)
        self.started.append(process)
        return process

    def close(self) -> None:
        for process in self.started:
            process.kill()


@pytest.fixture
def ros2(ros2_executable, colcon_workspace, domain_id, tmp_path) -> Iterator[Ros2]:
    """`ros2` on the test's own domain with the package built into a colcon workspace;
    whatever it started is killed afterwards."""
    tool = Ros2(ros2_executable, colcon_workspace[1], domain_id, tmp_path)
    try:
        yield tool
    finally:
        tool.close()


def assert_one_line_failure(arguments: list, code: int, words: list[str], tmp_path: Path,
                            env: dict[str, str]) -> None:
    """``trajstab ARGUMENTS`` (callables in it get ``tmp_path``) in ``tmp_path`` exits with
    ``code`` and says why in one line holding every one of ``words``, no traceback, and
    writes no run."""
    trajstab = Path(sys.executable).with_name("trajstab")
    argv = [str(a(tmp_path)) if callable(a) else a for a in arguments]
    result = subprocess.run([str(trajstab), *argv], capture_output=True, text=True, env=env,
                            timeout=120, cwd=tmp_path)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == code, result.stderr
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    assert not (tmp_path / "runs").exists()  # nothing written for a rejected run
