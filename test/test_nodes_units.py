"""Node plumbing without a running graph: stamp pairing, message conversions, path markers,
parameter descriptors."""
from __future__ import annotations

import math

import messages as conversions
import numpy as np
import pytest

from trajstab_ros.contract import codec
from trajstab_ros.core import schema
from trajstab_ros.core.curves import sample_path
from trajstab_ros.core.guidance import MotionSetpoint
from trajstab_ros.core.paths import Circle, Cylinder, Line, PlanarPath, Plane, SpaceCurve
from trajstab_ros.core.plant import Measurement
from trajstab_ros.nodes.lockstep import StampPairer
from trajstab_ros.nodes.markers import path_markers
from trajstab_ros.nodes.parameters import descriptor_for

# --------------------------------------------------------------------------- pairing


def test_pairer_completes_once_per_stamp_in_any_order() -> None:
    pairer = StampPairer(("pose", "twist"))
    assert pairer.add("twist", 10, "t10") is None
    assert pairer.add("pose", 20, "p20") is None  # a newer stamp may start early
    assert pairer.add("pose", 10, "p10") == {"pose": "p10", "twist": "t10"}
    assert pairer.add("twist", 20, "t20") == {"pose": "p20", "twist": "t20"}
    assert pairer.stats.completed == 2
    assert pairer.pending == 0


def test_pairer_ignores_duplicates_and_stale_stamps() -> None:
    pairer = StampPairer(("a", "b"))
    pairer.add("a", 5, 1)
    assert pairer.add("a", 5, 2) is None  # same slot, same stamp: duplicate
    assert pairer.add("b", 5, 3) == {"a": 1, "b": 3}  # the first one is kept
    # A redelivered (latched) sample of an answered stamp never completes again.
    assert pairer.add("a", 5, 4) is None
    assert pairer.add("b", 5, 5) is None
    assert pairer.add("a", 3, 6) is None
    assert pairer.stats.duplicate == 1
    assert pairer.stats.stale == 3
    assert pairer.pending == 0


def test_pairer_abandons_older_incomplete_stamps() -> None:
    pairer = StampPairer(("a", "b"), max_pending=2)
    pairer.add("a", 1, "a1")  # never completed
    pairer.add("a", 2, "a2")
    pairer.add("a", 3, "a3")  # buffer full: stamp 1 is given up
    assert pairer.stats.abandoned == 1
    assert pairer.add("b", 3, "b3") == {"a": "a3", "b": "b3"}
    assert pairer.stats.abandoned == 2  # stamp 2 can no longer complete
    assert pairer.add("b", 2, "b2") is None
    with pytest.raises(KeyError):
        pairer.add("c", 4, None)


# --------------------------------------------------------------------------- conversions


def test_state_round_trip_is_exact() -> None:
    rng = np.random.default_rng(1)
    quaternion = rng.normal(size=4)
    quaternion /= np.linalg.norm(quaternion)
    measurement = Measurement(rng.normal(size=3), quaternion, rng.normal(size=3),
                              rng.normal(size=3))
    t_ns = 12_345_678_901
    pose, twist = conversions.measurement_to_msgs(measurement, t_ns, "world")
    assert conversions.stamp_to_ns(pose.header.stamp) == t_ns
    assert (pose.header.stamp.sec, pose.header.stamp.nanosec) == (12, 345_678_901)
    assert pose.header.frame_id == twist.header.frame_id == "world"
    back = conversions.measurement_from_msgs(pose, twist)
    for name in ("position", "quaternion", "linear_velocity", "angular_velocity"):
        np.testing.assert_array_equal(getattr(back, name), getattr(measurement, name))


def test_invalid_state_messages_name_the_field() -> None:
    measurement = Measurement(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3),
                              np.zeros(3))
    pose, twist = conversions.measurement_to_msgs(measurement, 0, "world")
    twist.twist.linear.y = math.nan
    with pytest.raises(conversions.InvalidMessage, match="twist.linear"):
        conversions.measurement_from_msgs(pose, twist)
    twist.twist.linear.y = 0.0
    pose.pose.orientation.w = 0.5  # |q| = 0.5
    with pytest.raises(conversions.InvalidMessage, match="unit quaternion"):
        conversions.measurement_from_msgs(pose, twist)


