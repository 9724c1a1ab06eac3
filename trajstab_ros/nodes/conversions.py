"""Messages <-> numpy / core dataclasses, as typed messages or as CDR bytes.

The lockstep chain runs on CDR bytes (raw subscriptions, bytes published): the
``*_cdr`` / ``*_from_stamped`` functions give the fields their meaning on top of the
ROS-free codec ``trajstab_ros.cdr`` (which only does bytes <-> stamp, frame_id, floats).
The typed-message functions are kept for tests and tools; both go through the same checks.

Stamps are integer nanoseconds everywhere (t_k = k·dt_ns), so the graph and the reference
loop see identical times. Incoming vectors are checked with ``core.validation`` (the checks
the reference loop uses too): a NaN, an inf or a non-unit quaternion raises
``InvalidMessage`` naming the message field, so it never reaches a law. Outgoing vectors
are checked too (``require_finite``): no NaN leaves a node.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import (
    AccelStamped,
    PoseStamped,
    Quaternion,
    TwistStamped,
    Vector3,
    Vector3Stamped,
    WrenchStamped,
)

from trajstab_ros import cdr
from trajstab_ros.cdr import Stamped
from trajstab_ros.core.guidance import MotionSetpoint
from trajstab_ros.core.plant import Measurement, join_ns, split_ns
from trajstab_ros.core.validation import quaternion_problem, vector_problem


class InvalidMessage(ValueError):
    """An incoming message that cannot be used; the text names the field and the problem."""


# ---------------------------------------------------------------- time

def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return join_ns(stamp.sec, stamp.nanosec)


def ns_to_stamp(t_ns: int) -> Time:
    """Integer nanoseconds (>= 0) -> builtin_interfaces/Time."""
    sec, nanosec = split_ns(int(t_ns))
    return Time(sec=sec, nanosec=nanosec)


# ---------------------------------------------------------------- vectors

def vector3_values(vector: Vector3) -> np.ndarray:
    """A Vector3-like message (x, y, z) -> array (3,), unchecked (may hold NaN/inf)."""
    return np.array((vector.x, vector.y, vector.z))


def checked_vector(values, field: str) -> np.ndarray:
    """Three values (x, y, z) -> array (3,); InvalidMessage naming ``field`` if not finite."""
    array = np.array(values, dtype=float)
    problem = vector_problem(array, field)
    if problem:
        raise InvalidMessage(problem)
    return array


def checked_quaternion(values, field: str) -> np.ndarray:
    """Four values (x, y, z, w) -> array; InvalidMessage if not finite or not unit."""
    q = np.array(values, dtype=float)
    problem = quaternion_problem(q, field)
    if problem:
        raise InvalidMessage(problem)
    return q


def vector3_to_array(vector: Vector3, field: str) -> np.ndarray:
    """A Vector3-like message (x, y, z) -> array (3,); InvalidMessage if not finite."""
    return checked_vector((vector.x, vector.y, vector.z), field)


def array_to_vector3(values: np.ndarray, out: Vector3 | None = None) -> Vector3:
    """Array (3,) -> Vector3 (or fill ``out``, which may be a Point)."""
    out = Vector3() if out is None else out
    out.x, out.y, out.z = float(values[0]), float(values[1]), float(values[2])
    return out


def quaternion_to_array(quaternion: Quaternion, field: str) -> np.ndarray:
    """Quaternion message -> array (x, y, z, w); InvalidMessage if not finite or not unit."""
    return checked_quaternion((quaternion.x, quaternion.y, quaternion.z, quaternion.w), field)


def array_to_quaternion(q_xyzw: np.ndarray, out: Quaternion | None = None) -> Quaternion:
    """Array (x, y, z, w) -> Quaternion message."""
    out = Quaternion() if out is None else out
    out.x, out.y, out.z, out.w = (float(q_xyzw[0]), float(q_xyzw[1]), float(q_xyzw[2]),
                                  float(q_xyzw[3]))
    return out


def require_finite(values: np.ndarray, what: str) -> np.ndarray:
    """``values`` unchanged if all finite; else InvalidMessage naming ``what``.

    Nodes call this on every computed output before publishing (no NaN leaves a node)."""
    if not np.all(np.isfinite(values)):
        raise InvalidMessage(f"{what} is not finite: {np.asarray(values).tolist()}")
    return values


# ---------------------------------------------------------------- plant state

def measurement_to_msgs(measurement: Measurement, t_ns: int,
                        frame_id: str) -> tuple[PoseStamped, TwistStamped]:
    """The state as plant/pose and plant/twist (both in ``frame_id``, angular velocity world)."""
    stamp = ns_to_stamp(t_ns)
    pose = PoseStamped()
    pose.header.stamp = stamp
    pose.header.frame_id = frame_id
    array_to_vector3(measurement.position, pose.pose.position)
    array_to_quaternion(measurement.quaternion, pose.pose.orientation)
    twist = TwistStamped()
    twist.header.stamp = stamp
    twist.header.frame_id = frame_id
    array_to_vector3(measurement.linear_velocity, twist.twist.linear)
    array_to_vector3(measurement.angular_velocity, twist.twist.angular)
    return pose, twist


def checked_measurement(pose_values, twist_values) -> Measurement:
    """plant/pose values (position, orientation x y z w) + plant/twist values (linear,
    angular) -> core Measurement; InvalidMessage naming the first bad field."""
    return Measurement(
        position=checked_vector(pose_values[0:3], "pose.position"),
        quaternion=checked_quaternion(pose_values[3:7], "pose.orientation"),
        linear_velocity=checked_vector(twist_values[0:3], "twist.linear"),
        angular_velocity=checked_vector(twist_values[3:6], "twist.angular"),
    )


def measurement_from_msgs(pose: PoseStamped, twist: TwistStamped) -> Measurement:
    """plant/pose + plant/twist -> core Measurement; InvalidMessage on bad content."""
    p, q = pose.pose.position, pose.pose.orientation
    v, w = twist.twist.linear, twist.twist.angular
    return checked_measurement((p.x, p.y, p.z, q.x, q.y, q.z, q.w),
                               (v.x, v.y, v.z, w.x, w.y, w.z))


# ---------------------------------------------------------------- setpoints and commands

def setpoint_errors(setpoint: MotionSetpoint) -> np.ndarray:
    """(φ1, φ2, ṡ_des − ṡ), the trajectory/error vector, once velocity, acceleration and
    these errors are checked finite (InvalidMessage otherwise)."""
    require_finite(setpoint.velocity, "velocity setpoint")
    require_finite(setpoint.acceleration, "acceleration setpoint")
    errors = np.array((setpoint.phi1, setpoint.phi2, setpoint.speed_error))
    return require_finite(errors, "path error")


def setpoint_to_msgs(setpoint: MotionSetpoint, t_ns: int, frame_id: str,
                     ) -> tuple[TwistStamped, AccelStamped, Vector3Stamped]:
    """trajectory/velocity_setpoint, trajectory/accel_setpoint and trajectory/error.

    The error carries x = φ1, y = φ2, z = ṡ_des - ṡ. Raises InvalidMessage if the setpoint
    is not finite (nothing is published then)."""
    errors = setpoint_errors(setpoint)
    stamp = ns_to_stamp(t_ns)
    velocity = TwistStamped()
    velocity.header.stamp = stamp
    velocity.header.frame_id = frame_id
    array_to_vector3(setpoint.velocity, velocity.twist.linear)
    accel = AccelStamped()
    accel.header.stamp = stamp
    accel.header.frame_id = frame_id
    array_to_vector3(setpoint.acceleration, accel.accel.linear)
    error = Vector3Stamped()
    error.header.stamp = stamp
    error.header.frame_id = frame_id
    array_to_vector3(errors, error.vector)
    return velocity, accel, error


def velocity_setpoint_from_msg(msg: TwistStamped) -> np.ndarray:
    """v_d (m/s, world) of trajectory/velocity_setpoint."""
    return vector3_to_array(msg.twist.linear, "velocity_setpoint.linear")


def accel_setpoint_from_msg(msg: AccelStamped) -> np.ndarray:
    """Feed-forward acceleration (m/s², world) of trajectory/accel_setpoint."""
    return vector3_to_array(msg.accel.linear, "accel_setpoint.linear")


def force_to_msg(force: np.ndarray, t_ns: int, frame_id: str) -> WrenchStamped:
    """control/force: force (N) in ``frame_id`` (world), zero torque."""
    require_finite(force, "force")
    msg = WrenchStamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    array_to_vector3(force, msg.wrench.force)
    return msg


def torque_to_msg(torque: np.ndarray, t_ns: int, frame_id: str) -> WrenchStamped:
    """control/torque: torque (N·m) in ``frame_id`` (body), zero force."""
    require_finite(torque, "torque")
    msg = WrenchStamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    array_to_vector3(torque, msg.wrench.torque)
    return msg


def force_values(msg: WrenchStamped) -> np.ndarray:
    """Force (N, world) of control/force, unchecked: the plant's command gate judges it."""
    return vector3_values(msg.wrench.force)


