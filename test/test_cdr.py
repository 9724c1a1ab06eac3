"""trajstab_ros.cdr against rclpy's own serialisation, for every chain message type.

Our bytes must deserialise with rclpy to the same message, and equal rclpy's bytes except
the alignment padding (rmw leaves it uninitialised; ours is zero); rclpy's bytes must
decode to the message's stamp, frame_id and values. Hypothesis varies values (any float64
incl. NaN/inf, which the codec carries bit for bit: rejecting them is core.validation's
job), stamps and frame_ids of 0..20 characters (every padding case: the doubles start at
a multiple of 8 after the 4-byte encapsulation).
"""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from geometry_msgs.msg import (
    AccelStamped,
    PoseStamped,
    QuaternionStamped,
    TwistStamped,
    Vector3Stamped,
    WrenchStamped,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock

from trajstab_ros import cdr


def _xyz(v):
    return [v.x, v.y, v.z]


def _set_xyz(v, values) -> None:
    v.x, v.y, v.z = values


def _set_xyzw(q, values) -> None:
    q.x, q.y, q.z, q.w = values


#: type -> (doubles, values of a message, set values on a message)
TYPES = {
    PoseStamped: (cdr.POSE_STAMPED,
                  lambda m: _xyz(m.pose.position) + _xyz(m.pose.orientation)
                  + [m.pose.orientation.w],
                  lambda m, v: (_set_xyz(m.pose.position, v[:3]),
                                _set_xyzw(m.pose.orientation, v[3:]))),
    TwistStamped: (cdr.TWIST_STAMPED,
                   lambda m: _xyz(m.twist.linear) + _xyz(m.twist.angular),
                   lambda m, v: (_set_xyz(m.twist.linear, v[:3]),
                                 _set_xyz(m.twist.angular, v[3:]))),
    AccelStamped: (cdr.ACCEL_STAMPED,
                   lambda m: _xyz(m.accel.linear) + _xyz(m.accel.angular),
                   lambda m, v: (_set_xyz(m.accel.linear, v[:3]),
                                 _set_xyz(m.accel.angular, v[3:]))),
    WrenchStamped: (cdr.WRENCH_STAMPED,
                    lambda m: _xyz(m.wrench.force) + _xyz(m.wrench.torque),
                    lambda m, v: (_set_xyz(m.wrench.force, v[:3]),
                                  _set_xyz(m.wrench.torque, v[3:]))),
    Vector3Stamped: (cdr.VECTOR3_STAMPED, lambda m: _xyz(m.vector),
                     lambda m, v: _set_xyz(m.vector, v)),
    QuaternionStamped: (cdr.QUATERNION_STAMPED,
                        lambda m: _xyz(m.quaternion) + [m.quaternion.w],
                        lambda m, v: _set_xyzw(m.quaternion, v)),
}

frame_ids = st.text(st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)),
                    max_size=20)
secs = st.integers(0, 2**31 - 1)
nanosecs = st.integers(0, 999_999_999)
any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)


def make(cls, sec: int, nanosec: int, frame_id: str, values: list[float]):
    msg = cls()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = frame_id
    TYPES[cls][2](msg, values)
    return msg


def bits(values) -> list[int]:
    """float64s as their bit patterns (NaN == NaN, -0.0 != 0.0)."""
    return np.array(values, dtype="<f8").view("<u8").tolist()


def padding_mask(frame_id: str, length: int) -> np.ndarray:
    """True at the bytes that carry data (not alignment padding)."""
    string_end = 16 + len(frame_id.encode("utf-8")) + 1
    first_double = string_end + (-(string_end - 4)) % 8
    mask = np.ones(length, dtype=bool)
    mask[string_end:first_double] = False
    return mask


def values_for(cls):
    doubles = TYPES[cls][0]
    return st.lists(any_float, min_size=doubles, max_size=doubles)


@pytest.mark.parametrize("cls", list(TYPES), ids=lambda cls: cls.__name__)
@settings(max_examples=150, deadline=None)
@given(data=st.data(), sec=secs, nanosec=nanosecs, frame_id=frame_ids)
def test_round_trips_with_rclpy(cls, data, sec, nanosec, frame_id) -> None:
    values = data.draw(values_for(cls))
    msg = make(cls, sec, nanosec, frame_id, values)
    theirs = serialize_message(msg)
    stamp_ns = sec * 1_000_000_000 + nanosec

    # rclpy's bytes -> ours
    decoded = cdr.decode_stamped(theirs, TYPES[cls][0])
    assert (decoded.stamp_ns, decoded.frame_id) == (stamp_ns, frame_id)
    assert bits(decoded.values) == bits(values)
    assert cdr.decode_stamp(theirs) == stamp_ns

    # ours -> rclpy, and the same bytes up to the padding
    ours = cdr.encode_stamped(stamp_ns, frame_id, values)
    assert len(ours) == len(theirs)
    mask = padding_mask(frame_id, len(ours))
    data_bytes = [bytes(np.frombuffer(b, np.uint8)[mask]) for b in (ours, theirs)]
    assert data_bytes[0] == data_bytes[1]
    back = deserialize_message(ours, cls)
    assert (back.header.stamp.sec, back.header.stamp.nanosec, back.header.frame_id) == (
        sec, nanosec, frame_id)
    assert bits(TYPES[cls][1](back)) == bits(values)
    if all(map(math.isfinite, values)):
        assert back == msg


