"""The topic contract is declared once: no module of the package spells a topic name.

A string constant equal to a contract topic's name (relative or absolute) anywhere in the
package outside ``contract/topics.py`` is a second declaration of that topic: it would not
follow a rename. Docstrings and longer texts that mention a topic are not names.
"""
from __future__ import annotations

import ast
from pathlib import Path

from trajstab_ros.contract.topics import BY_NAME, STEP_TOPICS, TOPICS

PACKAGE = Path(__file__).resolve().parents[1] / "trajstab_ros"
NAMES = {topic.name for topic in TOPICS} | {topic.resolved() for topic in TOPICS}


def test_no_module_outside_the_contract_spells_a_topic_name() -> None:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path == PACKAGE / "contract" / "topics.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Constant) and node.value in NAMES:
                found.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.value!r}")
    assert not found, "topic names outside contract/topics.py:\n" + "\n".join(found)


def test_every_topic_is_declared_once_with_a_role_and_a_type() -> None:
    assert len(BY_NAME) == len(TOPICS)
    assert set(STEP_TOPICS) <= set(TOPICS)
    for topic in TOPICS:
        package, kind, name = topic.type.split("/")
        assert kind == "msg" and package and name, topic
        assert topic.role in ("chain", "setpoint", "latched", "clock", "diagnostics"), topic
