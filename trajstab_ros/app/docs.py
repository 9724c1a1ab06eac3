"""Reference tables for the docs, generated from the code: the parameter tables of
docs/parameters.md (from ``core.schema``), the topic contract and the QoS roles of
docs/ARCHITECTURE.md (from ``contract.topics`` and ``contract.qos``).

``python -m trajstab_ros.app.docs`` prints the parameter tables, ``--topics`` the topic
table, ``--qos`` the QoS table; test_readme.py keeps the pages equal to them.
"""
from __future__ import annotations

import sys

from trajstab_ros.contract.topics import TOPICS
from trajstab_ros.core.schema import NODE_NAMES, NODE_SPECS, ParamSpec


def _format(value: object) -> str:
    if value is None:
        return "required"
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_format(item) for item in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _range(spec: ParamSpec) -> str:
    if spec.choices:
        return " \\| ".join(spec.choices)
    if spec.low is None and spec.high is None:
        return ""
    low = "-∞" if spec.low is None else f"{spec.low:g}"
    high = "∞)" if spec.high is None else f"{spec.high:g}]"
    return f"[{low}, {high}"


def parameter_table(node: str) -> str:
    """Markdown table of one node's declared parameters."""
    rows = ["| parameter | type | default | range / choices | description |",
            "|---|---|---|---|---|"]
    for spec in NODE_SPECS[node]:
        read_only = " (read-only)" if spec.read_only else ""
        description = spec.description.replace("|", "\\|")
        rows.append(f"| `{spec.name}` | {spec.type} | {_format(spec.default)} | "
                    f"{_range(spec)} | {description}{read_only} |")
    return "\n".join(rows)


def topic_table() -> str:
    """Markdown table of the topic contract: every topic of ``contract.topics``, in order."""
    rows = ["| topic | type | publisher | QoS role | meaning |", "|---|---|---|---|---|"]
    for topic in TOPICS:
        rows.append(f"| `{topic.name}` | {topic.type.replace('/msg/', '/')} | "
                    f"{topic.publisher} | {topic.role} | {topic.meaning} |")
    return "\n".join(rows)


def _profile(profile) -> str:
    """'reliable, transient local, keep last 1' for an rclpy QoSProfile."""
    history = "keep all" if profile.history.name == "KEEP_ALL" else f"keep last {profile.depth}"
    return (f"{profile.reliability.name.lower()}, "
            f"{profile.durability.name.lower().replace('_', ' ')}, {history}")


def qos_table() -> str:
    """Markdown table of the QoS roles: what a publisher offers and a subscription asks,
    and the topics of each role."""
    from trajstab_ros.contract import qos

    def names(role: str) -> str:
        return ", ".join(f"`{topic.name}`" for topic in TOPICS if topic.role == role)

    rows = ["| role | publisher offers | subscription requests | topics |",
            "|---|---|---|---|"]
    for role, offered in qos.PUBLISHER.items():
        rows.append(f"| {role} | {_profile(offered)} | {_profile(qos.SUBSCRIPTION[role])} | "
                    f"{names(role)} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if "--topics" in argv:
        print(topic_table())
        return
    if "--qos" in argv:
        print(qos_table())
        return
    for node in NODE_NAMES:
        print(f"#### `{node}`\n\n{parameter_table(node)}\n")


if __name__ == "__main__":
    main()