@pytest.mark.parametrize("length", range(21))
def test_every_frame_id_length_aligns_like_rclpy(length) -> None:
    """0..20 ASCII characters: every residue of the doubles' alignment, for the 3-, 4-, 6-
    and 7-double layouts."""
    frame_id = "abcdefghijklmnopqrstu"[:length]
    for cls, (doubles, _, _) in TYPES.items():
        values = [0.5 + i for i in range(doubles)]
        theirs = serialize_message(make(cls, 3, 7, frame_id, values))
        ours = cdr.encode_stamped(3_000_000_007, frame_id, values)
        assert len(ours) == len(theirs), (cls.__name__, length)
        assert cdr.decode_stamped(theirs, doubles) == (3_000_000_007, frame_id, tuple(values))
        assert deserialize_message(ours, cls) == make(cls, 3, 7, frame_id, values)


@given(sec=secs, nanosec=nanosecs)
def test_clock_is_rclpys(sec, nanosec) -> None:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = sec, nanosec
    stamp_ns = sec * 1_000_000_000 + nanosec
    assert cdr.encode_clock(stamp_ns) == serialize_message(msg)
    assert cdr.decode_stamp(serialize_message(msg)) == stamp_ns
    assert cdr.encode_clock_many(np.array([stamp_ns])) == [serialize_message(msg)]


@settings(max_examples=50, deadline=None)
@given(frame_id=frame_ids, rows=st.integers(1, 5), data=st.data())
def test_whole_topic_codec_equals_the_per_message_one(frame_id, rows, data) -> None:
    stamps = np.array(data.draw(st.lists(st.integers(0, 2**40), min_size=rows,
                                         max_size=rows)), dtype=np.int64)
    values = np.array(data.draw(st.lists(st.lists(any_float, min_size=6, max_size=6),
                                         min_size=rows, max_size=rows)))
    many = cdr.encode_stamped_many(stamps, values, frame_id)
    assert many == [cdr.encode_stamped(int(t), frame_id, row.tolist())
                    for t, row in zip(stamps, values, strict=True)]
    theirs = [serialize_message(make(WrenchStamped, *divmod(int(t), 10**9), frame_id,
                                     row.tolist())) for t, row in zip(stamps, values,
                                                                       strict=True)]
    decoded_stamps, decoded = cdr.decode_stamped_many(theirs, 6)
    assert decoded_stamps.tolist() == stamps.tolist()
    assert bits(decoded.ravel()) == bits(values.ravel())


def test_mixed_layouts_are_left_to_the_per_message_decoder() -> None:
    mixed = [serialize_message(Vector3Stamped()),
             serialize_message(make(Vector3Stamped, 1, 2, "world", [1.0, 2.0, 3.0]))]
    assert cdr.decode_stamped_many(mixed, 3) is None
    assert [cdr.decode_stamped(data, 3).frame_id for data in mixed] == ["", "world"]


def test_big_endian_cdr_decodes() -> None:
    """Another DDS vendor may send big-endian CDR (encapsulation 00 00)."""
    data = struct.pack(">4siII6s6x3d", b"\0\0\0\0", 4, 5, 6, b"world\0", 1.5, -2.0, 3.25)
    assert cdr.decode_stamped(data, 3) == (4_000_000_005, "world", (1.5, -2.0, 3.25))
    assert cdr.decode_stamp(data) == 4_000_000_005


@pytest.mark.parametrize("data, doubles, problem", [
    (b"", 3, "not a CDR message"),
    (b"\x00\x05\x00\x00" + bytes(40), 3, "not a CDR message"),  # unknown encapsulation
    (serialize_message(Vector3Stamped())[:-1], 3, "are not a header"),  # truncated
    (serialize_message(Vector3Stamped()), 6, "are not a header"),  # another layout
    (struct.pack("<4siII", b"\0\1\0\0", 0, 0, 2**31) + bytes(24), 3, "are not a header"),
])
def test_bad_bytes_raise_a_cdr_error_that_says_why(data, doubles, problem) -> None:
    with pytest.raises(cdr.CdrError, match=problem):
        cdr.decode_stamped(data, doubles)


def test_an_unencodable_stamp_is_a_cdr_error() -> None:
    with pytest.raises(cdr.CdrError, match="cannot encode stamp"):
        cdr.encode_stamped(2**31 * 1_000_000_000, "world", [0.0, 0.0, 0.0])