def torque_values(msg: WrenchStamped) -> np.ndarray:
    """Torque (N·m, body) of control/torque, unchecked: the plant's command gate judges it."""
    return vector3_values(msg.wrench.torque)


def force_from_msg(msg: WrenchStamped) -> np.ndarray:
    """Force (N, world) of control/force."""
    return vector3_to_array(msg.wrench.force, "force")


def torque_from_msg(msg: WrenchStamped) -> np.ndarray:
    """Torque (N·m, body) of control/torque."""
    return vector3_to_array(msg.wrench.torque, "torque")


# ---------------------------------------------------------------- CDR bytes (the lockstep chain)
# Same meaning and checks as the typed functions above; layouts in trajstab_ros.cdr.

def decode(data: bytes, doubles: int, topic: str) -> Stamped:
    """Stamp, frame_id and values of a chain message; InvalidMessage naming ``topic`` if the
    bytes are not that layout."""
    try:
        return cdr.decode_stamped(data, doubles)
    except cdr.CdrError as error:
        raise InvalidMessage(f"{topic}: {error}") from None


def decode_pose(data: bytes) -> Stamped:
    """plant/pose bytes (PoseStamped): values position x y z, orientation x y z w."""
    return decode(data, cdr.POSE_STAMPED, "plant/pose")


