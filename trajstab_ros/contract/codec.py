"""The chain codec: CDR bytes of the contract's fixed-layout messages <-> stamps and float
tuples (one message) or numpy (whole topics), without ROS. The one place a chain message
is encoded or decoded (nodes, recorder, run bags, the monitor, the bench).

Every chain message is a std_msgs/Header followed by float64s only (``LAYOUT``, keyed by
type):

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

Why not rclpy's serializer: typed messages and ``serialize_message`` cost 37 % of an
in-process lockstep step; these structs doubled the in-process rate (1,770 -> 3,470 steps/s
measured with ``trajstab bench``). ``test_codec.py`` checks every layout against rclpy's
serializer (hypothesis).

Three levels: ``encode``/``decode`` (bytes <-> ``Stamped``: stamp, frame_id, floats, keyed
by the message type), the ``*_many`` functions (whole bag topics at once with numpy), and
the meaning of the fields (``measurement_to_cdr``, ``setpoint_to_cdr``, ...), where incoming
vectors are checked (a NaN, an inf or a non-unit quaternion raises ``InvalidMessage`` naming
the field, with ``core.validation``'s reasons, so it never reaches a law) and outgoing ones
must be finite (no NaN leaves a node).

Per step the nodes' values stay Python floats from the wire to the core and back: decoded
vectors are the tuples ``struct`` gives (the core's per-step values are float tuples too,
see ``core.vec3``), a check is one sum and a comparison (a float sum is finite only if every
term is; ``core.validation`` looks closer only when it fails, for the message), outgoing
tuples are encoded as they are. Against the ndarray round trip of before, this took the nodes'
own work per Q2 step from ≈ 138 to ≈ 104 CPU µs (``bench.node_work``, docs/performance.md).
"""
from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from trajstab_ros.contract.topics import Topic
from trajstab_ros.core.guidance import MotionSetpoint
from trajstab_ros.core.plant import Measurement
from trajstab_ros.core.validation import (
    QUATERNION_NORM_TOLERANCE,
    quaternion_problem,
    vector_problem,
)

#: Number of float64s after the header, by message type.
LAYOUT: dict[str, int] = {
    "geometry_msgs/msg/PoseStamped": 7,
    "geometry_msgs/msg/TwistStamped": 6,
    "geometry_msgs/msg/AccelStamped": 6,
    "geometry_msgs/msg/WrenchStamped": 6,
    "geometry_msgs/msg/Vector3Stamped": 3,
    "geometry_msgs/msg/QuaternionStamped": 4,
}
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"

NS_PER_S = 1_000_000_000
_LITTLE = b"\x00\x01\x00\x00"
_BIG = b"\x00\x00\x00\x00"
_HEAD = 16  # encapsulation + sec + nanosec + string length
_CLOCK = struct.Struct("<4siI")  # encapsulation + stamp: rosgraph_msgs/Clock
_CLOCK_BIG = struct.Struct(">4siI")
_LENGTH = {0: struct.Struct(">I"), 1: struct.Struct("<I")}  # by encapsulation byte 1


class InvalidMessage(ValueError):
    """An incoming message that cannot be used; the text names the field and the problem."""


class CdrError(InvalidMessage):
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


def _encode_stamped(stamp_ns: int, frame_id: str, values: tuple[float, ...] | list[float]
                    ) -> bytes:
    """Little-endian CDR of a Header(stamp_ns, frame_id) + ``values`` message.

    ``stamp_ns`` >= 0 (sec must fit int32); the bytes equal ``serialize_message``'s except
    the padding, which is zero here (rmw leaves it uninitialised)."""
    encoder = _ENCODERS.get((frame_id, len(values)))
    if encoder is None:
        encoder = _encoder(frame_id, len(values))
    layout, frame, string_length = encoder
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    try:
        return layout.pack(_LITTLE, sec, nanosec, string_length, frame, *values)
    except struct.error as error:
        raise CdrError(f"cannot encode stamp {stamp_ns} ns, frame_id {frame_id!r}: "
                       f"{error}") from None


