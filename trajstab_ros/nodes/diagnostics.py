"""Throttled /diagnostics reports (diagnostic_msgs/DiagnosticArray), one episode at a time.

A node reports a condition under a key (``"command_timeout"``, ``"singular"``, ...). An
*episode* of a key starts with its first report at a level (or a change of level) and ends
with ``clear(key)``. The start of an episode is published and logged at once; further
reports of the same episode (the fault persists, possibly with new details in the message)
are published at most every ``throttle`` wall seconds, with the latest message and the
number of reports so far, and are not logged again. So a fault that persists for thousands
of steps makes one log line and a handful of messages, not thousands. ``clear`` publishes
one OK status (and logs it) when the episode was not OK.

Status names follow the ROS convention ``"<node name>: <key>"`` (the node name first, so an
aggregator groups by node, and one status per condition, so two faults of a node do not
overwrite each other); ``hardware_id`` is the node's fully qualified name.
"""
from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from trajstab_ros.contract import ports, topics

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE

_LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


@dataclass
class _Episode:
    level: bytes
    message: str
    count: int = 0
    last_published: float = -float("inf")


class DiagnosticsReporter:
    """Publishes throttled DiagnosticStatus reports on ``/diagnostics`` for ``node``.

    ``throttle`` (wall s) is the least time between two publications of one episode
    (a node sets it from its ``diagnostics_period`` parameter). ``stamp_ns`` (optional) is
    the simulated stamp the condition refers to; it goes in the header so reports line up
    with the data (else the node clock's now).
    """

    def __init__(self, node: Node, throttle: float = 1.0) -> None:
        self._node = node
        self.throttle = throttle
        self._publisher = ports.publisher(node, topics.DIAGNOSTICS_TOPIC)
        self._episodes: dict[str, _Episode] = {}
        self.published = 0

    def report(self, key: str, level: bytes, message: str,
               values: Mapping[str, object] | None = None, stamp_ns: int | None = None,
               log: bool = True) -> None:
        """Report condition ``key``: published (and logged) now if it starts an episode
        (new key or new level), else published at most every ``throttle`` s. ``log``
        False: never logged (a caller that logs in its own words, at its own rate)."""
        now = time.monotonic()
        episode = self._episodes.get(key)
        starts = episode is None or episode.level != level
        if starts:
            episode = self._episodes[key] = _Episode(level, message)
            if log:
                self._log(key, level, message)
        episode.message = message
        episode.count += 1
        if starts or now - episode.last_published >= self.throttle:
            episode.last_published = now
            merged = {"count": episode.count, **(values or {})}
            self._publish(key, level, message, merged, stamp_ns)

    def clear(self, key: str, message: str = "ok", values: Mapping[str, object] | None = None,
              stamp_ns: int | None = None) -> None:
        """End the episode of ``key``: one OK report (and log line) if it was not OK."""
        episode = self._episodes.pop(key, None)
        if episode is not None and episode.level != OK:
            self._log(key, OK, message)
            self._publish(key, OK, message,
                          {"previous_count": episode.count, **(values or {})}, stamp_ns)

    def is_open(self, key: str) -> bool:
        """True while ``key`` has an episode (a ``clear`` would publish): a caller whose
        clear message costs to build asks first."""
        return key in self._episodes

    def level(self, key: str) -> bytes:
        """Current level of ``key`` (OK when never reported or cleared)."""
        episode = self._episodes.get(key)
        return OK if episode is None else episode.level

    def active(self) -> dict[str, tuple[bytes, str]]:
        """The open episodes: key -> (level, latest message)."""
        return {key: (e.level, e.message) for key, e in self._episodes.items()}

    def _log(self, key: str, level: bytes, message: str) -> None:
        logger = self._node.get_logger()
        text = f"{key}: {message}"
        if level == ERROR:
            logger.error(text)
        elif level in (WARN, STALE):
            logger.warning(text)
        else:
            logger.info(text)

    def _publish(self, key: str, level: bytes, message: str, values: Mapping[str, object],
                 stamp_ns: int | None) -> None:
        status = DiagnosticStatus(
            level=level,
            name=f"{self._node.get_name()}: {key}",
            message=message,
            hardware_id=self._node.get_fully_qualified_name(),
            values=[KeyValue(key=str(k), value=_format(v)) for k, v in values.items()],
        )
        array = DiagnosticArray(status=[status])
        if stamp_ns is not None:
            array.header.stamp.sec, array.header.stamp.nanosec = divmod(int(stamp_ns), 10**9)
        else:
            array.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(array)
        self.published += 1

    def wait_for_delivery(self, timeout: float) -> bool:
        """Block until every published report is acknowledged by the subscribers (or
        ``timeout`` wall s passed): a node about to exit calls it so its last words arrive."""
        from rclpy.duration import Duration

        return self._publisher.wait_for_all_acked(Duration(nanoseconds=int(timeout * 1e9)))


def level_name(level: bytes) -> str:
    """'OK', 'WARN', 'ERROR' or 'STALE'."""
    return _LEVEL_NAMES.get(level, repr(level))


def _format(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)
