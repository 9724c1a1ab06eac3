"""Reader of rosbag2 MCAP bags: a bag directory (through metadata.yaml) or a bare .mcap file.

A complete MCAP file is read through its summary (channels, schemas, statistics, chunk
indexes) and messages come in log-time order. When its chunks follow each other in time (as
every recording does: log time only grows), the chunks are read in file order and their
message records unpacked directly (~3x faster than mcap's reader, which merges chunks
through a heap and builds a record object per message); any other file goes through
mcap's ``SeekingReader``. A file without footer (a recording that was
killed, an incomplete copy) is *truncated*: by default that raises BagTruncatedError; with
``recover=True`` the file is scanned record by record (mcap's non-seeking reader) and every
complete message before the damage is returned, sorted by log time.
"""
from __future__ import annotations

import heapq
import io
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from itertools import pairwise
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, ChunkIndex, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from trajstab_ros.bag.errors import (
    BagCorruptError,
    BagEmptyError,
    BagNotFoundError,
    BagTruncatedError,
    NotABagError,
)
from trajstab_ros.bag.metadata import BagMetadata
from trajstab_ros.bag.qos import OfferedQos, qos_list_from_yaml
from trajstab_ros.bag.writer import METADATA_FILE

MCAP_MAGIC = b"\x89MCAP0\r\n"
try:
    from zstandard import ZstdError
except ImportError:  # zstd chunks then fail with McapError (unsupported compression)
    ZstdError = McapError

#: Decoding errors of a damaged file, as raised by the mcap library and its decompressors
#: (lz4 raises RuntimeError).
_DAMAGE = (McapError, ZstdError, struct.error, ValueError, EOFError, KeyError, IndexError,
           RuntimeError, MemoryError, OverflowError, UnicodeDecodeError)
#: A record longer than this is taken as garbage, not allocated.
_RECORD_SIZE_LIMIT = 1 << 30
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, length of the fields that follow
_CHUNK_FIELDS = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, len(compression)
_MESSAGE_FIELDS = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


@dataclass(frozen=True)
class BagMessage:
    """One serialized message: topic, ``pkg/msg/Type``, CDR bytes, times in ns."""

    topic: str
    type: str
    data: bytes
    log_time: int
    publish_time: int


@dataclass
class TopicSummary:
    """A topic of the bag as stored in its MCAP channel and schema."""

    name: str
    type: str
    message_count: int = 0
    serialization_format: str = "cdr"
    offered_qos_profiles: list[OfferedQos] = field(default_factory=list)
    type_description_hash: str = ""
    schema_encoding: str = ""
    definition: str = ""


@dataclass
class _FileIndex:
    path: Path
    complete: bool
    topics: dict[str, TopicSummary]
    message_count: int
    start_ns: int | None
    end_ns: int | None
    problem: str = ""
    channels: dict[int, Channel] = field(default_factory=dict)
    #: Chunk indexes in file order when the chunks follow each other in log time, else None.
    sequential_chunks: list[ChunkIndex] | None = None


