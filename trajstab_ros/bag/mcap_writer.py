"""A lean MCAP writer: chunked, indexed, with a summary; what ``BagWriter`` needs, no more.

It replaces ``mcap.writer.Writer`` on the recording's hot path: there a message costs a
``Message`` dataclass, six ``BytesIO`` writes and two seeks (~4.5 us); here it is one
``struct.pack`` appended to the pending chunk and one message-index entry
(``recording.PendingChunk``, compiled with the rest of a recording's per-message path;
``add_messages`` takes a batch at once).
Every other record is serialized by ``mcap.records``, and the layout is ``mcap.writer``'s:

    magic, Header, Metadata records and Chunks (Schema and Channel records travel in the
    chunk after their registration, so a chunk is readable on its own; each Chunk is
    followed by its MessageIndex records), DataEnd, then the summary: Schemas, Channels,
    Statistics, ChunkIndexes, MetadataIndexes, SummaryOffsets, Footer, magic.

The caller decides when a chunk ends (``end_chunk``), so nothing is written behind its back.
Chunk CRCs and the summary CRC are written; the data-section CRC is 0 ("not computed"), as
``mcap.writer`` does by default.
"""
from __future__ import annotations

import struct
import sys
import zlib
from array import array
from collections.abc import Callable, Iterable, Mapping
from typing import BinaryIO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from trajstab_ros.bag.recording import PendingChunk

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: Record opcode and length; a Chunk's fields before its compression string (start and end
#: time, uncompressed size and CRC, the string's length); a u64.
_RECORD_HEAD = struct.Struct("<BQ")
_CHUNK_FIELDS = struct.Struct("<QQQII")
_U64 = struct.Struct("<Q")
_CHUNK_OPCODE = int(Opcode.CHUNK)
#: MessageIndex record: opcode, record length, channel id, byte length of the entries.
_MESSAGE_INDEX_HEADER = struct.Struct("<BQHI")
_FOOTER_PREFIX = struct.Struct("<BQQQ")  # what the summary CRC covers of the Footer


def _compressor(compression: str) -> Callable[[bytes], bytes] | None:
    """The chunk compressor of ``compression`` ('' for none); ValueError if not installed."""
    if compression == "":
        return None
    try:
        if compression == "zstd":
            import zstandard  # noqa: PLC0415

            return zstandard.compress
        if compression == "lz4":
            import lz4.frame  # noqa: PLC0415

            return lz4.frame.compress
    except ImportError:
        raise ValueError(f"{compression} compression needs the Python package "
                         f"{'zstandard' if compression == 'zstd' else 'lz4'}") from None
    raise ValueError(f"unknown MCAP compression {compression!r}")


def _serialize(record: McapRecord) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _message_index(channel_id: int, entries: list[int]) -> bytes:
    """A MessageIndex record from ``entries`` [log time, offset in the chunk, ...], packed
    at once: ``MessageIndex.write`` takes two ``BytesIO`` writes per entry."""
    packed = array("Q", entries)  # native order: little-endian on the supported platforms
    if sys.byteorder == "big":
        packed.byteswap()
    length = 8 * len(entries)
    return (_MESSAGE_INDEX_HEADER.pack(int(Opcode.MESSAGE_INDEX), 2 + 4 + length, channel_id,
                                       length) + packed.tobytes())


