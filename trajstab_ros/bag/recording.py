"""A recording's per-message path into a bag, as one unit that setup.py compiles with mypyc.

Per message of a recorded lockstep step (eight of them), the interpreter's calls and
attribute lookups, not the arithmetic, were most of what recording cost
(docs/performance.md). So everything a message goes through once it is published or received is
here, in native classes that call each other directly when compiled (the same source runs
interpreted otherwise, ``core.build``), with what is ROS-specific handed in as callables:

- ``PendingChunk``: the MCAP chunk being filled. Each Message record is packed the moment it
  is added (header, data, message-index entry), and ``add`` says when the chunk should end:
  its size reached ``size_limit`` or the monotonic clock passed ``due`` (read every
  ``DUE_CHECK_EVERY`` messages; the bag writer sets both; ``mcap_writer.McapWriter`` writes
  the chunk).
- ``LogClock``: one per recorder: whether it still records, and the log time's source (the
  latest simulated time received on /clock, or a clock function).
- ``TopicPath``: one per recorded topic: the /clock topic sets the simulated time; a lockstep
  chain topic drops a re-send (the same CDR encapsulation and header stamp as its previous
  message, compared as bytes); the topic enters the bag with its first message (``enter``).
- ``PublisherTap``: a publisher's ``publish`` that records what it published.

Times are integer ns; a time outside [0, 2^64) is refused before anything is added.
"""
from __future__ import annotations

import struct
import time
from collections.abc import Callable
from typing import Final

#: Message record: opcode, record length, channel id, sequence, log time, publish time.
MESSAGE_HEADER: Final = struct.Struct("<BQHIQQ")
MESSAGE_OPCODE: Final = 0x05
#: The record length counts the fields after the opcode and the length.
MESSAGE_FIELDS: Final = 2 + 4 + 8 + 8
TIME_END: Final = 1 << 64
#: ``PendingChunk.add`` reads the clock for ``due`` at every this many messages: a clock
#: read cost a recorded lockstep step as much as the rest of its MCAP work
#: (docs/performance.md), and a flush_period is then late by 16 messages at most.
DUE_CHECK_EVERY: Final = 16


class PendingChunk:
    """The records of the MCAP chunk being filled and its message indexes."""

    def __init__(self) -> None:
        self.records = bytearray()
        #: Messages added per channel id (index 0 unused): the next one's sequence number.
        self.sequences: list[int] = [0]
        #: Per channel with a message in the chunk, in order of the first: its message index
        #: as a flat [log time, offset, log time, offset, ...] list.
        self.indexes: dict[int, list[int]] = {}
        #: ``add`` answers True once the records reach this many bytes ...
        self.size_limit = 1 << 62
        #: ... or once ``time.monotonic()`` reaches this (read every DUE_CHECK_EVERY).
        self.due = float("inf")
        self._until_due_check = 0
        self._pack = MESSAGE_HEADER.pack

    def add_channel(self) -> int:
        """A new channel's id (1, 2, ...)."""
        self.sequences.append(0)
        return len(self.sequences) - 1

    def add_record(self, record: bytes) -> None:
        """Append a serialized Schema or Channel record (it travels in the chunk after its
        registration, so that a chunk is readable on its own)."""
        self.records += record

    def add(self, channel_id: int, log_time: int, publish_time: int, data: bytes) -> bool:
        """Append one Message record; True if the chunk should now end (``size_limit``, or
        ``due`` at a message that reads the clock). KeyError for an unknown channel,
        ValueError for a time outside [0, 2^64) ns: nothing is added then."""
        if not 0 < channel_id < len(self.sequences):
            raise KeyError(f"channel id {channel_id} is not a channel")
        if not (0 <= log_time < TIME_END and 0 <= publish_time < TIME_END):
            raise ValueError(f"message times must be in [0, 2^64) ns, got log time "
                             f"{log_time}, publish time {publish_time}")
        records = self.records
        offset = len(records)
        sequence = self.sequences[channel_id]
        records += self._pack(MESSAGE_OPCODE, MESSAGE_FIELDS + len(data), channel_id,
                              sequence & 0xFFFFFFFF, log_time, publish_time)
        records += data
        self.sequences[channel_id] = sequence + 1
        index = self.indexes.get(channel_id)
        if index is None:
            index = []
            self.indexes[channel_id] = index
        index.append(log_time)
        index.append(offset)
        if len(records) >= self.size_limit:
            return True
        self._until_due_check -= 1
        if self._until_due_check > 0:
            return False
        self._until_due_check = DUE_CHECK_EVERY
        return time.monotonic() >= self.due

    @property
    def holds_messages(self) -> bool:
        return bool(self.indexes)

    def clear(self) -> None:
        """Empty the chunk (after it was written); the sequence numbers go on."""
        self.records = bytearray()
        self.indexes = {}


