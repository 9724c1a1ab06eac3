"""rosbag2 bag metadata (``metadata.yaml``, format version 9 = Jazzy), ROS-free.

The layout and key order are those of rosbag2's ``YAML::convert<BagMetadata>``: times in
nanoseconds as ``{nanoseconds: N}`` / ``{nanoseconds_since_epoch: N}``, QoS profiles as a
sequence (see ``qos``), ``custom_data`` a string map (``~`` when empty). Reading accepts
versions 1..9 (older ones store QoS profiles as a YAML string and lack later fields).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import yaml

from trajstab_ros.bag.qos import OfferedQos, qos_list_from_yaml

#: The metadata format version rosbag2 writes on Jazzy.
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
TOP_KEY = "rosbag2_bagfile_information"


@dataclass
class TopicMetadata:
    """One topic of the bag: absolute name, ``pkg/msg/Type``, offered QoS, type hash."""

    name: str
    type: str
    serialization_format: str = "cdr"
    offered_qos_profiles: list[OfferedQos] = field(default_factory=list)
    type_description_hash: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type,
            "serialization_format": self.serialization_format,
            "offered_qos_profiles": [p.to_dict() for p in self.offered_qos_profiles],
            "type_description_hash": self.type_description_hash,
        }


@dataclass
class FileInformation:
    """One storage file of the bag and the messages it holds (times in ns)."""

    path: str
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "starting_time": {"nanoseconds_since_epoch": self.starting_time_ns},
            "duration": {"nanoseconds": self.duration_ns},
            "message_count": self.message_count,
        }


@dataclass
class BagMetadata:
    """The content of ``metadata.yaml`` (times in ns; counts per topic name)."""

    relative_file_paths: list[str]
    topics: list[TopicMetadata] = field(default_factory=list)
    message_counts: dict[str, int] = field(default_factory=dict)
    starting_time_ns: int = 0
    duration_ns: int = 0
    files: list[FileInformation] = field(default_factory=list)
    storage_identifier: str = "mcap"
    compression_format: str = ""
    compression_mode: str = ""
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str = ROS_DISTRO
    version: int = METADATA_VERSION

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())

    def to_dict(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping in rosbag2's key order."""
        return {
            "version": self.version,
            "storage_identifier": self.storage_identifier,
            "duration": {"nanoseconds": self.duration_ns},
            "starting_time": {"nanoseconds_since_epoch": self.starting_time_ns},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {"topic_metadata": topic.to_dict(),
                 "message_count": self.message_counts.get(topic.name, 0)}
                for topic in self.topics
            ],
            "compression_format": self.compression_format,
            "compression_mode": self.compression_mode,
            "relative_file_paths": list(self.relative_file_paths),
            "files": [f.to_dict() for f in self.files],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": self.ros_distro,
        }

    def to_yaml(self) -> str:
        """The text of ``metadata.yaml``."""
        return _dump({TOP_KEY: self.to_dict()})

    def serialized(self) -> str:
        """The MCAP ``rosbag2`` metadata record's ``serialized_metadata`` value."""
        return _dump(self.to_dict()).rstrip("\n")

    @classmethod
    def from_yaml(cls, text: str) -> BagMetadata:
        """Parse ``metadata.yaml`` text; ValueError naming the problem if it is not one."""
        try:
            document = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ValueError(f"not valid YAML ({_first_line(exc)})") from None
        if not isinstance(document, Mapping) or not isinstance(document.get(TOP_KEY), Mapping):
            raise ValueError(f"no '{TOP_KEY}' mapping")
        return cls.from_dict(document[TOP_KEY])

    @classmethod
    def from_dict(cls, info: Mapping[str, Any]) -> BagMetadata:
        try:
            version = int(info.get("version", 1))
            topics: list[TopicMetadata] = []
            counts: dict[str, int] = {}
            for entry in info.get("topics_with_message_count") or []:
                meta = entry["topic_metadata"]
                topic = TopicMetadata(
                    name=str(meta["name"]),
                    type=str(meta["type"]),
                    serialization_format=str(meta.get("serialization_format", "cdr")),
                    offered_qos_profiles=qos_list_from_yaml(meta.get("offered_qos_profiles")),
                    type_description_hash=str(meta.get("type_description_hash") or ""),
                )
                topics.append(topic)
                counts[topic.name] = int(entry.get("message_count", 0))
            files = [
                FileInformation(
                    path=str(f["path"]),
                    starting_time_ns=int(f["starting_time"]["nanoseconds_since_epoch"]),
                    duration_ns=int(f["duration"]["nanoseconds"]),
                    message_count=int(f["message_count"]),
                )
                for f in info.get("files") or []
            ]
            return cls(
                relative_file_paths=[str(p) for p in info.get("relative_file_paths") or []],
                topics=topics,
                message_counts=counts,
                starting_time_ns=int(info["starting_time"]["nanoseconds_since_epoch"]),
                duration_ns=int(info["duration"]["nanoseconds"]),
                files=files,
                storage_identifier=str(info.get("storage_identifier", "sqlite3")),
                compression_format=str(info.get("compression_format") or ""),
                compression_mode=str(info.get("compression_mode") or ""),
                custom_data={str(k): str(v) for k, v in (info.get("custom_data") or {}).items()},
                ros_distro=str(info.get("ros_distro") or ""),
                version=version,
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"malformed rosbag2 metadata ({type(exc).__name__}: {exc})") from None


