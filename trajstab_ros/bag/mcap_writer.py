"""A lean MCAP writer: chunked, indexed, with a summary; what ``BagWriter`` needs, no more.

It replaces ``mcap.writer.Writer`` on the recording's hot path: there a message costs a
``Message`` dataclass, six ``BytesIO`` writes and two seeks (~4.5 us); here it is one
``struct.pack`` appended to the chunk's ``bytearray`` and one message-index entry (~1 us).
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
import zlib
from collections.abc import Callable, Mapping
from typing import BinaryIO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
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

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: Message record: opcode, record length, channel id, sequence, log time, publish time.
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8  # the record length counts the fields after opcode/length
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


def _message_index(channel_id: int, entries: list[tuple[int, int]]) -> bytes:
    """A MessageIndex record ((log time, offset in the chunk) per message), packed at once:
    ``MessageIndex.write`` takes two ``BytesIO`` writes per entry."""
    length = 16 * len(entries)
    return (_MESSAGE_INDEX_HEADER.pack(Opcode.MESSAGE_INDEX, 2 + 4 + length, channel_id, length)
            + struct.pack(f"<{2 * len(entries)}Q", *(v for entry in entries for v in entry)))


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
        # Statistics of the whole file.
        self._message_count = 0
        self._channel_counts: dict[int, int] = {}
        self._start_ns = 0
        self._end_ns = 0
        # The pending chunk: its records, message index per channel and time range.
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_start_ns = 0
        self._chunk_end_ns = 0

    def start(self, profile: str, library: str) -> None:
        self._stream.write(MCAP_MAGIC + _serialize(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._chunk += _serialize(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str]) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata))
        self._channels.append(channel)
        self._chunk += _serialize(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int) -> None:
        """Append one message to the pending chunk.

        Times are unsigned 64-bit ns: ValueError (and nothing appended) otherwise.
        """
        try:
            header = _MESSAGE_HEADER.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + len(data),
                                          channel_id, sequence & 0xFFFFFFFF, log_time,
                                          publish_time)
        except struct.error:
            raise ValueError(f"message times must be in [0, 2^64) ns, got log time "
                             f"{log_time}, publish time {publish_time}") from None
        if not self._chunk_index:  # the chunk's first message
            self._chunk_start_ns = self._chunk_end_ns = log_time
        elif log_time < self._chunk_start_ns:
            self._chunk_start_ns = log_time
        elif log_time > self._chunk_end_ns:
            self._chunk_end_ns = log_time
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._chunk_index[channel_id] = []
        index.append((log_time, len(self._chunk)))
        self._chunk += header
        self._chunk += data

    def add_metadata(self, name: str, metadata: Mapping[str, str]) -> None:
        """Write a Metadata record (outside chunks; end the pending chunk first)."""
        record = _serialize(Metadata(name=name, metadata=dict(metadata)))
        self._metadata_indexes.append(
            MetadataIndex(offset=self._stream.tell(), length=len(record), name=name))
        self._stream.write(record)

    def end_chunk(self) -> None:
        """Write the pending chunk (if it holds a message) and its message indexes."""
        if not self._chunk_index:
            return
        data = bytes(self._chunk)
        stored = self._compress(data) if self._compress is not None else data
        chunk = Chunk(message_start_time=self._chunk_start_ns,
                      message_end_time=self._chunk_end_ns, uncompressed_size=len(data),
                      uncompressed_crc=zlib.crc32(data), compression=self._compression,
                      data=stored)
        chunk_record = _serialize(chunk)
        chunk_offset = self._stream.tell()
        index_offsets: dict[int, int] = {}
        indexes = bytearray()
        for channel_id, entries in self._chunk_index.items():
            index_offsets[channel_id] = chunk_offset + len(chunk_record) + len(indexes)
            indexes += _message_index(channel_id, entries)
            self._channel_counts[channel_id] = (self._channel_counts.get(channel_id, 0)
                                                + len(entries))
        self._stream.write(chunk_record + indexes)

        count = sum(len(entries) for entries in self._chunk_index.values())
        if self._message_count == 0:
            self._start_ns, self._end_ns = self._chunk_start_ns, self._chunk_end_ns
        else:
            self._start_ns = min(self._start_ns, self._chunk_start_ns)
            self._end_ns = max(self._end_ns, self._chunk_end_ns)
        self._message_count += count
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start_ns, message_end_time=self._chunk_end_ns,
            chunk_start_offset=chunk_offset, chunk_length=len(chunk_record),
            message_index_offsets=index_offsets, message_index_length=len(indexes),
            compression=self._compression, compressed_size=len(stored),
            uncompressed_size=len(data)))
        self._chunk = bytearray()
        self._chunk_index = {}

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