class BagReader:
    """Opens a bag for reading; raises a BagError subclass naming the problem.

    Attributes: ``path``, ``files`` (the .mcap files), ``metadata`` (from metadata.yaml, or
    None for a bare file), ``topics`` (name -> TopicSummary, counts as readable),
    ``message_count``, ``start_ns``/``end_ns`` (log times), ``truncated`` and ``problems``.
    """

    def __init__(self, path: str | os.PathLike[str], *, recover: bool = False) -> None:
        self.path = Path(path)
        self.recover = recover
        self.metadata: BagMetadata | None = None
        self.files = self._resolve_files()
        self._indexes = [self._index(f) for f in self.files]
        self.truncated = any(not index.complete for index in self._indexes)
        self.problems = [index.problem for index in self._indexes if index.problem]
        self.topics: dict[str, TopicSummary] = {}
        for index in self._indexes:  # counts summed over files
            for name, topic in index.topics.items():
                if name not in self.topics:
                    self.topics[name] = replace(topic, message_count=0)
                self.topics[name].message_count += topic.message_count
        self.message_count = sum(index.message_count for index in self._indexes)
        starts = [i.start_ns for i in self._indexes if i.start_ns is not None]
        ends = [i.end_ns for i in self._indexes if i.end_ns is not None]
        self.start_ns = min(starts) if starts else None
        self.end_ns = max(ends) if ends else None
        if self.metadata is not None:  # QoS and hashes as recorded in metadata.yaml win
            for recorded in self.metadata.topics:
                topic = self.topics.get(recorded.name)
                if topic is not None:
                    topic.offered_qos_profiles = (recorded.offered_qos_profiles
                                                  or topic.offered_qos_profiles)
                    topic.type_description_hash = (recorded.type_description_hash
                                                   or topic.type_description_hash)

    @property
    def duration_ns(self) -> int:
        if self.start_ns is None or self.end_ns is None:
            return 0
        return self.end_ns - self.start_ns

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Every readable message of the selected topics (default all), in log-time order.

        Ties keep file order. Raises BagCorruptError if a chunk of a complete file is damaged.
        """
        selected = None if topics is None else set(topics)
        streams = [self._file_messages(index, selected) for index in self._indexes]
        if len(streams) == 1:
            yield from streams[0]
        else:
            yield from heapq.merge(*streams, key=lambda m: m.log_time)

    def metadata_records(self) -> dict[str, dict[str, str]]:
        """The MCAP Metadata records of the bag's files, by name (a later file's record of
        the same name wins), rosbag2's own included. A truncated file is scanned; a
        record that cannot be decoded is left out."""
        records: dict[str, dict[str, str]] = {}
        for index in self._indexes:
            try:
                if index.complete:
                    with index.path.open("rb") as stream:
                        reader = SeekingReader(stream, record_size_limit=_RECORD_SIZE_LIMIT)
                        for record in reader.iter_metadata():
                            records[record.name] = dict(record.metadata)
                else:
                    for record in self._scan(index.path, []):
                        if isinstance(record, Metadata):
                            records[record.name] = dict(record.metadata)
            except (OSError, *_DAMAGE):
                continue
        return records

    # ------------------------------------------------------------------ opening
    def _resolve_files(self) -> list[Path]:
        path = self.path
        if not path.exists():
            raise BagNotFoundError(f"bag not found: {path}")
        if path.is_file() and path.name == METADATA_FILE:
            path = self.path = path.parent
        if path.is_file():
            return [path]
        metadata_path = path / METADATA_FILE
        if metadata_path.is_file():
            try:
                text = metadata_path.read_text(encoding="utf-8")
                self.metadata = BagMetadata.from_yaml(text)
            except (OSError, UnicodeDecodeError, ValueError) as exc:
                raise NotABagError(f"{metadata_path}: not rosbag2 metadata: {exc}") from None
            if self.metadata.storage_identifier != "mcap":
                raise NotABagError(
                    f"{path}: storage '{self.metadata.storage_identifier}' is not supported "
                    "(only MCAP bags: record with -s mcap)")
            if self.metadata.compression_mode:
                raise NotABagError(
                    f"{path}: rosbag2 {self.metadata.compression_mode} compression "
                    f"({self.metadata.compression_format}) is not supported")
            files = [path / relative for relative in self.metadata.relative_file_paths]
            if not files:
                raise BagEmptyError(f"{path}: metadata.yaml lists no storage file")
            for file in files:
                if not file.is_file():
                    raise BagNotFoundError(f"{path}: storage file {file.name} listed in "
                                           "metadata.yaml is missing")
            return files
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise NotABagError(f"{path}: not a bag (no metadata.yaml and no .mcap file)")
        return files

    def _index(self, path: Path) -> _FileIndex:
        try:
            size = path.stat().st_size
            with path.open("rb") as stream:
                head = stream.read(len(MCAP_MAGIC))
                if size == 0:
                    raise BagEmptyError(f"{path}: empty file (0 bytes)")
                if head != MCAP_MAGIC:
                    raise NotABagError(f"{path}: not an MCAP file (bad magic bytes)")
                index = self._index_from_summary(path, stream, size)
        except OSError as exc:
            raise BagNotFoundError(f"cannot read {path}: {exc.strerror or exc}") from None
        if index is None:
            index = self._index_by_scan(path)
        return index

    def _index_from_summary(self, path: Path, stream: io.BufferedReader,
                            size: int) -> _FileIndex | None:
        """Index a complete file from its summary; None if it has no (usable) footer."""
        if size < 2 * len(MCAP_MAGIC) + 30:
            return None
        stream.seek(-len(MCAP_MAGIC), io.SEEK_END)
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            return None
        try:
            stream.seek(0)
            summary = SeekingReader(stream, record_size_limit=_RECORD_SIZE_LIMIT).get_summary()
        except _DAMAGE:
            return None
        if summary is None or summary.statistics is None:
            return None
        stats = summary.statistics
        topics = {}
        for channel_id, channel in summary.channels.items():
            topic = _topic_from_records(channel, summary.schemas.get(channel.schema_id))
            topic.message_count = stats.channel_message_counts.get(channel_id, 0)
            topics[channel.topic] = topic
        count = stats.message_count
        return _FileIndex(path, True, topics, count,
                          stats.message_start_time if count else None,
                          stats.message_end_time if count else None,
                          channels=dict(summary.channels),
                          sequential_chunks=_sequential_chunks(summary.chunk_indexes, count))

    def _index_by_scan(self, path: Path) -> _FileIndex:
        """Index a file without summary by reading it record by record."""
        topics: dict[str, TopicSummary] = {}
        channels: dict[int, TopicSummary] = {}
        start = end = None
        count = 0
        problems: list[_Damage] = []
        for record in self._scan(path, problems):
            if isinstance(record, tuple):
                channel, schema = record
                channels[channel.id] = topics.setdefault(
                    channel.topic, _topic_from_records(channel, schema))
            elif isinstance(record, Message):
                topic = channels.get(record.channel_id)
                if topic is None:
                    continue
                topic.message_count += 1
                count += 1
                start = record.log_time if start is None else min(start, record.log_time)
                end = record.log_time if end is None else max(end, record.log_time)
        problem = problems[0].text if problems else ""
        if problem and not self.recover:
            if problems[0].truncation:
                raise BagTruncatedError(
                    f"{path}: truncated: {problem}; {count} complete messages before that "
                    "(a killed recording? read them with recover)", readable_messages=count)
            raise BagCorruptError(f"{path}: corrupt: {problem}; {count} complete messages "
                                  "before that (read them with recover)")
        return _FileIndex(path, not problem, topics, count, start, end, problem)

    def _scan(self, path: Path, problems: list[_Damage]) -> Iterator[object]:
        """Yield (Channel, Schema) pairs and Messages of a file in file order.

        Stops at the first damaged record or at the end of a file without footer;
        ``problems`` then receives one description of what is wrong.
        """
        schemas: dict[int, Schema] = {}
        saw_footer = False
        size = path.stat().st_size
        with path.open("rb") as stream:
            reader = StreamReader(stream, emit_chunks=True, record_size_limit=_RECORD_SIZE_LIMIT)
            records = reader.records
            while True:
                record_start = stream.tell()
                try:
                    record = next(records)
                except StopIteration:
                    break
                except _DAMAGE as exc:
                    if record_start >= size:
                        problems.append(_Damage(True, f"file ends after {size} bytes without "
                                                "footer (the writer did not finish)"))
                    else:
                        problems.append(_describe(exc, record_start))
                    return
                if isinstance(record, Footer):
                    saw_footer = True
                inner = [record]
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except _DAMAGE as exc:
                        problems.append(_Damage(False, "damaged chunk at byte "
                                                f"{record_start}: {_describe(exc, None).text}"))
                        return
                for item in inner:
                    if isinstance(item, Schema):
                        schemas[item.id] = item
                    elif isinstance(item, Channel):
                        yield (item, schemas.get(item.schema_id))
                    elif isinstance(item, Message | Metadata):
                        yield item
        if not saw_footer:
            problems.append(_Damage(True, "file ends without footer"))

    # ------------------------------------------------------------------ messages
    def _file_messages(self, index: _FileIndex,
                       selected: set[str] | None) -> Iterator[BagMessage]:
        if index.complete:
            yield from self._summary_messages(index, selected)
            return
        channels: dict[int, Channel] = {}
        collected: list[BagMessage] = []
        for record in self._scan(index.path, []):
            if isinstance(record, tuple):
                channels[record[0].id] = record[0]
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None or (selected is not None and channel.topic not in selected):
                    continue
                collected.append(BagMessage(channel.topic, index.topics[channel.topic].type,
                                            record.data, record.log_time, record.publish_time))
        collected.sort(key=lambda m: m.log_time)
        yield from collected

    def _summary_messages(self, index: _FileIndex,
                          selected: set[str] | None) -> Iterator[BagMessage]:
        topics = None if selected is None else [t for t in index.topics if t in selected]
        if topics is not None and not topics:
            return
        if index.sequential_chunks is not None:
            yield from self._chunk_messages(index, selected)
            return
        try:
            with index.path.open("rb") as stream:
                reader = SeekingReader(stream, validate_crcs=True,
                                       record_size_limit=_RECORD_SIZE_LIMIT)
                for _, channel, message in reader.iter_messages(topics=topics,
                                                                log_time_order=True):
                    yield BagMessage(channel.topic, index.topics[channel.topic].type,
                                     message.data, message.log_time, message.publish_time)
        except _DAMAGE as exc:
            raise BagCorruptError(
                f"{index.path}: corrupt data: {_describe(exc, None).text}") from None


    def _chunk_messages(self, index: _FileIndex,
                        selected: set[str] | None) -> Iterator[BagMessage]:
        """The messages of a file whose chunks follow each other in time: chunk by chunk,
        each sorted by log time (stable: ties keep file order)."""
        wanted = {channel_id: (channel.topic, index.topics[channel.topic].type)
                  for channel_id, channel in index.channels.items()
                  if selected is None or channel.topic in selected}
        try:
            with index.path.open("rb") as stream:
                for chunk_index in index.sequential_chunks:
                    stream.seek(chunk_index.chunk_start_offset)
                    record = stream.read(chunk_index.chunk_length)
                    messages = list(_unpack_messages(_chunk_records(record), wanted))
                    if any(a.log_time > b.log_time for a, b in pairwise(messages)):
                        messages.sort(key=lambda m: m.log_time)
                    yield from messages
        except _DAMAGE as exc:
            raise BagCorruptError(
                f"{index.path}: corrupt data: {_describe(exc, None).text}") from None


def _sequential_chunks(chunk_indexes: list[ChunkIndex],
                       message_count: int) -> list[ChunkIndex] | None:
    """The chunk indexes in file order if each chunk starts no earlier than the previous
    one ends (in log time), and they are uncompressed or zstd/lz4; else None."""
    if message_count and not chunk_indexes:
        return None  # messages outside chunks: mcap's reader handles those
    ordered = sorted(chunk_indexes, key=lambda c: c.chunk_start_offset)
    if any(c.compression not in ("", "zstd", "lz4") for c in ordered):
        return None
    if any(b.message_start_time < a.message_end_time for a, b in pairwise(ordered)):
        return None
    return ordered


def _chunk_records(record: bytes) -> memoryview:
    """The (decompressed, CRC-checked) records of a serialized Chunk record."""
    opcode, _ = _RECORD_HEADER.unpack_from(record, 0)
    if opcode != Opcode.CHUNK:
        raise McapError(f"the chunk index points at a record of opcode {opcode:#x}")
    _, _, size, crc, name_length = _CHUNK_FIELDS.unpack_from(record, 9)
    offset = 9 + _CHUNK_FIELDS.size
    compression = bytes(record[offset:offset + name_length]).decode("utf-8")
    offset += name_length
    (data_length,) = struct.unpack_from("<Q", record, offset)
    data = record[offset + 8:offset + 8 + data_length]
    if len(data) != data_length:
        raise EndOfFile()
    if compression == "zstd":
        import zstandard  # noqa: PLC0415

        data = zstandard.decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame  # noqa: PLC0415

        data = lz4.frame.decompress(data)
    if len(data) != size:
        raise ValueError(f"chunk holds {len(data)} bytes, its header says {size}")
    if crc and zlib.crc32(data) != crc:
        raise ValueError("chunk CRC mismatch")
    return memoryview(data)


def _unpack_messages(records: memoryview,
                     wanted: dict[int, tuple[str, str]]) -> Iterator[BagMessage]:
    """The Message records of a chunk's records whose channel is ``wanted``, in order."""
    offset = 0
    end = len(records)
    while offset < end:
        opcode, length = _RECORD_HEADER.unpack_from(records, offset)
        body = offset + _RECORD_HEADER.size
        offset = body + length
        if offset > end:
            raise EndOfFile()
        if opcode != Opcode.MESSAGE:
            continue  # schemas and channels (known from the summary)
        if length < _MESSAGE_FIELDS.size:
            raise McapError(f"message record of {length} bytes")
        channel_id, _, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(records, body)
        topic = wanted.get(channel_id)
        if topic is not None:
            yield BagMessage(topic[0], topic[1],
                             bytes(records[body + _MESSAGE_FIELDS.size:offset]),
                             log_time, publish_time)


def _topic_from_records(channel: Channel, schema: Schema | None) -> TopicSummary:
    try:
        profiles = qos_list_from_yaml(channel.metadata.get("offered_qos_profiles", ""))
    except ValueError:
        profiles = []
    return TopicSummary(
        name=channel.topic,
        type=schema.name if schema is not None else "",
        serialization_format=channel.message_encoding,
        offered_qos_profiles=profiles,
        type_description_hash=channel.metadata.get("topic_type_hash", ""),
        schema_encoding=schema.encoding if schema is not None else "",
        definition=schema.data.decode("utf-8", "replace") if schema is not None else "",
    )


@dataclass(frozen=True)
class _Damage:
    truncation: bool  # the file ends too early (as opposed to bytes that make no sense)
    text: str


def _describe(exc: BaseException, offset: int | None) -> _Damage:
    """One line for a decoding error at ``offset`` (bytes from the file start)."""
    at = "" if offset is None else f" starting at byte {offset}"
    if isinstance(exc, EndOfFile | struct.error):
        return _Damage(True, f"file ends in the middle of a record{at}")
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return _Damage(False, f"undecodable record{at} ({type(exc).__name__}"
                          f"{': ' + text if text else ''})")
