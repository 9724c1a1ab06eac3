"""The layers of docs/ARCHITECTURE.md hold: each sub-package imports only those below it,
and the ROS-free ones import no rclpy (found by reading every module's imports)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "trajstab_ros"

# Sub-package -> the sub-packages it may import (its own always).
MAY_IMPORT = {
    "core": set(),
    "bag": set(),
    "contract": {"core", "bag"},
    "nodes": {"core", "bag", "contract"},
    "app": {"core", "bag", "contract", "nodes"},
    "bench": {"core", "bag", "contract", "nodes", "app"},
}
# Modules that must not import rclpy (or a message package through it).
ROS_FREE = ("core", "bag", "contract/topics.py", "contract/codec.py",
            "contract/run_record.py", "app/analysis.py",
            "app/processes.py")


def imports(path: Path) -> set[str]:
    """Absolute module names imported anywhere in ``path``."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module)
    return found


def test_the_package_top_level_holds_only_the_sub_packages() -> None:
    modules = {path.name for path in PACKAGE.glob("*.py")}
    packages = {path.parent.name for path in PACKAGE.glob("*/__init__.py")}
    assert modules == {"__init__.py"}
    assert packages == set(MAY_IMPORT)


@pytest.mark.parametrize("layer", sorted(MAY_IMPORT))
def test_a_layer_imports_only_the_layers_below(layer: str) -> None:
    wrong = []
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        for name in imports(path):
            parts = name.split(".")
            if parts[0] == "trajstab_ros" and len(parts) > 1 and parts[1] != layer \
                    and parts[1] in MAY_IMPORT and parts[1] not in MAY_IMPORT[layer]:
                wrong.append(f"{path.relative_to(PACKAGE)} imports {name}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("where", ROS_FREE)
def test_ros_free_modules_import_no_rclpy(where: str) -> None:
    target = PACKAGE / where
    paths = sorted(target.rglob("*.py")) if target.is_dir() else [target]
    wrong = [f"{path.relative_to(PACKAGE)} imports {name}" for path in paths
             for name in imports(path)
             if name.split(".")[0] in ("rclpy", "rosidl_runtime_py")
             or name.split(".")[0].endswith("_msgs")]
    assert not wrong, "\n".join(wrong)