class McapWriter:
    """Writes one MCAP file to ``stream`` (binary, positioned at 0). Times in ns.

    ``compression``: '' (none), 'zstd' or 'lz4', per chunk.
    """

    def __init__(self, stream: BinaryIO, compression: str = "") -> None:
        self._stream = stream
        self._compression = compression
        self._compress = _compressor(compression)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        # Statistics of the whole file (the pending chunk's messages not yet in them).
        self._message_count = 0
        self._channel_counts: dict[int, int] = {}
        self._start_ns = 0
        self._end_ns = 0
        # The pending chunk: its records, message indexes and every channel's sequence
        # number (the messages added to it so far, the pending chunk's included).
        self.chunk = PendingChunk()

    def start(self, profile: str, library: str) -> None:
        self._stream.write(MCAP_MAGIC + _serialize(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self.chunk.add_record(_serialize(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str]) -> int:
        channel = Channel(id=self.chunk.add_channel(), topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata))
        self._channels.append(channel)
        self.chunk.add_record(_serialize(channel))
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes,
                    publish_time: int) -> bool:
        """Append one message to the pending chunk; its sequence number is the channel's
        message count. True if the chunk should now end (``PendingChunk.add``).

        KeyError for an unknown channel, ValueError for a time outside [0, 2^64) ns:
        nothing is appended then.
        """
        return self.chunk.add(channel_id, log_time, publish_time, data)

    def add_messages(self, messages: Iterable[tuple[int, int, bytes]]) -> None:
        """``add_message(channel_id, log_time, data, log_time)`` of every (channel id, log
        time, data), in order, at once. Stops before the first message ``add_message``
        refuses."""
        add = self.chunk.add
        for channel_id, log_time, data in messages:
            add(channel_id, log_time, log_time, data)

    @property
    def pending(self) -> bool:
        """Whether the pending chunk holds a message."""
        return self.chunk.holds_messages

    def message_count(self, channel_id: int) -> int:
        """Messages added to channel ``channel_id`` (pending ones included)."""
        return self.chunk.sequences[channel_id]

    def time_range(self) -> tuple[int, int] | None:
        """(first, last) log time (ns) of every message added (pending ones included), or
        None before the first."""
        ranges = [(self._start_ns, self._end_ns)] if self._message_count else []
        if self.chunk.holds_messages:
            ranges.append(self._pending_range())
        if not ranges:
            return None
        return min(r[0] for r in ranges), max(r[1] for r in ranges)

    def _pending_range(self) -> tuple[int, int]:
        """(first, last) log time of the pending chunk's messages (it holds one)."""
        times = [entries[0::2] for entries in self.chunk.indexes.values()]
        return min(min(t) for t in times), max(max(t) for t in times)

    def add_metadata(self, name: str, metadata: Mapping[str, str]) -> None:
        """Write a Metadata record (outside chunks; end the pending chunk first)."""
        record = _serialize(Metadata(name=name, metadata=dict(metadata)))
        self._metadata_indexes.append(
            MetadataIndex(offset=self._stream.tell(), length=len(record), name=name))
        self._stream.write(record)

    def end_chunk(self) -> None:
        """Write the pending chunk (if it holds a message) and its message indexes."""
        if not self.chunk.holds_messages:
            return
        chunk_start_ns, chunk_end_ns = self._pending_range()
        data = self.chunk.records  # written as it is: no copy of up to a chunk's size
        stored = self._compress(bytes(data)) if self._compress is not None else data
        compression = self._compression.encode()
        # The Chunk record (mcap.records.Chunk's layout) packed here: its RecordBuilder
        # copies the records three times.
        fields = _CHUNK_FIELDS.pack(chunk_start_ns, chunk_end_ns, len(data),
                                    zlib.crc32(data), len(compression))
        body_length = len(fields) + len(compression) + 8 + len(stored)
        head = (_RECORD_HEAD.pack(_CHUNK_OPCODE, body_length) + fields + compression
                + _U64.pack(len(stored)))
        chunk_length = len(head) + len(stored)
        chunk_offset = self._stream.tell()
        index_offsets: dict[int, int] = {}
        indexes = bytearray()
        count = 0
        for channel_id, entries in self.chunk.indexes.items():
            index_offsets[channel_id] = chunk_offset + chunk_length + len(indexes)
            indexes += _message_index(channel_id, entries)
            self._channel_counts[channel_id] = (self._channel_counts.get(channel_id, 0)
                                                + len(entries) // 2)
            count += len(entries) // 2
        self._stream.write(head)
        self._stream.write(stored)
        self._stream.write(indexes)

        if self._message_count == 0:
            self._start_ns, self._end_ns = chunk_start_ns, chunk_end_ns
        else:
            self._start_ns = min(self._start_ns, chunk_start_ns)
            self._end_ns = max(self._end_ns, chunk_end_ns)
        self._message_count += count
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk_start_ns, message_end_time=chunk_end_ns,
            chunk_start_offset=chunk_offset, chunk_length=chunk_length,
            message_index_offsets=index_offsets, message_index_length=len(indexes),
            compression=self._compression, compressed_size=len(stored),
            uncompressed_size=len(data)))
        self.chunk.clear()

    def finish(self) -> None:
        """End the pending chunk and write DataEnd, the summary and the footer."""
        self.end_chunk()
        self._stream.write(_serialize(DataEnd(data_section_crc=0)))
        summary_start = self._stream.tell()
        summary = bytearray()
        offsets: list[SummaryOffset] = []
        statistics = Statistics(
            message_count=self._message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_ns, message_end_time=self._end_ns,
            channel_message_counts=dict(self._channel_counts))
        for opcode, records in ((Opcode.SCHEMA, self._schemas),
                                (Opcode.CHANNEL, self._channels),
                                (Opcode.STATISTICS, [statistics]),
                                (Opcode.CHUNK_INDEX, self._chunk_indexes),
                                (Opcode.METADATA_INDEX, self._metadata_indexes)):
            group_start = len(summary)
            for record in records:
                summary += _serialize(record)
            offsets.append(SummaryOffset(group_opcode=opcode,
                                         group_start=summary_start + group_start,
                                         group_length=len(summary) - group_start))
        summary_offset_start = summary_start + len(summary)
        for offset in offsets:
            summary += _serialize(offset)
        crc = zlib.crc32(_FOOTER_PREFIX.pack(Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                             summary_offset_start), zlib.crc32(summary))
        self._stream.write(bytes(summary) + _serialize(Footer(
            summary_start=summary_start, summary_offset_start=summary_offset_start,
            summary_crc=crc)) + MCAP_MAGIC)
