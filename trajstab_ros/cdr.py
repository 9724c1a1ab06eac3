"""CDR bytes of our fixed-layout messages, without ROS: the lockstep chain's wire format.

Every chain message is a std_msgs/Header followed by float64s only:

    ======================  =======  =============================================
    type                    doubles  values, in order
    ======================  =======  =============================================
    PoseStamped             7        position x y z, orientation x y z w
    TwistStamped            6        linear x y z, angular x y z
    AccelStamped            6        linear x y z, angular x y z
    WrenchStamped           6        force x y z, torque x y z
    Vector3Stamped          3        vector x y z
    QuaternionStamped       4        quaternion x y z w
    ======================  =======  =============================================

Layout (classic CDR, what rmw serialises): 4 bytes encapsulation (00 01 = little endian,
00 00 = big endian; options 00 00), int32 sec, uint32 nanosec, uint32 L = len(frame_id) + 1,
the frame_id bytes and a NUL, padding to a multiple of 8 counted from the end of the
encapsulation (offset 4), then the doubles. So the layout depends only on L and the number
of doubles: one precompiled ``struct.Struct`` per (byte order, L, doubles), cached.
rosgraph_msgs/Clock is the 8-byte stamp alone.

This module only does bytes <-> (stamp, frame_id, floats); what the floats mean and whether
they are valid (finite, unit quaternion) is ``nodes/conversions.py`` and ``core.validation``.
The ``*_many`` functions do whole bag topics at once with numpy.
"""
from __future__ import annotations

import struct
from functools import lru_cache
from typing import NamedTuple

import numpy as np

POSE_STAMPED = 7
TWIST_STAMPED = 6
ACCEL_STAMPED = 6
WRENCH_STAMPED = 6
VECTOR3_STAMPED = 3
QUATERNION_STAMPED = 4

NS_PER_S = 1_000_000_000
_LITTLE = b"\x00\x01\x00\x00"
_BIG = b"\x00\x00\x00\x00"
_HEAD = 16  # encapsulation + sec + nanosec + string length
_CLOCK = struct.Struct("<4siI")  # encapsulation + stamp: rosgraph_msgs/Clock
_CLOCK_BIG = struct.Struct(">4siI")
_LENGTH = {0: struct.Struct(">I"), 1: struct.Struct("<I")}  # by encapsulation byte 1


class CdrError(ValueError):
    """Bytes that are not a CDR message of the expected layout (the text says why)."""


class Stamped(NamedTuple):
    """A decoded chain message: stamp (integer ns), header frame_id, the doubles."""

    stamp_ns: int
    frame_id: str
    values: tuple[float, ...]


def _doubles_offset(string_length: int) -> int:
    """Byte offset of the first double, for a frame_id of ``string_length`` bytes with NUL."""
    end = _HEAD + string_length
    return end + (-(end - 4)) % 8


@lru_cache(maxsize=256)
def _layout(little: bool, string_length: int, doubles: int) -> struct.Struct:
    """encapsulation, sec, nanosec, L, frame_id + NUL, padding, doubles."""
    padding = _doubles_offset(string_length) - _HEAD - string_length
    order = "<" if little else ">"
    return struct.Struct(f"{order}4siII{string_length}s{padding}x{doubles}d")


def encode_stamped(stamp_ns: int, frame_id: str, values: tuple[float, ...] | list[float]
                   ) -> bytes:
    """Little-endian CDR of a Header(stamp_ns, frame_id) + ``values`` message.

    ``stamp_ns`` >= 0 (sec must fit int32); the bytes equal ``serialize_message``'s except
    the padding, which is zero here (rmw leaves it uninitialised)."""
    frame = frame_id.encode("utf-8")
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    try:
        return _layout(True, len(frame) + 1, len(values)).pack(
            _LITTLE, sec, nanosec, len(frame) + 1, frame, *values)
    except struct.error as error:
        raise CdrError(f"cannot encode stamp {stamp_ns} ns, frame_id {frame_id!r}: "
                       f"{error}") from None


