"""Reference tables for the README, generated from the parameter schema.

``python -m trajstab_ros.docs`` prints them; test_readme.py keeps the README equal to them.
"""
from __future__ import annotations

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


def main() -> None:
    for node in NODE_NAMES:
        print(f"#### `{node}`\n\n{parameter_table(node)}\n")


if __name__ == "__main__":
    main()
