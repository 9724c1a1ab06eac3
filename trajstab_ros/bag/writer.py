"""Writer of rosbag2 bag directories with MCAP storage, as rosbag2's Jazzy MCAP plugin writes.

A bag is a directory ``<name>/`` holding ``metadata.yaml`` and ``<name>_0.mcap``. The MCAP
file has profile ``ros2``; one Schema per type (encoding ``ros2msg``, the full definition text
with dependencies); one Channel per topic (message encoding ``cdr``, metadata
``offered_qos_profiles`` (YAML string) and ``topic_type_hash``); Messages with log time and
publish time in nanoseconds; a ``rosbag2`` Metadata record (``serialized_metadata``) after
opening and before closing; chunk indexes, message indexes and statistics in the summary.
Chunks are uncompressed by default (rosbag2's default); ``zstd`` and ``lz4`` are optional.
The MCAP records are written by ``mcap_writer.McapWriter`` (mcap.writer's layout, a cheaper
message path).

Durability: the pending chunk is written and the file flushed when the chunk is full
(``chunk_size``, rosbag2's 768 KiB) or ``flush_period`` wall seconds after the last flush,
and ``metadata.yaml`` is then rewritten atomically. A writer killed with SIGKILL therefore
leaves a bag whose data up to the last flush is readable (``BagReader(recover=True)``) and
whose ``metadata.yaml`` describes exactly that data. Any OS error (disk full, unwritable
directory) raises one ``BagWriteError`` naming the file and the cause; the writer is then
failed and further writes raise the same error.
"""
from __future__ import annotations

import errno
import os
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from trajstab_ros import __version__
from trajstab_ros.bag.errors import BagWriteError
from trajstab_ros.bag.mcap_writer import McapWriter
from trajstab_ros.bag.metadata import BagMetadata, FileInformation, MetadataText, TopicMetadata
from trajstab_ros.bag.msgdef import (
    MessageDefinition,
    message_definition,
    normalize_type_name,
    type_description_hash,
)
from trajstab_ros.bag.qos import OfferedQos, qos_list_to_yaml
from trajstab_ros.bag.recording import PendingChunk

#: mcap's C++ default chunk size, which rosbag2 uses.
DEFAULT_CHUNK_SIZE = 768 * 1024
METADATA_FILE = "metadata.yaml"
#: Compression option -> the MCAP chunk's compression field.
_COMPRESSIONS = {"none": "", "zstd": "zstd", "lz4": "lz4"}
#: Message record framing: opcode 1 + length 8 + channel 2 + sequence 4 + 2 times 8.
_MESSAGE_OVERHEAD = 31


@dataclass
class _Topic:
    metadata: TopicMetadata
    channel_id: int


