"""Test helpers: typed rclpy messages <-> numpy / core dataclasses.

The package itself speaks CDR bytes only (``trajstab_ros.contract.codec``); tests build and
read typed messages with these helpers (and rclpy's serializer) to drive the nodes the way a
user's own node would, and to check the codec against rclpy. The checks are the codec's.

Stamps are integer nanoseconds everywhere (t_k = k·dt_ns), so the graph and the reference
loop see identical times. Incoming vectors are checked with ``core.validation`` (the checks
the reference loop uses too): a NaN, an inf or a non-unit quaternion raises
``InvalidMessage`` naming the message field, so it never reaches a law. Outgoing vectors
are checked too (``require_finite``), as the nodes' encoders check theirs.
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

from trajstab_ros.contract.codec import (
    InvalidMessage,
    checked_measurement,
    checked_quaternion,
    checked_vector,
    require_finite,
    setpoint_errors,
)
from trajstab_ros.core.guidance import MotionSetpoint
from trajstab_ros.core.plant import Measurement, join_ns, split_ns

__all__ = ["InvalidMessage", "checked_quaternion", "checked_vector", "require_finite"]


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




def measurement_from_msgs(pose: PoseStamped, twist: TwistStamped) -> Measurement:
    """plant/pose + plant/twist -> core Measurement; InvalidMessage on bad content."""
    p, q = pose.pose.position, pose.pose.orientation
    v, w = twist.twist.linear, twist.twist.angular
    return checked_measurement((p.x, p.y, p.z, q.x, q.y, q.z, q.w),
                               (v.x, v.y, v.z, w.x, w.y, w.z))


# ---------------------------------------------------------------- setpoints and commands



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