class LogClock:
    """A recorder's log time: ``sim_time_ns`` (the latest /clock recorded) when ``cached``,
    else ``now()``; ``live``: whether it still records."""

    def __init__(self, now: Callable[[], int]) -> None:
        self.live = True
        self.cached = False
        self.sim_time_ns = 0
        self.now = now


class TopicPath:
    """What one recorded topic's messages (CDR bytes) go through.

    ``clock_time(data)``: the time (ns) of a /clock message, or None (only with
    ``is_clock``). ``dedupe_prefix`` > 0 (lockstep chain topics): a message whose first
    ``dedupe_prefix`` bytes equal its predecessor's and ``has_stamp`` is a re-send and is
    not written (``duplicates``). ``enter()`` puts the topic into the bag at its first
    message and returns its channel id; ``chunk_due()`` ends the chunk. Both handle the
    bag's errors themselves (a failed recording stops: ``LogClock.live``).
    """

    def __init__(self, clock: LogClock, chunk: PendingChunk,
                 enter: Callable[[], int], chunk_due: Callable[[], None],
                 is_clock: bool, clock_time: Callable[[bytes], int | None],
                 dedupe_prefix: int, has_stamp: Callable[[bytes], bool]) -> None:
        self.clock = clock
        self.chunk = chunk
        self.enter = enter
        self.chunk_due = chunk_due
        self.is_clock = is_clock
        self.clock_time = clock_time
        self.dedupe_prefix = dedupe_prefix
        self.has_stamp = has_stamp
        self.channel_id = 0  # until the topic is in the bag
        self.last_key = b""
        self.duplicates = 0

    def record(self, data: bytes) -> None:
        """Write one message (a subscription's callback)."""
        clock = self.clock
        if not clock.live:
            return
        if self.is_clock:
            stamp = self.clock_time(data)
            if stamp is not None:
                clock.sim_time_ns = stamp
        elif self.dedupe_prefix:
            key = data[:self.dedupe_prefix]
            if key == self.last_key and self.has_stamp(key):
                self.duplicates += 1
                return
            self.last_key = key
        log_time = clock.sim_time_ns if clock.cached else clock.now()
        channel_id = self.channel_id
        if not channel_id:
            channel_id = self.enter()
            if not channel_id:  # the bag failed
                return
            self.channel_id = channel_id
        if self.chunk.add(channel_id, log_time, log_time, data):
            self.chunk_due()


class PublisherTap:
    """A publisher's ``publish(message)`` that then records what it published: the bytes as
    they are, a message object as ``serialize(message)``. Nothing is recorded if
    ``publish`` raises (nothing was sent)."""

    def __init__(self, publish: Callable[[object], None], path: TopicPath,
                 serialize: Callable[[object], bytes]) -> None:
        self.publish = publish
        self.path = path
        self.serialize = serialize

    def __call__(self, message: object) -> None:
        self.publish(message)
        if isinstance(message, bytes):
            self.path.record(message)
        else:
            self.path.record(self.serialize(message))