class BagWriter:
    """Writes one rosbag2 MCAP bag directory. Use as a context manager or call ``close()``.

    ``path`` is the bag directory; it must not exist yet (as with ``ros2 bag record -o``);
    its parents are created. Times are integer nanoseconds.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "none",
        flush_period: float | None = 1.0,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        if compression not in _COMPRESSIONS:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSIONS)}, "
                             f"not {compression!r}")
        if chunk_size <= 0:
            raise ValueError("chunk_size must be positive")
        self.path = Path(path)
        self.storage_file = self.path / f"{self.path.name}_0.mcap"
        self._flush_period = flush_period
        self._custom_data = dict(custom_data or {})
        self._metadata_records: dict[str, dict[str, str]] = {}
        self._topics: dict[str, _Topic] = {}
        # Topic -> MCAP channel id while the writer is open ({} once closed or failed: the
        # one lookup a message makes is then also the open check).
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._flush_due = self._next_flush_time()
        self._error: BagWriteError | None = None
        self._closed = False
        self._stream: BinaryIO | None = None
        # What is on disk: counts and time range as of the last flush.
        self._flushed_counts: dict[str, int] = {}
        self._flushed_times: tuple[int | None, int | None] = (None, None)
        # metadata.yaml's text but for the numbers; None after a topic or custom_data change.
        self._metadata_text: MetadataText | None = None

        if self.path.exists():
            raise BagWriteError(f"cannot record to {self.path}: it already exists "
                                "(choose another output directory)")
        self._guard("create the bag directory", self.path, lambda: self.path.mkdir(parents=True))
        self._stream = self._guard("create", self.storage_file,
                                   lambda: open(self.storage_file, "xb"))  # noqa: SIM115
        # This class decides when a chunk ends, so that it can flush the file and rewrite
        # metadata.yaml right after.
        self._mcap = McapWriter(self._stream, compression=_COMPRESSIONS[compression])
        self._mcap.chunk.size_limit = chunk_size
        self._mcap.chunk.due = self._flush_due
        self._guard("write", self.storage_file, lambda: self._mcap.start(
            profile="ros2", library=f"trajstab_ros {__version__}"))
        self._guard("write", self.storage_file, lambda: self._mcap.add_metadata(
            "rosbag2", {"serialized_metadata": self.metadata().serialized()}))
        self._guard("write", self.storage_file, self._stream.flush)
        self._write_metadata_file()

    # ------------------------------------------------------------------ topics and messages
    def add_topic(
        self,
        name: str,
        type_name: str,
        offered_qos_profiles: Iterable[OfferedQos] = (),
        type_hash: str | None = None,
        definition: MessageDefinition | None = None,
    ) -> TopicMetadata:
        """Declare a topic (absolute name, ``pkg/msg/Type``). A second call is a no-op.

        The definition and type hash default to those of the installed type; raises
        MessageDefinitionError if it is not installed and no definition is given.
        """
        self._check_open()
        if name in self._topics:
            return self._topics[name].metadata
        type_name = normalize_type_name(type_name)
        if definition is None:
            definition = message_definition(type_name)
        profiles = list(offered_qos_profiles)
        if type_hash is None:
            type_hash = type_description_hash(type_name)
        schema_id = self._schema_ids.get(type_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(
                name=type_name, encoding=definition.encoding,
                data=definition.text.encode("utf-8"))
            self._schema_ids[type_name] = schema_id
        channel_id = self._mcap.register_channel(
            topic=name, message_encoding="cdr", schema_id=schema_id,
            metadata={"offered_qos_profiles": qos_list_to_yaml(profiles),
                      "topic_type_hash": type_hash})
        metadata = TopicMetadata(name=name, type=type_name, offered_qos_profiles=profiles,
                                 type_description_hash=type_hash)
        self._topics[name] = _Topic(metadata, channel_id)
        self._channel_ids[name] = channel_id
        self._metadata_text = None
        return metadata

    def write(self, topic: str, data: bytes, log_time: int,
              publish_time: int | None = None) -> None:
        """Append one serialized (CDR) message of a declared topic.

        ValueError (nothing written) if a time is outside [0, 2^64) ns.
        """
        if (self._mcap.add_message(self.channel_id(topic), log_time, data,
                                   log_time if publish_time is None else publish_time)
                or time.monotonic() >= self._flush_due):  # (at every write, not every 16th)
            self.flush()

    def channel_id(self, topic: str) -> int:
        """The MCAP channel of a declared topic; KeyError (or the closed/failed writer's
        error) otherwise."""
        try:
            return self._channel_ids[topic]
        except KeyError:
            self._check_open()
            raise KeyError(f"topic {topic} was not added to the bag") from None

    @property
    def pending_chunk(self) -> PendingChunk:
        """The chunk being filled, for a recording's per-message path
        (``recording.TopicPath``): ``add(channel_id, ...)`` (``channel_id(topic)``)
        answers True when the chunk is full or ``flush_period`` is due, and ``flush()`` is
        then the caller's to call. The same object for the writer's life."""
        return self._mcap.chunk

    def write_many(self, messages: Iterable[tuple[str, bytes, int]]) -> None:
        """``write(topic, data, log_time)`` of every (topic, data, log time), in order,
        the chunk flushed when full (not on ``flush_period``: a batch is written at once).

        KeyError / ValueError at the first undeclared topic or time outside [0, 2^64) ns
        (the messages before it are written).
        """
        self._check_open()
        channel_ids = self._channel_ids
        batch: list[tuple[int, int, bytes]] = []
        # Chunk-sized batches, so a chunk ends where a message at a time would end it.
        budget = self._mcap.chunk.size_limit - len(self._mcap.chunk.records)
        for topic, data, log_time in messages:
            channel_id = channel_ids.get(topic)
            if channel_id is None:
                self._mcap.add_messages(batch)
                raise KeyError(f"topic {topic} was not added to the bag")
            batch.append((channel_id, log_time, data))
            budget -= len(data) + _MESSAGE_OVERHEAD
            if budget <= 0:
                self._mcap.add_messages(batch)
                batch = []
                self.flush()
                budget = self._mcap.chunk.size_limit - len(self._mcap.chunk.records)
        self._mcap.add_messages(batch)

    def flush_if_due(self) -> None:
        """Flush if messages are pending for longer than ``flush_period`` (for idle timers)."""
        if self._mcap.pending and not self._closed and time.monotonic() >= self._flush_due:
            self.flush()

    def flush(self) -> None:
        """End the pending chunk, write it to disk and rewrite metadata.yaml."""
        self._check_open()
        if self._mcap.pending:
            self._guard("write", self.storage_file, self._flush_chunk)
            self._write_metadata_file()
        self._flush_due = self._mcap.chunk.due = self._next_flush_time()

    def close(self) -> None:
        """Write the last chunk, the summary and the final metadata.yaml; idempotent.

        After a write error, only metadata.yaml (describing what was flushed) is rewritten.
        """
        if self._closed:
            return
        self._closed = True
        self._channel_ids = {}
        if self._error is None:
            try:
                self._guard("write", self.storage_file, self._flush_chunk)
                for name, record in self._metadata_records.items():
                    self._guard("write", self.storage_file,
                                lambda n=name, r=record: self._mcap.add_metadata(n, r))
                self._guard("write", self.storage_file, lambda: self._mcap.add_metadata(
                    "rosbag2", {"serialized_metadata": self.metadata().serialized()}))
                self._guard("finish", self.storage_file, self._mcap.finish)
                self._guard("close", self.storage_file, self._stream.close)
            finally:
                self._write_metadata_file(raise_errors=self._error is None)
            return
        try:
            self._stream.close()
        except OSError:
            pass
        self._write_metadata_file(raise_errors=False)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def set_custom_data(self, custom_data: Mapping[str, str]) -> None:
        """Replace metadata's ``custom_data`` (string map); written at the next flush/close."""
        self._custom_data = {str(k): str(v) for k, v in custom_data.items()}
        self._metadata_text = None

    def set_metadata_record(self, name: str, metadata: Mapping[str, str]) -> None:
        """An MCAP Metadata record ``name`` (string map) to write when the bag is closed
        (before rosbag2's own); a second call with the same name replaces it."""
        self._metadata_records[str(name)] = {str(k): str(v) for k, v in metadata.items()}

    # ------------------------------------------------------------------ state
    @property
    def failed(self) -> BagWriteError | None:
        """The write error that ended this writer, or None."""
        return self._error

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())

    @property
    def message_counts(self) -> dict[str, int]:
        return {name: self._mcap.message_count(t.channel_id)
                for name, t in self._topics.items()}

    @property
    def topics(self) -> list[TopicMetadata]:
        return [t.metadata for t in self._topics.values()]

    def metadata(self, flushed_only: bool = False) -> BagMetadata:
        """The bag's metadata: all messages written, or only those flushed to disk."""
        counts = self._flushed_counts if flushed_only else self.message_counts
        start, end = (self._flushed_times if flushed_only
                      else self._mcap.time_range() or (None, None))
        start_ns = start or 0
        duration_ns = (end - start) if (start is not None and end is not None) else 0
        total = sum(counts.values())
        relative = self.storage_file.name
        return BagMetadata(
            relative_file_paths=[relative],
            topics=self.topics,
            message_counts={name: counts.get(name, 0) for name in self._topics},
            starting_time_ns=start_ns,
            duration_ns=duration_ns,
            files=[FileInformation(relative, start_ns, duration_ns, total)],
            custom_data=self._custom_data,
        )

    # ------------------------------------------------------------------ internals
    def _flush_chunk(self) -> None:
        self._mcap.end_chunk()
        self._stream.flush()
        self._flushed_counts = self.message_counts
        self._flushed_times = self._mcap.time_range() or (None, None)

    def _next_flush_time(self) -> float:
        """The monotonic time at which pending messages are due to be flushed."""
        return (float("inf") if self._flush_period is None
                else time.monotonic() + self._flush_period)

    def _write_metadata_file(self, raise_errors: bool = True) -> None:
        """Atomically replace metadata.yaml with the metadata of the flushed data."""
        target = self.path / METADATA_FILE
        temporary = self.path / f".{METADATA_FILE}.tmp"

        metadata = self.metadata(flushed_only=True)
        if self._metadata_text is None:
            self._metadata_text = MetadataText(metadata)

        def replace() -> None:
            temporary.write_text(self._metadata_text.render(metadata), encoding="utf-8")
            os.replace(temporary, target)

        try:
            self._guard("write", target, replace)
        except BagWriteError:
            if raise_errors:
                raise

    def _check_open(self) -> None:
        if self._error is not None:
            raise self._error
        if self._closed:
            raise BagWriteError(f"bag {self.path} is closed")

    def _guard(self, action: str, path: Path, operation):
        """Run an I/O operation; an OSError fails the writer with one clear BagWriteError."""
        try:
            return operation()
        except OSError as exc:
            reason = exc.strerror or str(exc)
            if exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
                reason += " (disk full or file size limit)"
            error = BagWriteError(f"cannot {action} {path}: {reason}")
            if self._error is None:
                self._error = error
                self._channel_ids = {}
            raise error from None
