"""The chain codec (contract.codec) against rclpy's serialisation, for every chain type.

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

from trajstab_ros.contract import codec, topics


def _xyz(v):
    return [v.x, v.y, v.z]


def _set_xyz(v, values) -> None:
    v.x, v.y, v.z = values


def _set_xyzw(q, values) -> None:
    q.x, q.y, q.z, q.w = values


#: type -> (a contract topic of that type, values of a message, set values on a message)
TYPES = {
    PoseStamped: (topics.PLANT_POSE,
                  lambda m: _xyz(m.pose.position) + _xyz(m.pose.orientation)
                  + [m.pose.orientation.w],
                  lambda m, v: (_set_xyz(m.pose.position, v[:3]),
                                _set_xyzw(m.pose.orientation, v[3:]))),
    TwistStamped: (topics.PLANT_TWIST,
                   lambda m: _xyz(m.twist.linear) + _xyz(m.twist.angular),
                   lambda m, v: (_set_xyz(m.twist.linear, v[:3]),
                                 _set_xyz(m.twist.angular, v[3:]))),
    AccelStamped: (topics.ACCEL_SETPOINT,
                   lambda m: _xyz(m.accel.linear) + _xyz(m.accel.angular),
                   lambda m, v: (_set_xyz(m.accel.linear, v[:3]),
                                 _set_xyz(m.accel.angular, v[3:]))),
    WrenchStamped: (topics.FORCE,
                    lambda m: _xyz(m.wrench.force) + _xyz(m.wrench.torque),
                    lambda m, v: (_set_xyz(m.wrench.force, v[:3]),
                                  _set_xyz(m.wrench.torque, v[3:]))),
    Vector3Stamped: (topics.PATH_ERROR, lambda m: _xyz(m.vector),
                     lambda m, v: _set_xyz(m.vector, v)),
    QuaternionStamped: (topics.ATTITUDE_SETPOINT,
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
    doubles = codec.doubles_of(TYPES[cls][0])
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
    decoded = codec.decode(TYPES[cls][0], theirs)
    assert (decoded.stamp_ns, decoded.frame_id) == (stamp_ns, frame_id)
    assert bits(decoded.values) == bits(values)
    assert codec.decode_stamp(theirs) == stamp_ns

    # ours -> rclpy, and the same bytes up to the padding
    ours = codec.encode(TYPES[cls][0], stamp_ns, frame_id, values)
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
    for cls, (topic, _, _) in TYPES.items():
        values = [0.5 + i for i in range(codec.doubles_of(topic))]
        theirs = serialize_message(make(cls, 3, 7, frame_id, values))
        ours = codec.encode(topic, 3_000_000_007, frame_id, values)
        assert len(ours) == len(theirs), (cls.__name__, length)
        assert codec.decode(topic, theirs) == (3_000_000_007, frame_id, tuple(values))
        assert deserialize_message(ours, cls) == make(cls, 3, 7, frame_id, values)


@given(sec=secs, nanosec=nanosecs)
def test_clock_is_rclpys(sec, nanosec) -> None:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = sec, nanosec
    stamp_ns = sec * 1_000_000_000 + nanosec
    assert codec.encode_clock(stamp_ns) == serialize_message(msg)
    assert codec.decode_stamp(serialize_message(msg)) == stamp_ns
    assert codec.decode_clock(serialize_message(msg)) == stamp_ns
    assert codec.encode_clock_many(np.array([stamp_ns])) == [serialize_message(msg)]


@settings(max_examples=50, deadline=None)
@given(frame_id=frame_ids, rows=st.integers(1, 5), data=st.data())
def test_whole_topic_codec_equals_the_per_message_one(frame_id, rows, data) -> None:
    stamps = np.array(data.draw(st.lists(st.integers(0, 2**40), min_size=rows,
                                         max_size=rows)), dtype=np.int64)
    values = np.array(data.draw(st.lists(st.lists(any_float, min_size=6, max_size=6),
                                         min_size=rows, max_size=rows)))
    many = codec.encode_many(topics.FORCE, stamps, values, frame_id)
    assert many == [codec.encode(topics.FORCE, int(t), frame_id, row.tolist())
                    for t, row in zip(stamps, values, strict=True)]
    theirs = [serialize_message(make(WrenchStamped, *divmod(int(t), 10**9), frame_id,
                                     row.tolist())) for t, row in zip(stamps, values,
                                                                       strict=True)]
    decoded_stamps, decoded = codec.decode_many(topics.FORCE, theirs)
    assert decoded_stamps.tolist() == stamps.tolist()
    assert bits(decoded.ravel()) == bits(values.ravel())


def test_mixed_layouts_are_decoded_one_by_one() -> None:
    mixed = [serialize_message(Vector3Stamped()),
             serialize_message(make(Vector3Stamped, 1, 2, "world", [1.0, 2.0, 3.0]))]
    assert [codec.decode(topics.PATH_ERROR, data).frame_id for data in mixed] == ["", "world"]
    stamps, values = codec.decode_many(topics.PATH_ERROR, mixed)
    assert stamps.tolist() == [0, 1_000_000_002]
    assert values.tolist() == [[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]


def test_big_endian_cdr_decodes() -> None:
    """Another DDS vendor may send big-endian CDR (encapsulation 00 00)."""
    data = struct.pack(">4siII6s6x3d", b"\0\0\0\0", 4, 5, 6, b"world\0", 1.5, -2.0, 3.25)
    assert codec.decode(topics.PATH_ERROR, data) == (4_000_000_005, "world", (1.5, -2.0, 3.25))
    assert codec.decode_stamp(data) == 4_000_000_005


@pytest.mark.parametrize("data, topic, problem", [
    (b"", topics.PATH_ERROR, "not a CDR message"),
    (b"\x00\x05\x00\x00" + bytes(40), topics.PATH_ERROR,
     "not a CDR message"),  # unknown encapsulation
    (serialize_message(Vector3Stamped())[:-1], topics.PATH_ERROR,
     "are not a header"),  # truncated
    (serialize_message(Vector3Stamped()), topics.FORCE, "are not a header"),  # another layout
    (struct.pack("<4siII", b"\0\1\0\0", 0, 0, 2**31) + bytes(24), topics.PATH_ERROR,
     "are not a header"),
])
def test_bad_bytes_raise_a_cdr_error_that_names_the_topic_and_says_why(data, topic,
                                                                       problem) -> None:
    with pytest.raises(codec.CdrError, match=f"^{topic.name}: .*{problem}"):
        codec.decode(topic, data)


def test_an_unencodable_stamp_or_a_wrong_count_is_a_cdr_error() -> None:
    with pytest.raises(codec.CdrError, match="cannot encode stamp"):
        codec.encode(topics.PATH_ERROR, 2**31 * 1_000_000_000, "world", [0.0, 0.0, 0.0])
    with pytest.raises(codec.CdrError, match="2 values, the layout has 3"):
        codec.encode(topics.PATH_ERROR, 0, "world", [0.0, 0.0])
    with pytest.raises(codec.CdrError, match="not a fixed-layout chain message"):
        codec.decode(topics.SEGMENT, b"")


def test_whole_topics_equal_rclpy_for_every_frame_id_length() -> None:
    """(Moved from test_cli: the bag side of the codec.) Poses of 5 stamps, 4 frame_ids."""
    from std_msgs.msg import Header

    rng = np.random.default_rng(5)
    for frame in ("", "w", "world", "a_longer_frame_id"):
        messages = []
        for k in range(5):
            values = rng.normal(size=7).tolist()
            messages.append((make(PoseStamped, k, 999_999_999 - k, frame, values), values))
        serialized = [serialize_message(m) for m, _ in messages]
        stamps, decoded = codec.decode_many(topics.PLANT_POSE, serialized)
        assert stamps.tolist() == [k * 10**9 + 999_999_999 - k for k in range(5)]
        np.testing.assert_array_equal(decoded, np.array([v for _, v in messages]))
        encoded = codec.encode_many(topics.PLANT_POSE, stamps, decoded, frame)
        assert [len(data) for data in encoded] == [len(data) for data in serialized]
        assert [deserialize_message(data, PoseStamped) for data in encoded] == \
            [m for m, _ in messages]
    mixed = [serialize_message(Vector3Stamped()),
             serialize_message(Vector3Stamped(header=Header(frame_id="world")))]
    assert codec.decode_many(topics.PATH_ERROR, mixed)[0].tolist() == [0, 0]
