"""QoS profiles as rosbag2 stores them (ROS-free).

rosbag2 keeps the QoS offered by the publishers of each topic: in ``metadata.yaml`` (format
version 9) as a YAML sequence, and in the MCAP channel metadata ``offered_qos_profiles`` as
that sequence dumped to a YAML string. Policies are the lower-case rmw names
(``keep_last``, ``reliable``, ``transient_local``, ``automatic``, ...); durations are
``{sec, nsec}`` with rmw's "infinite" = (9223372036, 854775807). Versions <= 8 stored the
policies as integers (rmw enum values); both are read.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import yaml

#: rmw's RMW_DURATION_INFINITE, in nanoseconds (also what rclpy reports for "Infinite").
INFINITE_NS = 9223372036854775807

_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
               5: "best_available"}


@dataclass(frozen=True)
class OfferedQos:
    """One offered QoS profile. Durations in nanoseconds (INFINITE_NS = infinite)."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The v9 mapping, keys in rosbag2's order."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": _duration_to_dict(self.deadline_ns),
            "lifespan": _duration_to_dict(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": _duration_to_dict(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, item: Mapping[str, Any]) -> OfferedQos:
        """Parse one profile of any metadata version (integer or string policies)."""
        return cls(
            history=_policy(item.get("history", "unknown"), _HISTORY),
            depth=int(item.get("depth", 0)),
            reliability=_policy(item.get("reliability", "unknown"), _RELIABILITY),
            durability=_policy(item.get("durability", "unknown"), _DURABILITY),
            deadline_ns=_duration_from_dict(item.get("deadline")),
            lifespan_ns=_duration_from_dict(item.get("lifespan")),
            liveliness=_policy(item.get("liveliness", "unknown"), _LIVELINESS),
            liveliness_lease_duration_ns=_duration_from_dict(
                item.get("liveliness_lease_duration")),
            avoid_ros_namespace_conventions=bool(
                item.get("avoid_ros_namespace_conventions", False)),
        )

    def compatibility_key(self) -> tuple:
        """The policies that decide matching (history and lifespan excluded, as rosbag2)."""
        return (self.reliability, self.durability, self.deadline_ns, self.liveliness,
                self.liveliness_lease_duration_ns)


def _duration_to_dict(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _duration_from_dict(item: Any) -> int:
    if not isinstance(item, Mapping):
        return INFINITE_NS
    sec, nsec = int(item.get("sec", 0)), int(item.get("nsec", 0))
    # Foxy-era "infinite" values of the various rmw implementations.
    if (sec, nsec) in ((0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)):
        return INFINITE_NS
    return min(sec * 1_000_000_000 + nsec, INFINITE_NS)


def _policy(value: Any, names: Sequence[str] | Mapping[int, str]) -> str:
    if isinstance(value, bool):
        return "unknown"
    if isinstance(value, int):
        if isinstance(names, Mapping):
            return names.get(value, "unknown")
        return names[value] if 0 <= value < len(names) else "unknown"
    return str(value).lower()


#: libyaml's emitter when PyYAML has it: a topic enters a recording's bag with its first
#: message, inside the run, and the pure-Python emitter takes ~0.5 ms per profile (libyaml
#: ~0.1 ms). The text is the same: the two emitters differ only in how a sequence nested in
#: a mapping is indented, and a profile nests none.
_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def qos_list_to_yaml(profiles: Iterable[OfferedQos]) -> str:
    """The channel-metadata string: the v9 sequence as YAML text (no trailing newline)."""
    items = [p.to_dict() for p in profiles]
    if not items:
        return "[]"
    return yaml.dump(items, Dumper=_Dumper, sort_keys=False,
                     default_flow_style=False).rstrip("\n")


def qos_list_from_yaml(value: Any) -> list[OfferedQos]:
    """Profiles from a metadata value: a YAML string (channel metadata, v<=8) or a sequence."""
    if value is None or value == "":
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ValueError(f"offered_qos_profiles is not valid YAML: {exc}") from None
        if value is None:
            return []
    if not isinstance(value, list):
        raise ValueError("offered_qos_profiles is not a sequence")
    return [OfferedQos.from_dict(item) for item in value if isinstance(item, Mapping)]
