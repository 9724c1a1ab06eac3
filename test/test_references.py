"""Every module reference in the package's docstrings and the docs resolves: a dotted
``trajstab_ros.…`` name, a backticked ``core.…`` / ``nodes.…`` / ... path (relative to the
package) and a backticked ``….py`` file name each name something that exists."""
from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("app", "bag", "bench", "contract", "core", "nodes")
DOTTED = re.compile(r"\btrajstab_ros(?:\.[A-Za-z_]\w*)+")
BACKTICKED = re.compile(r"``?([^`\s]+?)``?")
RELATIVE = re.compile(rf"(?:{'|'.join(SUBPACKAGES)})(?:\.[A-Za-z_]\w*)+")
FILE = re.compile(r"[\w./-]+\.py")


def docstrings(path: Path) -> list[str]:
    """The module's, every class's and every function's docstring."""
    tree = ast.parse(path.read_text(), str(path))
    nodes = [tree, *(node for node in ast.walk(tree) if isinstance(
        node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)))]
    return [text for node in nodes if (text := ast.get_docstring(node))]


def texts() -> dict[str, list[str]]:
    """Source name -> the texts to check: docstrings of the package, launch files and
    tests; README.md and docs/*.md whole."""
    found = {}
    for folder in ("trajstab_ros", "launch", "test"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            found[str(path.relative_to(ROOT))] = docstrings(path)
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        found[str(path.relative_to(ROOT))] = [path.read_text()]
    return found


def resolves(dotted: str) -> bool:
    """``dotted`` is a module, or an attribute (chain) of the longest module prefix."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            target = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for name in parts[cut:]:
            fields = getattr(target, "__dataclass_fields__", {})
            if name in fields and not hasattr(target, name):
                return name == parts[-1]  # a dataclass field without a default
            if not hasattr(target, name):
                return False
            target = getattr(target, name)
        return True
    return False


def references(text: str) -> tuple[set[str], set[str]]:
    """(dotted names to import, file names) that ``text`` mentions."""
    names = set(DOTTED.findall(text))
    files = set()
    for token in BACKTICKED.findall(text):
        token = token.rstrip(".,;:)")
        if RELATIVE.fullmatch(token):
            names.add(f"trajstab_ros.{token}")
        elif FILE.fullmatch(token.split(":")[0]) and "*" not in token:
            files.add(token.split(":")[0])
    return names, files


def file_exists(name: str) -> bool:
    """``name`` relative to the repository, the package, launch/ or test/."""
    return any((base / name).is_file()
               for base in (ROOT, ROOT / "trajstab_ros", ROOT / "launch", ROOT / "test"))


SOURCES = texts()


@pytest.mark.parametrize("source", sorted(SOURCES))
def test_every_module_reference_resolves(source: str) -> None:
    broken = []
    for text in SOURCES[source]:
        names, files = references(text)
        broken += [name for name in sorted(names) if not resolves(name)]
        broken += [name for name in sorted(files) if not file_exists(name)]
    assert not broken, f"{source}: no such module, attribute or file: {broken}"


def test_the_check_finds_a_stale_reference() -> None:
    names, files = references("from ``core.parameters``; see ``nodes/qos.py`` and "
                              "trajstab_ros.core.schema.PLANT")
    assert names == {"trajstab_ros.core.parameters", "trajstab_ros.core.schema.PLANT"}
    assert [resolves(name) for name in sorted(names)] == [False, True]
    assert files == {"nodes/qos.py"} and not file_exists("nodes/qos.py")