# (frame_id, doubles) -> (struct, frame_id bytes, L): a node encodes a handful of layouts,
# so one dict lookup per message instead of an encode and an lru_cache call on three keys.
_ENCODERS: dict[tuple[str, int], tuple[struct.Struct, bytes, int]] = {}


def _encoder(frame_id: str, doubles: int) -> tuple[struct.Struct, bytes, int]:
    frame = frame_id.encode("utf-8")
    encoder = (_layout(True, len(frame) + 1, doubles), frame, len(frame) + 1)
    if len(_ENCODERS) >= 256:  # a memory bound (frame ids from foreign messages)
        _ENCODERS.clear()
    _ENCODERS[(frame_id, doubles)] = encoder
    return encoder


def _decode_stamped(data: bytes, doubles: int) -> Stamped:
    """Stamp, frame_id and the ``doubles`` float64s of a Header-first CDR message."""
    if len(data) < _HEAD or data[0] != 0 or data[1] > 1:
        raise CdrError(f"not a CDR message: {len(data)} bytes starting {bytes(data[:4])!r}")
    order = data[1]
    (string_length,) = _LENGTH[order].unpack_from(data, 12)
    decoder = _DECODERS.get((order, string_length, doubles))
    if decoder is None:
        decoder = _decoder(order, string_length, doubles)
    layout, size = decoder
    if string_length == 0 or len(data) != size:
        raise CdrError(f"{len(data)} bytes are not a header with a {string_length}-byte "
                       f"frame_id and {doubles} doubles")
    fields = layout.unpack(data)  # encapsulation, sec, nanosec, L, frame + NUL, doubles...
    frame = _FRAME_IDS.get(fields[4])
    if frame is None:
        frame = _frame_id(fields[4])
    # tuple.__new__: a NamedTuple's own __new__ is a Python-level call (twice the cost)
    return _tuple_new(Stamped, (fields[1] * NS_PER_S + fields[2], frame, fields[5:]))


_tuple_new = tuple.__new__
# frame_id bytes with their NUL -> str: a graph uses a handful of frames.
_FRAME_IDS: dict[bytes, str] = {}


def _frame_id(raw: bytes) -> str:
    frame = raw[:-1].decode("utf-8", "replace")
    if len(_FRAME_IDS) >= 256:  # a memory bound (frame ids from foreign messages)
        _FRAME_IDS.clear()
    _FRAME_IDS[raw] = frame
    return frame


# (byte order, L, doubles) -> (struct, message length): one dict lookup per message.
_DECODERS: dict[tuple[int, int, int], tuple[struct.Struct, int]] = {}


def _decoder(order: int, string_length: int, doubles: int) -> tuple[struct.Struct, int]:
    size = _doubles_offset(string_length) + 8 * doubles
    if string_length == 0 or size > (1 << 20):  # not a layout: nothing to cache
        return _CLOCK, -1
    decoder = (_layout(order == 1, string_length, doubles), size)
    if len(_DECODERS) >= 256:  # a memory bound (frame ids from foreign messages)
        _DECODERS.clear()
    _DECODERS[(order, string_length, doubles)] = decoder
    return decoder


#: A Header-first CDR message's encapsulation (4 bytes) and header stamp (sec, nanosec) are
#: its first STAMP_END bytes: two messages whose first STAMP_END bytes are equal and
#: ``has_stamp`` carry the same stamp (what ``decode_stamp`` reads), without decoding.
STAMP_END = 12


def has_stamp(data: bytes) -> bool:
    """Whether ``data`` starts like a CDR message with a header stamp (``decode_stamp``
    reads one)."""
    return len(data) >= STAMP_END and data[0] == 0 and data[1] <= 1


def decode_stamp(data: bytes) -> int:
    """Only the header stamp (ns) of a Header-first CDR message."""
    if not has_stamp(data):
        raise CdrError(f"not a CDR message: {len(data)} bytes starting {bytes(data[:4])!r}")
    _, sec, nanosec = (_CLOCK if data[1] == 1 else _CLOCK_BIG).unpack_from(data)
    return sec * NS_PER_S + nanosec


def encode_clock(stamp_ns: int) -> bytes:
    """Little-endian CDR of rosgraph_msgs/Clock (12 bytes)."""
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    return _CLOCK.pack(_LITTLE, sec, nanosec)