class MetadataText:
    """``to_yaml`` of metadata that differs from ``shape``'s only in its counts and times.

    metadata.yaml is rewritten after every flushed chunk (``BagWriter``), and emitting it
    takes ~1.3 ms for the contract's topics, a chunk of a full-speed recording ~0.1 s.
    Between two flushes only the numbers change: the document is emitted once, by
    ``to_yaml`` itself, with a marker in place of each of them, and ``render`` joins the
    pieces with the numbers (YAML writes an int as ``str(int)``, in the marker's place).
    ``render`` of metadata with other topics or files, or ``shape`` whose text holds a
    marker already, falls back to ``to_yaml``.
    """

    _MARKER = "trajstab_metadata_number_{}_"

    def __init__(self, shape: BagMetadata) -> None:
        self._topics = [topic.name for topic in shape.topics]
        self._files = [f.path for f in shape.files]
        marked = shape.to_dict()  # a new document: its numbers are replaced here
        count = 0

        def marker() -> str:
            nonlocal count
            count += 1
            return self._MARKER.format(count - 1)

        # The numbers in _numbers' order.
        marked["duration"]["nanoseconds"] = marker()
        marked["starting_time"]["nanoseconds_since_epoch"] = marker()
        marked["message_count"] = marker()
        for entry in marked["topics_with_message_count"]:
            entry["message_count"] = marker()
        for entry in marked["files"]:
            entry["starting_time"]["nanoseconds_since_epoch"] = marker()
            entry["duration"]["nanoseconds"] = marker()
            entry["message_count"] = marker()
        text = _dump({TOP_KEY: marked})
        self._pieces: list[str] | None = []
        for index in range(count):
            before, found, text = text.partition(self._MARKER.format(index))
            if not found or self._MARKER.format(index) in text:
                self._pieces = None  # a marker in the shape's own text: no template
                break
            self._pieces.append(before)
        if self._pieces is not None:
            self._pieces.append(text)

    @staticmethod
    def _numbers(metadata: BagMetadata) -> list[int]:
        numbers = [metadata.duration_ns, metadata.starting_time_ns, metadata.message_count]
        numbers += [metadata.message_counts.get(topic.name, 0) for topic in metadata.topics]
        for f in metadata.files:
            numbers += (f.starting_time_ns, f.duration_ns, f.message_count)
        return numbers

    def render(self, metadata: BagMetadata) -> str:
        """``metadata.to_yaml()``, for metadata with ``shape``'s topics, files, custom data
        and format fields."""
        pieces = self._pieces
        if (pieces is None or [topic.name for topic in metadata.topics] != self._topics
                or [f.path for f in metadata.files] != self._files):
            return metadata.to_yaml()
        parts = [pieces[0]]
        for number, piece in zip(self._numbers(metadata), pieces[1:], strict=True):
            parts += (str(int(number)), piece)
        return "".join(parts)


#: libyaml's emitter when PyYAML has it: metadata.yaml is rewritten at every chunk flush and
#: the pure-Python emitter takes ~8 ms for the contract's 12 topics (libyaml: ~1.4 ms).
_BaseDumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


class _Dumper(_BaseDumper):
    """Block style, ``~`` for null, ``""`` for the empty string, as yaml-cpp (rosbag2) writes.

    yaml-cpp indents a sequence under its key; the pure-Python emitter does so through
    ``increase_indent``, libyaml cannot (its sequences start at the key's column). Both are
    the same YAML to every parser (yaml-cpp, PyYAML, rosbags).
    """

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


_Dumper.add_representer(type(None), lambda dumper, _: dumper.represent_scalar(
    "tag:yaml.org,2002:null", "~"))
_Dumper.add_representer(str, lambda dumper, data: dumper.represent_scalar(
    "tag:yaml.org,2002:str", data, style='"' if data == "" else None))


def _dump(document: Any) -> str:
    return yaml.dump(document, Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=1 << 16)


def _first_line(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