def test_setpoint_messages_carry_the_stamp_and_refuse_nan() -> None:
    setpoint = MotionSetpoint(np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]),
                              phi1=0.5, phi2=-0.25, speed_error=0.125)
    velocity, accel, error = conversions.setpoint_to_msgs(setpoint, 7_000_000, "world")
    assert {conversions.stamp_to_ns(m.header.stamp) for m in (velocity, accel, error)} == {
        7_000_000}
    np.testing.assert_array_equal(conversions.velocity_setpoint_from_msg(velocity),
                                  setpoint.velocity)
    np.testing.assert_array_equal(conversions.accel_setpoint_from_msg(accel),
                                  setpoint.acceleration)
    assert (error.vector.x, error.vector.y, error.vector.z) == (0.5, -0.25, 0.125)
    bad = MotionSetpoint(np.array([1.0, math.inf, 0.0]), np.zeros(3), 0.0, 0.0, 0.0)
    with pytest.raises(conversions.InvalidMessage, match="velocity setpoint"):
        conversions.setpoint_to_msgs(bad, 0, "world")
    with pytest.raises(codec.InvalidMessage, match="torque is not finite"):
        codec.torque_to_cdr(np.array([math.nan, 0.0, 0.0]), 0, "body")


# --------------------------------------------------------------------------- markers


def _residual(path, points: np.ndarray) -> float:
    if isinstance(path, PlanarPath):
        values = [path.phi.value(p[:2]) / np.linalg.norm(path.phi.gradient(p[:2]))
                  for p in points]
    else:
        values = [max(abs(path.phi1.value(p)) / np.linalg.norm(path.phi1.gradient(p)),
                      abs(path.phi2.value(p)) / np.linalg.norm(path.phi2.gradient(p)))
                  for p in points]
    return float(np.max(np.abs(values)))


@pytest.mark.parametrize("path, closed, length", [
    (PlanarPath("phi1", Circle((-7.0, -5.0), 2.5)), True, 2 * math.pi * 2.5),
    (PlanarPath("phi3", Circle((10.0, 10.0), 6.0)), True, 2 * math.pi * 6.0),
    (PlanarPath("phi2", Line(math.pi / 3, 1.4)), False, None),
    # The seed's space curve: an ellipse with semi-axes 20 and 20·√2.
    (SpaceCurve("curve", Cylinder((0.0, 0.0), 20.0), Plane((0.0, 1.0, 1.0), -10.0)), True,
     None),
])
def test_sampled_paths_lie_on_the_curve(path, closed: bool, length: float | None) -> None:
    points = sample_path(path, step=0.25, extent=100.0)
    assert len(points) > 20
    assert _residual(path, points) < 1e-8  # metres from the curve
    gaps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert gaps.max() < 0.5
    if closed:
        np.testing.assert_array_equal(points[0], points[-1])
    else:
        assert np.abs(points[[0, -1]]).max() > 90.0  # traced to the box both ways
    if length is not None:
        assert gaps.sum() == pytest.approx(length, rel=2e-3)
    if isinstance(path, PlanarPath):
        assert np.all(points[:, 2] == 0.0)


def test_markers_one_line_strip_per_segment() -> None:
    paths = [("phi1", PlanarPath("phi1", Circle((-7.0, -5.0), 2.5))),
             ("phi2", PlanarPath("phi2", Line(math.pi / 3, 1.4)))]
    array = path_markers(paths, "world")
    delete_all, *strips = array.markers
    assert delete_all.action == delete_all.DELETEALL
    assert [m.text for m in strips] == ["phi1", "phi2"]
    assert [m.id for m in strips] == [0, 1]
    assert all(m.type == m.LINE_STRIP and m.header.frame_id == "world" and m.points
               for m in strips)


# --------------------------------------------------------------------------- descriptors


def test_descriptors_carry_ranges_units_and_read_only() -> None:
    specs = schema.node_specs(schema.PLANT)
    dt = descriptor_for(specs["dt"])
    assert dt.read_only
    assert dt.floating_point_range[0].from_value == 0.0
    assert dt.floating_point_range[0].to_value == 1.0
    assert "unit: s" in dt.additional_constraints
    mass = descriptor_for(specs["mass"])
    assert not mass.read_only and mass.description
    assert mass.floating_point_range[0].to_value == math.inf
    waits = descriptor_for(specs["wait_for_subscribers"])
    assert (waits.integer_range[0].from_value, waits.integer_range[0].to_value) == (0, 1000)
    inertia = descriptor_for(specs["inertia"])
    assert "length: 3 or 9" in inertia.additional_constraints
    law = descriptor_for(schema.node_specs(schema.ATTITUDE_CONTROLLER)["law"])
    assert "one of: q2, q3" in law.additional_constraints
