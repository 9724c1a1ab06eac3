"""Message definitions and type hashes of installed ROS 2 types, as rosbag2 stores them.

rosbag2 (``LocalMessageDefinitionSource``) puts into each MCAP Schema the full definition of
the type: the root ``.msg`` text verbatim, then for every dependency not yet seen (sorted,
depth first) a line of 80 ``=``, a line ``MSG: pkg/Type`` and that type's ``.msg`` text.
Dependencies are the field types found by a regular expression on the raw text; a type
without a ``.msg`` falls back to ``.idl`` (``IDL: pkg/msg/Type`` sections). The result is
what ``mcap_ros2``, rosbags and Foxglove parse.

Files are looked up in ``<share>/<pkg>/msg/`` where ``<share>`` comes from the ament index
(``AMENT_PREFIX_PATH``), else from the prefix the Python message package is installed in
(pip wheels and virtualenvs install messages without setting ``AMENT_PREFIX_PATH``).
"""
from __future__ import annotations

import importlib.util
import json
import re
import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from trajstab_ros.bag.errors import MessageDefinitionError

#: The separator line of rosbag2's concatenated definitions.
SEPARATOR = "=" * 80

_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r"(?:^|\n)#include\s+(?:\"|<)([a-zA-Z0-9_/]+)\.idl(?:\"|>)")
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string"})
_ROS_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_NO_NAMESPACE = re.compile(rf"^({_ROS_NAME})/({_ROS_NAME})$")
_WITH_NAMESPACE = re.compile(rf"^({_ROS_NAME})/({_ROS_NAME})/({_ROS_NAME})$")
_MAX_DEPTH = 50


@dataclass(frozen=True)
class MessageDefinition:
    """A schema for MCAP: ``encoding`` is ``ros2msg``, ``ros2idl`` or ``unknown`` (empty)."""

    type_name: str
    encoding: str
    text: str


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, namespace, Type)."""
    match = _WITH_NAMESPACE.match(type_name)
    if match:
        return match.group(1), match.group(2), match.group(3)
    match = _NO_NAMESPACE.match(type_name)
    if match:
        return match.group(1), "msg", match.group(2)
    raise MessageDefinitionError(
        f"message type name '{type_name}' is not of the form pkg/msg/Type")


def normalize_type_name(type_name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type`` (the ROS 2 form used in bags)."""
    package, namespace, name = split_type_name(type_name)
    return f"{package}/{namespace}/{name}"


@cache
def package_share_directory(package: str) -> Path | None:
    """The ``share/<package>`` directory of an installed package, or None."""
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
        try:
            return Path(get_package_share_directory(package))
        except (PackageNotFoundError, OSError, ValueError):
            pass
    except ImportError:
        pass
    candidates: list[Path] = []
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        # <prefix>/lib/pythonX.Y/site-packages/<package>/__init__.py -> <prefix>
        candidates.append(Path(spec.origin).resolve().parents[4] / "share" / package)
    candidates.append(Path(sys.prefix) / "share" / package)
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    return None


def _definition_file(type_name: str, extension: str) -> Path | None:
    package, namespace, name = split_type_name(type_name)
    share = package_share_directory(package)
    if share is None:
        return None
    path = share / namespace / f"{name}{extension}"
    return path if path.is_file() else None


def _msg_dependencies(text: str, package: str) -> set[str]:
    dependencies = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        dependencies.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return dependencies


def _build(root: str, extension: str) -> str:
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise MessageDefinitionError(f"definition of {root} nests too deeply")
        path = _definition_file(type_name, extension)
        if path is None:
            raise FileNotFoundError(type_name)
        text = path.read_text(encoding="utf-8")
        if extension == ".msg":
            dependencies = _msg_dependencies(text, split_type_name(type_name)[0])
        else:
            dependencies = set(_IDL_INCLUDE.findall(text))
        result = text
        for dependency in sorted(dependencies):
            if dependency in seen:
                continue
            seen.add(dependency)
            label = "MSG" if extension == ".msg" else "IDL"
            result += f"\n{SEPARATOR}\n{label}: {dependency}\n" + append(dependency, depth - 1)
        return result

    if extension == ".msg":
        return append(root, _MAX_DEPTH)
    return f"{SEPARATOR}\nIDL: {root}\n" + append(root, _MAX_DEPTH)


@cache
def message_definition(type_name: str) -> MessageDefinition:
    """The full definition text of an installed type, as rosbag2 writes it into the Schema.

    Raises MessageDefinitionError if the type's name is malformed or neither its .msg nor its
    .idl files (or those of a dependency) are installed.
    """
    split_type_name(type_name)  # validates the name
    try:
        return MessageDefinition(type_name, "ros2msg", _build(type_name, ".msg"))
    except FileNotFoundError:
        pass
    try:
        return MessageDefinition(type_name, "ros2idl", _build(type_name, ".idl"))
    except FileNotFoundError as missing:
        raise MessageDefinitionError(
            f"no .msg or .idl definition installed for {missing} "
            f"(needed by {type_name})") from None


@cache
def type_description_hash(type_name: str) -> str:
    """The type's RIHS01 hash from its installed ``.json`` type description; "" if unknown."""
    try:
        path = _definition_file(type_name, ".json")
    except MessageDefinitionError:
        return ""
    if path is None:
        return ""
    try:
        hashes = json.loads(path.read_text(encoding="utf-8")).get("type_hashes", [])
    except (OSError, ValueError):
        return ""
    full_name = normalize_type_name(type_name)
    for entry in hashes:
        if entry.get("type_name") == full_name:
            return str(entry.get("hash_string", ""))
    return ""