def decode_twist(data: bytes) -> Stamped:
    """plant/twist bytes (TwistStamped): values linear x y z, angular x y z (world)."""
    return decode(data, cdr.TWIST_STAMPED, "plant/twist")


def decode_velocity_setpoint(data: bytes) -> Stamped:
    """trajectory/velocity_setpoint bytes (TwistStamped)."""
    return decode(data, cdr.TWIST_STAMPED, "trajectory/velocity_setpoint")


def decode_accel_setpoint(data: bytes) -> Stamped:
    """trajectory/accel_setpoint bytes (AccelStamped)."""
    return decode(data, cdr.ACCEL_STAMPED, "trajectory/accel_setpoint")


def decode_wrench(data: bytes, topic: str) -> Stamped:
    """control/force or control/torque bytes (WrenchStamped): force x y z, torque x y z."""
    return decode(data, cdr.WRENCH_STAMPED, topic)


def decode_attitude_setpoint(data: bytes) -> Stamped:
    """attitude/setpoint bytes (QuaternionStamped): x y z w."""
    return decode(data, cdr.QUATERNION_STAMPED, "attitude/setpoint")


def measurement_to_cdr(measurement: Measurement, t_ns: int, frame_id: str
                       ) -> tuple[bytes, bytes]:
    """The state as plant/pose and plant/twist bytes (as ``measurement_to_msgs``)."""
    pose = (*measurement.position.tolist(), *measurement.quaternion.tolist())
    twist = (*measurement.linear_velocity.tolist(), *measurement.angular_velocity.tolist())
    return (cdr.encode_stamped(t_ns, frame_id, pose), cdr.encode_stamped(t_ns, frame_id, twist))


def measurement_from_stamped(pose: Stamped, twist: Stamped) -> Measurement:
    """Decoded plant/pose + plant/twist -> core Measurement; InvalidMessage on bad content."""
    return checked_measurement(pose.values, twist.values)


def setpoint_to_cdr(setpoint: MotionSetpoint, t_ns: int, frame_id: str
                    ) -> tuple[bytes, bytes, bytes]:
    """trajectory/velocity_setpoint, accel_setpoint and error bytes (as ``setpoint_to_msgs``:
    linear parts carry the vectors, angular parts zero; InvalidMessage if not finite)."""
    errors = setpoint_errors(setpoint)
    zero = (0.0, 0.0, 0.0)
    return (cdr.encode_stamped(t_ns, frame_id, (*setpoint.velocity.tolist(), *zero)),
            cdr.encode_stamped(t_ns, frame_id, (*setpoint.acceleration.tolist(), *zero)),
            cdr.encode_stamped(t_ns, frame_id, errors.tolist()))


def linear_velocity_from_stamped(twist: Stamped) -> np.ndarray:
    """Linear velocity (m/s, world) of decoded plant/twist."""
    return checked_vector(twist.values[0:3], "twist.linear")


def velocity_setpoint_from_stamped(msg: Stamped) -> np.ndarray:
    """v_d (m/s, world) of decoded trajectory/velocity_setpoint."""
    return checked_vector(msg.values[0:3], "velocity_setpoint.linear")


def accel_setpoint_from_stamped(msg: Stamped) -> np.ndarray:
    """Feed-forward acceleration (m/s², world) of decoded trajectory/accel_setpoint."""
    return checked_vector(msg.values[0:3], "accel_setpoint.linear")


def force_to_cdr(force: np.ndarray, t_ns: int, frame_id: str) -> bytes:
    """control/force bytes: force (N) in ``frame_id`` (world), zero torque."""
    require_finite(force, "force")
    return cdr.encode_stamped(t_ns, frame_id, (*force.tolist(), 0.0, 0.0, 0.0))


def torque_to_cdr(torque: np.ndarray, t_ns: int, frame_id: str) -> bytes:
    """control/torque bytes: torque (N·m) in ``frame_id`` (body), zero force."""
    require_finite(torque, "torque")
    return cdr.encode_stamped(t_ns, frame_id, (0.0, 0.0, 0.0, *torque.tolist()))


def force_values_of(msg: Stamped) -> np.ndarray:
    """Force (N, world) of decoded control/force, unchecked (the plant's gate judges it)."""
    return np.array(msg.values[0:3])


def torque_values_of(msg: Stamped) -> np.ndarray:
    """Torque (N·m, body) of decoded control/torque, unchecked (the plant's gate judges it)."""
    return np.array(msg.values[3:6])


def clock_to_cdr(t_ns: int) -> bytes:
    """/clock bytes (rosgraph_msgs/Clock) of ``t_ns``."""
    return cdr.encode_clock(t_ns)