def decode_stamped(data: bytes, doubles: int) -> Stamped:
    """Stamp, frame_id and the ``doubles`` float64s of a Header-first CDR message."""
    if len(data) < _HEAD or data[0] != 0 or data[1] > 1:
        raise CdrError(f"not a CDR message: {len(data)} bytes starting {bytes(data[:4])!r}")
    little = data[1] == 1
    (string_length,) = _LENGTH[data[1]].unpack_from(data, 12)
    if string_length == 0 or len(data) != _doubles_offset(string_length) + 8 * doubles:
        raise CdrError(f"{len(data)} bytes are not a header with a {string_length}-byte "
                       f"frame_id and {doubles} doubles")
    _, sec, nanosec, _, frame, *values = _layout(little, string_length, doubles).unpack(data)
    return Stamped(sec * NS_PER_S + nanosec, frame[:-1].decode("utf-8", "replace"),
                   tuple(values))


def decode_stamp(data: bytes) -> int:
    """Only the header stamp (ns) of a Header-first CDR message."""
    if len(data) < 12 or data[0] != 0 or data[1] > 1:
        raise CdrError(f"not a CDR message: {len(data)} bytes starting {bytes(data[:4])!r}")
    _, sec, nanosec = (_CLOCK if data[1] == 1 else _CLOCK_BIG).unpack_from(data)
    return sec * NS_PER_S + nanosec



def encode_clock(stamp_ns: int) -> bytes:
    """Little-endian CDR of rosgraph_msgs/Clock (12 bytes)."""
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    return _CLOCK.pack(_LITTLE, sec, nanosec)


# ---------------------------------------------------------------- whole topics (numpy)

def encode_stamped_many(stamps_ns: np.ndarray, values: np.ndarray, frame_id: str
                        ) -> list[bytes]:
    """``encode_stamped`` of every row of ``values`` (n, doubles) with its stamp, at once."""
    values = np.ascontiguousarray(values, dtype="<f8")
    n, count = values.shape
    frame = frame_id.encode("utf-8") + b"\0"
    offset = _doubles_offset(len(frame))
    length = offset + 8 * count
    rows = np.zeros((n, length), dtype=np.uint8)
    rows[:, :4] = np.frombuffer(_LITTLE, np.uint8)
    sec, nanosec = np.divmod(np.asarray(stamps_ns, dtype=np.int64), NS_PER_S)
    rows[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    rows[:, 8:12] = nanosec.astype("<u4").view(np.uint8).reshape(n, 4)
    rows[:, 12:16] = np.frombuffer(np.uint32(len(frame)).astype("<u4").tobytes(), np.uint8)
    rows[:, _HEAD:_HEAD + len(frame)] = np.frombuffer(frame, np.uint8)
    rows[:, offset:] = values.view(np.uint8).reshape(n, 8 * count)
    data = rows.tobytes()
    return [data[i * length:(i + 1) * length] for i in range(n)]


def encode_clock_many(stamps_ns: np.ndarray) -> list[bytes]:
    """``encode_clock`` of every stamp, at once."""
    sec, nanosec = np.divmod(np.asarray(stamps_ns, dtype=np.int64), NS_PER_S)
    rows = np.zeros((len(sec), 12), dtype=np.uint8)
    rows[:, :4] = np.frombuffer(_LITTLE, np.uint8)
    rows[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(-1, 4)
    rows[:, 8:12] = nanosec.astype("<u4").view(np.uint8).reshape(-1, 4)
    data = rows.tobytes()
    return [data[i * 12:(i + 1) * 12] for i in range(len(sec))]


def decode_stamped_many(datas: list[bytes], doubles: int
                        ) -> tuple[np.ndarray, np.ndarray] | None:
    """(stamps ns (n,), values (n, doubles)) of Header-first CDR messages, at once.

    Only when every message is little endian with the same length and frame_id length
    (one layout); otherwise None and the caller decodes one by one (``decode_stamped``).
    ~100x faster than deserialize_message on long runs."""
    n = len(datas)
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, doubles))
    length = len(datas[0])
    if length < _HEAD or any(len(d) != length for d in datas):
        return None
    rows = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(n, length)
    string_length = rows[:, 12:16].copy().view("<u4")[:, 0]
    if not (np.all(rows[:, 0] == 0) and np.all(rows[:, 1] == 1)
            and np.all(string_length == string_length[0])):
        return None
    offset = _doubles_offset(int(string_length[0]))
    if offset + 8 * doubles != length:
        return None
    sec = rows[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nanosec = rows[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    values = rows[:, offset:offset + 8 * doubles].copy().view("<f8")
    return sec * NS_PER_S + nanosec, values
