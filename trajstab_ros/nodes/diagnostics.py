"""Throttled /diagnostics reports (diagnostic_msgs/DiagnosticArray), one episode at a time.

A node reports a condition under a key (``"command_timeout"``, ``"singular"``, ...). The
first report of a new (level, message) for a key is published and logged at once; repeats
of the same condition are published at most every ``throttle`` wall seconds (with a count),
so a fault that persists for thousands of steps makes a handful of messages, not thousands.
``clear(key)`` ends an episode with one OK report.
"""
from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from trajstab_ros.nodes import qos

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

    Status names follow the ROS convention ``"<node name>: <key>"``; ``hardware_id`` is the
    node's fully qualified name. ``stamp_ns`` (optional) is the simulated stamp the
    condition refers to; it goes in the header so reports line up with the data.
    """

    def __init__(self, node: Node, throttle: float = 1.0, topic: str = "/diagnostics") -> None:
        self._node = node
        self._throttle = throttle
        self._publisher = node.create_publisher(DiagnosticArray, topic, qos.DIAGNOSTICS)
        self._episodes: dict[str, _Episode] = {}
        self.published = 0

    def report(self, key: str, level: bytes, message: str,
               values: Mapping[str, object] | None = None, stamp_ns: int | None = None) -> None:
        """Report condition ``key``; published now if new, else at most every ``throttle``."""
        now = time.monotonic()
        episode = self._episodes.get(key)
        changed = episode is None or episode.level != level or episode.message != message
        if changed:
            episode = self._episodes[key] = _Episode(level, message)
            self._log(key, level, message)
        episode.count += 1
        if changed or now - episode.last_published >= self._throttle:
            episode.last_published = now
            merged = {"count": episode.count, **(values or {})}
            self._publish(key, level, message, merged, stamp_ns)

    def clear(self, key: str, message: str = "ok", stamp_ns: int | None = None) -> None:
        """End the episode of ``key`` (one OK report if it was not OK)."""
        episode = self._episodes.pop(key, None)
        if episode is not None and episode.level != OK:
            self._publish(key, OK, message, {"previous_count": episode.count}, stamp_ns)

    def level(self, key: str) -> bytes:
        """Current level of ``key`` (OK when never reported or cleared)."""
        episode = self._episodes.get(key)
        return OK if episode is None else episode.level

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


def level_name(level: bytes) -> str:
    """'OK', 'WARN', 'ERROR' or 'STALE'."""
    return _LEVEL_NAMES.get(level, repr(level))


def _format(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)
