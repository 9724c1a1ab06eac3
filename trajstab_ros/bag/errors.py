"""Error types of the bag reader and writer.

Every error names the file and the problem in one line, so a command-line tool can print
``str(error)`` and exit without a traceback.
"""
from __future__ import annotations


class BagError(Exception):
    """Base class of every bag problem (reading or writing)."""


class BagNotFoundError(BagError):
    """The bag directory or file does not exist (or a file listed in metadata.yaml is missing)."""


class NotABagError(BagError):
    """The path exists but is not a rosbag2 MCAP bag (bad magic, bad metadata.yaml, sqlite3)."""


class BagCorruptError(BagError):
    """The file is MCAP but a record cannot be decoded (bad chunk, CRC mismatch, bad index)."""


class BagTruncatedError(BagCorruptError):
    """The file ends before its footer: the recording was killed or the copy is incomplete.

    ``readable_messages`` is the number of complete messages before the damage; open the bag
    with ``recover=True`` to read them.
    """

    def __init__(self, message: str, readable_messages: int = 0) -> None:
        super().__init__(message)
        self.readable_messages = readable_messages


class BagEmptyError(BagError):
    """The bag holds no data: a zero-byte file, or (for playback) no message at all."""


class BagWriteError(BagError):
    """Writing failed (unwritable directory, disk full, bag already exists, writer closed)."""


class MessageDefinitionError(BagError):
    """A message type's definition (.msg/.idl) cannot be found or its name is malformed."""