# ---------------------------------------------------------------- whole topics (numpy)

def _encode_stamped_many(stamps_ns: np.ndarray, values: np.ndarray, frame_id: str
                         ) -> list[bytes]:
    """``encode`` of every row of ``values`` (n, doubles) with its stamp, at once."""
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


def _decode_stamped_many(datas: list[bytes], doubles: int
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """(stamps ns (n,), values (n, doubles)) of Header-first CDR messages, at once.

    Only when every message is little endian with the same length and frame_id length
    (one layout); otherwise None and the caller decodes one by one (``decode``).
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


# ---------------------------------------------------------------- the entry points, by type

def doubles_of(topic: Topic) -> int:
    """The number of float64s of ``topic``'s message type (CdrError if it has no layout)."""
    try:
        return LAYOUT[topic.type]
    except KeyError:
        raise CdrError(f"{topic.name}: {topic.type} is not a fixed-layout chain message") from None


def encode(topic: Topic, stamp_ns: int, frame_id: str, values: tuple[float, ...] | list[float]
           ) -> bytes:
    """Little-endian CDR of one ``topic`` message: Header(stamp_ns, frame_id) + ``values``.

    ``stamp_ns`` >= 0 (sec must fit int32); the bytes equal ``serialize_message``'s except
    the padding, which is zero here (rmw leaves it uninitialised)."""
    if len(values) != doubles_of(topic):
        raise CdrError(f"{topic.name}: {len(values)} values, the layout has "
                       f"{doubles_of(topic)}")
    return _encode_stamped(stamp_ns, frame_id, values)


def decode(topic: Topic, data: bytes) -> Stamped:
    """Stamp, frame_id and values of one ``topic`` message; CdrError naming the topic if
    the bytes are not its layout.

    The last sample of each topic is remembered with what it decoded to: in one process
    every subscription gets its own copy of a sample (plant/twist: three), and equal bytes
    decode to the same immutable Stamped, so the copies after the first cost one compare."""
    last = _LAST_DECODED.get(topic)
    if last is not None and last[0] == data:
        return last[1]
    try:
        msg = _decode_stamped(data, doubles_of(topic))
    except CdrError as error:
        if str(error).startswith(f"{topic.name}:"):
            raise
        raise CdrError(f"{topic.name}: {error}") from None
    if type(data) is bytes:  # immutable: safe to compare against later
        _LAST_DECODED[topic] = (data, msg)
    return msg


# topic -> (its last decoded sample's bytes, what they decoded to); see ``decode``
_LAST_DECODED: dict[Topic, tuple[bytes, Stamped]] = {}


def encode_many(topic: Topic, stamps_ns: np.ndarray, values: np.ndarray, frame_id: str
                ) -> list[bytes]:
    """``encode`` of every row of ``values`` (n, doubles) with its stamp, at once."""
    if np.shape(values)[1] != doubles_of(topic):
        raise CdrError(f"{topic.name}: rows of {np.shape(values)[1]} values, the layout has "
                       f"{doubles_of(topic)}")
    return _encode_stamped_many(stamps_ns, values, frame_id)


def decode_many(topic: Topic, datas: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """(stamps ns (n,), values (n, doubles)) of many ``topic`` messages, in their order: at
    once with numpy when they share one layout (~100x faster than deserialize_message on
    long runs), else one by one."""
    doubles = doubles_of(topic)
    decoded = _decode_stamped_many(datas, doubles)
    if decoded is not None:
        return decoded
    messages = [decode(topic, data) for data in datas]
    return (np.array([m.stamp_ns for m in messages], dtype=np.int64),
            np.array([m.values for m in messages], dtype=float).reshape(len(messages), doubles))


def decode_clock(data: bytes) -> int | None:
    """The time in ns of a rosgraph_msgs/Clock; None if it is too short or before 1970 (not
    a log time)."""
    if len(data) < 12 or data[0] != 0 or data[1] > 1:
        return None
    _, sec, nanosec = (_CLOCK if data[1] == 1 else _CLOCK_BIG).unpack_from(data)
    return sec * NS_PER_S + nanosec if sec >= 0 else None


# ---------------------------------------------------------------- what the values mean
# The hot path of every node: decoded values are tuples of Python floats (what struct
# gives), handed to the core's float API as they are and encoded from tuples. A check costs
# one sum and a comparison (a sum of floats is finite only if every term is), never an
# array; only a failing one looks closer, with core.validation, for the message naming the
# field. (ndarray round trips and np.isfinite were 21 % of an in-process step.)

def _finite(values: Sequence[float]) -> bool:
    """True if every value is finite (one sum; the values one by one only if it is not)."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def _floats(values: np.ndarray | Sequence[float]) -> tuple[float, ...] | list[float]:
    """``values`` (one vector) as Python floats: an array's ``tolist()``, a tuple as it is."""
    return values.tolist() if isinstance(values, np.ndarray) else values


def checked_vector(values, field: str) -> np.ndarray:
    """Three values (x, y, z) -> array (3,); InvalidMessage naming ``field`` if not finite."""
    problem = vector_problem(values, field)
    if problem:
        raise InvalidMessage(problem)
    return np.array(values, dtype=float)


def checked_quaternion(values, field: str) -> np.ndarray:
    """Four values (x, y, z, w) -> array; InvalidMessage if not finite or not unit."""
    problem = quaternion_problem(values, field)
    if problem:
        raise InvalidMessage(problem)
    return np.array(values, dtype=float)


def _checked_floats(values: tuple[float, ...], field: str) -> tuple[float, ...]:
    """Decoded ``values`` unchanged if all finite; else InvalidMessage naming ``field``."""
    if _finite(values):
        return values
    raise InvalidMessage(vector_problem(values, field))


def require_finite(values: np.ndarray | Sequence[float], what: str
                   ) -> np.ndarray | Sequence[float]:
    """``values`` unchanged if all finite; else InvalidMessage naming ``what``.

    For code that builds typed messages (the tests' helpers); the nodes' outputs are
    checked where they are encoded (``force_to_cdr``, ``torque_to_cdr``,
    ``setpoint_to_cdr``), so no NaN leaves a node."""
    if not _finite(values.ravel().tolist() if isinstance(values, np.ndarray) else values):
        raise InvalidMessage(f"{what} is not finite: {np.asarray(values).tolist()}")
    return values


def _finite_floats(values: np.ndarray | Sequence[float], what: str) -> tuple[float, ...]:
    """``values`` as a tuple of Python floats if all finite, else InvalidMessage (as
    ``require_finite``): the one conversion of an outgoing vector."""
    floats = tuple(values.tolist() if isinstance(values, np.ndarray) else values)
    if math.isfinite(sum(floats)) or all(map(math.isfinite, floats)):
        return floats
    raise InvalidMessage(f"{what} is not finite: {list(floats)}")


def measurement_to_cdr(measurement: Measurement, t_ns: int, frame_id: str
                       ) -> tuple[bytes, bytes]:
    """The state as plant/pose and plant/twist bytes (angular velocity in world)."""
    pose = (*_floats(measurement.position), *_floats(measurement.quaternion))
    twist = (*_floats(measurement.linear_velocity), *_floats(measurement.angular_velocity))
    return (_encode_stamped(t_ns, frame_id, pose), _encode_stamped(t_ns, frame_id, twist))


def checked_measurement(pose_values: Sequence[float], twist_values: Sequence[float]
                        ) -> Measurement:
    """plant/pose values (position, orientation x y z w) + plant/twist values (linear,
    angular) -> core Measurement of float tuples; InvalidMessage naming the first bad field.
    """
    pose_values, twist_values = tuple(pose_values), tuple(twist_values)
    quaternion = pose_values[3:7]
    if not (math.isfinite(sum(pose_values) + sum(twist_values))
            and abs(math.hypot(*quaternion) - 1.0) <= QUATERNION_NORM_TOLERANCE):
        # the same checks one field at a time, in order, for the reason (or none: a sum
        # that overflowed)
        problem = (vector_problem(pose_values[0:3], "pose.position")
                   or quaternion_problem(quaternion, "pose.orientation")
                   or vector_problem(twist_values[0:3], "twist.linear")
                   or vector_problem(twist_values[3:6], "twist.angular"))
        if problem:
            raise InvalidMessage(problem)
    return _tuple_new(Measurement, (pose_values[0:3], quaternion, twist_values[0:3],
                                    twist_values[3:6]))


def measurement_from_stamped(pose: Stamped, twist: Stamped) -> Measurement:
    """Decoded plant/pose + plant/twist -> core Measurement; InvalidMessage on bad content."""
    return checked_measurement(pose.values, twist.values)


def setpoint_errors(setpoint: MotionSetpoint) -> tuple[float, float, float]:
    """(φ1, φ2, ṡ_des − ṡ), the trajectory/error vector, once velocity, acceleration and
    these errors are checked finite (InvalidMessage otherwise)."""
    return _setpoint_floats(setpoint)[2]


def _setpoint_floats(setpoint: MotionSetpoint
                     ) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """(velocity, acceleration, errors) as float tuples, each checked finite."""
    velocity = _finite_floats(setpoint.velocity, "velocity setpoint")
    acceleration = _finite_floats(setpoint.acceleration, "acceleration setpoint")
    errors = _finite_floats((setpoint.phi1, setpoint.phi2, setpoint.speed_error),
                            "path error")
    return velocity, acceleration, errors


def setpoint_to_cdr(setpoint: MotionSetpoint, t_ns: int, frame_id: str
                    ) -> tuple[bytes, bytes, bytes]:
    """trajectory/velocity_setpoint, accel_setpoint and error bytes: the linear parts carry
    the vectors, the angular parts zero, the error x = φ1, y = φ2, z = ṡ_des − ṡ
    (InvalidMessage if not finite: nothing is published then)."""
    velocity, acceleration, errors = _setpoint_floats(setpoint)
    return (_encode_stamped(t_ns, frame_id, velocity + _ZERO3),
            _encode_stamped(t_ns, frame_id, acceleration + _ZERO3),
            _encode_stamped(t_ns, frame_id, errors))


_ZERO3 = (0.0, 0.0, 0.0)


def linear_velocity_from_stamped(twist: Stamped) -> tuple[float, ...]:
    """Linear velocity (m/s, world) of decoded plant/twist."""
    return _checked_floats(twist.values[0:3], "twist.linear")


def velocity_setpoint_from_stamped(msg: Stamped) -> tuple[float, ...]:
    """v_d (m/s, world) of decoded trajectory/velocity_setpoint."""
    return _checked_floats(msg.values[0:3], "velocity_setpoint.linear")


def accel_setpoint_from_stamped(msg: Stamped) -> tuple[float, ...]:
    """Feed-forward acceleration (m/s², world) of decoded trajectory/accel_setpoint."""
    return _checked_floats(msg.values[0:3], "accel_setpoint.linear")


def force_to_cdr(force: np.ndarray | Sequence[float], t_ns: int, frame_id: str) -> bytes:
    """control/force bytes: force (N) in ``frame_id`` (world), zero torque."""
    return _encode_stamped(t_ns, frame_id, _finite_floats(force, "force") + _ZERO3)


def torque_to_cdr(torque: np.ndarray | Sequence[float], t_ns: int, frame_id: str) -> bytes:
    """control/torque bytes: torque (N·m) in ``frame_id`` (body), zero force."""
    return _encode_stamped(t_ns, frame_id, _ZERO3 + _finite_floats(torque, "torque"))


def force_values_of(msg: Stamped) -> tuple[float, ...]:
    """Force (N, world) of decoded control/force, unchecked (the plant's gate judges it)."""
    return msg.values[0:3]


def torque_values_of(msg: Stamped) -> tuple[float, ...]:
    """Torque (N·m, body) of decoded control/torque, unchecked (the plant's gate judges it)."""
    return msg.values[3:6]


def attitude_setpoint_to_cdr(quaternion: np.ndarray, t_ns: int = 0, frame_id: str = "world"
                             ) -> bytes:
    """attitude/setpoint bytes for a target quaternion (x, y, z, w, body→world)."""
    return _encode_stamped(t_ns, frame_id, tuple(float(v) for v in quaternion))
