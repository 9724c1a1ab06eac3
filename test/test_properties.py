"""Property-based tests (hypothesis): the message <-> numpy adapters, every core law on random
states (also at and near singular points), the plant step, and the validation checks.

Properties:
- adapters: finite float64 values survive message round trips bit for bit; a non-finite
  value or a non-unit quaternion is refused (InvalidMessage) in both directions, with the
  same tolerance as core.validation;
- laws: finite output for every finite input (also absurd magnitudes), setpoints within
  guidance's hard bounds, ``singular`` set at and near the singular points;
- plant.step: finite state, unit quaternion, for states and commands inside the limits;
- validation: every non-finite input is rejected; the command gate never lets one through.

Deterministic (derandomize) so a failure reproduces; ~100 examples per property.
"""
from __future__ import annotations

import math

import messages as conversions  # noqa: E402 (typed-message helpers of the tests)
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from messages import InvalidMessage  # noqa: E402

from trajstab_ros.contract import codec
from trajstab_ros.core import attitude, guidance, plant, validation
from trajstab_ros.core.guidance import (
    SETPOINT_ACCEL_LIMIT,
    SETPOINT_SPEED_LIMIT,
    FieldGains,
    PassivityGains,
    TaskSpaceGains,
)
from trajstab_ros.core.paths import (
    Circle,
    Cylinder,
    Expression,
    Line,
    PlanarPath,
    Plane,
    SpaceCurve,
    Sphere,
)

FAST = settings(max_examples=100, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])

# --- strategies ----------------------------------------------------------------------------

any_finite = st.floats(allow_nan=False, allow_infinity=False)
moderate = st.floats(-1e3, 1e3, allow_nan=False)
tiny = st.floats(-1e-4, 1e-4, allow_nan=False)
non_finite = st.sampled_from([math.nan, math.inf, -math.inf])


def vectors(elements=any_finite, size: int = 3):
    return st.lists(elements, min_size=size, max_size=size).map(np.array)


@st.composite
def with_one_non_finite(draw, size: int = 3):
    """A vector of finite values with at least one NaN or inf in it."""
    values = draw(st.lists(any_finite, min_size=size, max_size=size))
    for index in draw(st.sets(st.integers(0, size - 1), min_size=1)):
        values[index] = draw(non_finite)
    return np.array(values)


@st.composite
def unit_quaternions(draw):
    q = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
    norm = math.sqrt(float(q @ q))
    assume(norm > 1e-3)
    return q / norm


# the seed's paths and degenerate companions
PHI1 = PlanarPath("phi1", Circle((-7.0, -5.0), 2.5))
PHI2 = PlanarPath("phi2", Line(math.pi / 3, 1.4))
SADDLE = PlanarPath("saddle", Expression("x**2 - y**2 - 1", 2, "saddle"))
SEED_CURVE = SpaceCurve("curve", Cylinder((0.0, 0.0), 20.0), Plane((0.0, 1.0, 1.0), -10.0))
# the sphere and the plane z = 1 touch at (0, 0, 1): parallel normals there
TOUCHING = SpaceCurve("touching", Sphere((0.0, 0.0, 0.0), 1.0), Plane((0.0, 0.0, 1.0), -1.0))

PLANAR_GAINS = [FieldGains(), FieldGains(normalized=True), FieldGains(max_speed=5.0)]


def assert_setpoint_ok(sp: guidance.MotionSetpoint) -> None:
    values = (*sp.velocity, *sp.acceleration, sp.phi1, sp.phi2, sp.speed_error)
    assert all(map(math.isfinite, values)), sp
    assert math.hypot(*sp.velocity) <= SETPOINT_SPEED_LIMIT * (1 + 1e-12)
    assert math.hypot(*sp.acceleration) <= SETPOINT_ACCEL_LIMIT * (1 + 1e-12)
    assert np.shape(sp.velocity) == (3,) and np.shape(sp.acceleration) == (3,)


# --- (a) message <-> numpy adapters --------------------------------------------------------


@FAST
@given(values=vectors())
def test_vectors_round_trip_exactly(values):
    message = conversions.array_to_vector3(values)
    back = conversions.vector3_to_array(message, "v")
    assert back.dtype == np.float64
    np.testing.assert_array_equal(back, values)
    for to_msg, from_msg in ((conversions.force_to_msg, conversions.force_from_msg),
                             (conversions.torque_to_msg, conversions.torque_from_msg)):
        np.testing.assert_array_equal(from_msg(to_msg(values, 5, "world")), values)


@FAST
@given(values=with_one_non_finite())
def test_non_finite_vectors_are_refused_both_ways(values):
    with pytest.raises(InvalidMessage, match="not finite"):
        conversions.vector3_to_array(conversions.array_to_vector3(values), "twist.linear")
    # the encoders the controllers publish with
    with pytest.raises(InvalidMessage, match="force is not finite"):
        codec.force_to_cdr(values, 0, "world")
    with pytest.raises(InvalidMessage, match="torque is not finite"):
        codec.torque_to_cdr(values, 0, "body")


@FAST
@given(q=unit_quaternions())
def test_unit_quaternions_round_trip_exactly(q):
    back = conversions.quaternion_to_array(conversions.array_to_quaternion(q), "q")
    np.testing.assert_array_equal(back, q)
    assert validation.quaternion_problem(q) is None


@FAST
@given(q=vectors(st.floats(-10.0, 10.0), size=4))
def test_quaternion_acceptance_matches_the_core_check(q):
    deviation = abs(math.sqrt(float(q @ q)) - 1.0)
    # away from the tolerance's edge (the two norms may differ in the last bit there)
    assume(abs(deviation - validation.QUATERNION_NORM_TOLERANCE) > 1e-12)
    message = conversions.array_to_quaternion(q)
    problem = validation.quaternion_problem(q)
    if deviation <= validation.QUATERNION_NORM_TOLERANCE:
        assert problem is None
        np.testing.assert_array_equal(conversions.quaternion_to_array(message, "q"), q)
    else:
        assert problem is not None and "unit quaternion" in problem
        with pytest.raises(InvalidMessage, match="unit quaternion"):
            conversions.quaternion_to_array(message, "pose.orientation")


@FAST
@given(q=with_one_non_finite(size=4))
def test_non_finite_quaternions_are_refused(q):
    with pytest.raises(InvalidMessage, match="not finite"):
        conversions.quaternion_to_array(conversions.array_to_quaternion(q), "q")
    assert validation.quaternion_problem(q) is not None


@FAST
@given(position=vectors(), q=unit_quaternions(), velocity=vectors(), omega=vectors(),
       t_ns=st.integers(0, (2**31 - 1) * 10**9 + 999_999_999))
def test_measurements_round_trip_exactly_with_their_stamp(position, q, velocity, omega, t_ns):
    measurement = plant.Measurement(position, q, velocity, omega)
    pose, twist = conversions.measurement_to_msgs(measurement, t_ns, "world")
    assert conversions.stamp_to_ns(pose.header.stamp) == t_ns
    assert conversions.stamp_to_ns(twist.header.stamp) == t_ns
    assert pose.header.frame_id == twist.header.frame_id == "world"
    back = conversions.measurement_from_msgs(pose, twist)
    for a, b in ((back.position, position), (back.quaternion, q),
                 (back.linear_velocity, velocity), (back.angular_velocity, omega)):
        np.testing.assert_array_equal(a, b)
    assert validation.measurement_problem(back) is None


@FAST
@given(velocity=vectors(), acceleration=vectors(), errors=vectors(),
       t_ns=st.integers(0, 10**15))
def test_setpoints_round_trip_exactly(velocity, acceleration, errors, t_ns):
    sp = guidance.MotionSetpoint(velocity, acceleration, *errors.tolist())
    twist, accel, error = conversions.setpoint_to_msgs(sp, t_ns, "world")
    np.testing.assert_array_equal(conversions.velocity_setpoint_from_msg(twist), velocity)
    np.testing.assert_array_equal(conversions.accel_setpoint_from_msg(accel), acceleration)
    np.testing.assert_array_equal(conversions.vector3_to_array(error.vector, "e"), errors)
    assert all(conversions.stamp_to_ns(m.header.stamp) == t_ns for m in (twist, accel, error))


@FAST
@given(bad=with_one_non_finite(), which=st.integers(0, 2))
def test_a_non_finite_setpoint_is_never_turned_into_messages(bad, which):
    parts = [np.zeros(3), np.zeros(3), np.zeros(3)]
    parts[which] = bad
    sp = guidance.MotionSetpoint(parts[0], parts[1], *parts[2].tolist())
    with pytest.raises(InvalidMessage):
        conversions.setpoint_to_msgs(sp, 0, "world")


# --- (b) the laws on random states ---------------------------------------------------------


@st.composite
def planar_positions(draw, centre=(-7.0, -5.0)):
    """Anywhere, near the circle's centre, or exactly on it."""
    kind = draw(st.sampled_from(["anywhere", "near", "at"]))
    if kind == "anywhere":
        return np.array([draw(any_finite), draw(any_finite), draw(any_finite)]), kind
    if kind == "at":
        return np.array([centre[0], centre[1], 0.0]), kind
    return np.array([centre[0] + draw(tiny), centre[1] + draw(tiny), 0.0]), kind


@FAST
@given(sample=planar_positions(), velocity=st.one_of(vectors(moderate), vectors()),
       gains=st.sampled_from(PLANAR_GAINS))
def test_field_law_is_finite_and_bounded_everywhere(sample, velocity, gains):
    position, kind = sample
    sp = guidance.field_setpoint(PHI1, position, velocity, gains)
    assert_setpoint_ok(sp)
    assert sp.velocity[2] == 0.0 and sp.acceleration[2] == 0.0
    if kind != "anywhere":  # within 1e-4 m of the centre (near band: 1 cm)
        assert sp.singular
    for path in (PHI2, SADDLE):
        assert_setpoint_ok(guidance.field_setpoint(path, position, velocity, gains))


@FAST
@given(x=st.one_of(tiny, moderate), y=st.one_of(tiny, moderate), z=moderate,
       velocity=vectors(moderate))
def test_field_law_flags_exactly_the_critical_point_band(x, y, z, velocity):
    # the saddle x² - y² - 1 has its critical point at the origin; ‖∇φ‖/‖∇²φ‖∞ = ρ there
    sp = guidance.field_setpoint(SADDLE, np.array([x, y, z]), velocity, FieldGains())
    assert_setpoint_ok(sp)
    distance = math.hypot(x, y)
    if distance < 0.999 * guidance.NEAR_CRITICAL_DISTANCE:
        assert sp.singular
    elif (distance > 1.001 * guidance.NEAR_CRITICAL_DISTANCE
          and math.hypot(*sp.velocity) < 0.999 * SETPOINT_SPEED_LIMIT
          and math.hypot(*sp.acceleration) < 0.999 * SETPOINT_ACCEL_LIMIT):
        assert not sp.singular


@st.composite
def space_positions(draw):
    """Anywhere, on/near the cylinder's axis (x = y = 0), or near the touching point."""
    kind = draw(st.sampled_from(["anywhere", "axis", "near_axis", "touch"]))
    if kind == "anywhere":
        return np.array([draw(any_finite), draw(any_finite), draw(any_finite)]), kind
    if kind == "axis":
        return np.array([0.0, 0.0, draw(moderate)]), kind
    if kind == "near_axis":
        return np.array([draw(tiny), draw(tiny), draw(moderate)]), kind
    return np.array([draw(tiny), draw(tiny), 1.0 + draw(tiny)]), kind


SPACE_LAWS = [
    (guidance.task_space_setpoint, TaskSpaceGains()),
    (guidance.passivity_setpoint, PassivityGains()),
    (guidance.passivity_setpoint, PassivityGains(max_speed=3.0)),
]


@FAST
@given(sample=space_positions(), velocity=st.one_of(vectors(moderate), vectors()),
       law=st.sampled_from(SPACE_LAWS))
def test_space_laws_are_finite_and_bounded_everywhere(sample, velocity, law):
    position, kind = sample
    function, gains = law
    for curve in (SEED_CURVE, TOUCHING):
        sp = function(curve, position, velocity, gains)
        assert_setpoint_ok(sp)
    if kind in ("axis", "near_axis"):
        assert function(SEED_CURVE, position, velocity, gains).singular
    if kind == "touch":
        assert function(TOUCHING, position, velocity, gains).singular


# Absurd magnitudes overflow intermediate numpy products (RuntimeWarning) by design: the
# laws' final guard turns those into the zero command.
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@FAST
@given(position=vectors(any_finite), velocity=vectors(any_finite),
       mass=st.floats(1e-3, 1e3), k_q=st.floats(0.0, 1e3),
       law=st.sampled_from(SPACE_LAWS))
def test_translational_force_of_a_law_is_finite(position, velocity, mass, k_q, law):
    # absurd states included: the setpoint bounds keep F = m(a - k_q(v - v_d)) finite as
    # long as the measured velocity itself is (it is bounded by the envelope in a run)
    function, gains = law
    sp = function(SEED_CURVE, position, velocity, gains)
    assume(math.hypot(*velocity) < 1e200)
    force = guidance.translational_force(mass, k_q, sp.velocity, sp.acceleration, velocity)
    assert np.isfinite(force).all()


INERTIAS = [np.diag([1.7, 1.7, 1.7]), np.diag([0.1, 2.0, 5.0]),
            np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 1.5]])]
TARGET = np.ones(3) / math.sqrt(3.0)


@st.composite
def attitudes(draw):
    """Any attitude, the target itself, exactly or nearly π from the target, or the
    identity (Q3's n = 0)."""
    kind = draw(st.sampled_from(["any", "target", "pi", "near_pi", "identity"]))
    if kind == "any":
        return attitude.quat_to_matrix(draw(unit_quaternions())), kind
    if kind == "identity":
        return np.eye(3), kind
    target = attitude.rotvec_to_matrix(TARGET)
    if kind == "target":
        return target, kind
    axis = draw(unit_quaternions())[:3]
    assume(np.linalg.norm(axis) > 1e-3)
    axis = axis / np.linalg.norm(axis)
    angle = math.pi if kind == "pi" else math.pi - draw(st.floats(0.0, 1e-4))
    return target @ attitude.rotvec_to_matrix(angle * axis), kind


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # absurd rates overflow ω×Jω
@FAST
@given(sample=attitudes(), omega=st.one_of(vectors(moderate), vectors()),
       inertia=st.sampled_from(INERTIAS))
def test_attitude_laws_are_finite_everywhere_and_flag_pi(sample, omega, inertia):
    rotation, kind = sample
    q2 = attitude.q2_torque(inertia, rotation, omega, attitude.rotvec_to_matrix(TARGET),
                            attitude.Q2AttitudeGains())
    q3 = attitude.q3_torque(inertia, rotation, omega, TARGET, attitude.Q3AttitudeGains())
    for command in (q2, q3):
        assert np.isfinite(command.torque).all() and math.isfinite(command.angle_error)
        assert np.isfinite(command.error).all()
        assert 0.0 <= command.angle_error <= math.pi + 1e-12
    if kind in ("pi", "near_pi"):
        assert q2.singular  # e_r = 0 at π: no restoring torque
    if kind == "identity":
        assert q3.singular  # ω_d = 0 at n = 0 although the target is 1 rad away
    if kind == "target" and math.hypot(*omega) < 1e100:  # (ω×Jω overflows beyond)
        assert not q2.singular and not q3.singular


@FAST
@given(quaternion=with_one_non_finite(size=4), omega=vectors(moderate))
def test_attitude_laws_give_zero_singular_commands_for_non_finite_input(quaternion, omega):
    rotation = np.full((3, 3), math.nan) if np.isnan(quaternion).any() else np.full(
        (3, 3), math.inf)
    for command in (attitude.q2_torque(INERTIAS[0], rotation, omega, np.eye(3),
                                       attitude.Q2AttitudeGains()),
                    attitude.q3_torque(INERTIAS[0], rotation, omega, TARGET,
                                       attitude.Q3AttitudeGains())):
        assert command.singular and not np.any(command.torque)


BODIES = [plant.RigidBodyParams(2.3, np.diag([1.7, 1.7, 1.7])),
          plant.RigidBodyParams(1.0, np.diag([0.05, 1.0, 3.0])),
          plant.RigidBodyParams(50.0, INERTIAS[2])]


@FAST
@given(position=vectors(st.floats(-1e3, 1e3)), velocity=vectors(st.floats(-1e3, 1e3)),
       q=unit_quaternions(), omega=vectors(st.floats(-100.0, 100.0)),
       force=vectors(st.floats(-5e5, 5e5)), torque=vectors(st.floats(-5e3, 5e3)),
       dt=st.floats(1e-5, 1e-2), body=st.sampled_from(BODIES))
def test_plant_step_inside_the_limits_stays_finite_and_unit(position, velocity, q, omega,
                                                            force, torque, dt, body):
    # inside the default envelope and command limits (per component 1/2 of the norms)
    state = plant.make_state(position, velocity, q, omega)
    after = plant.step(state, body, tuple(force.tolist()), tuple(torque.tolist()), dt)
    for part in (after.position, after.velocity, after.quaternion, after.angular_velocity):
        assert np.isfinite(part).all()
    assert abs(np.linalg.norm(after.quaternion) - 1.0) < 1e-12
    # translation is exact under zero-order hold
    acceleration = force / body.mass
    np.testing.assert_allclose(after.velocity, velocity + dt * acceleration, rtol=1e-12,
                               atol=1e-9)


# --- validation rejects every non-finite input ---------------------------------------------


@FAST
@given(bad=with_one_non_finite(), good=vectors(moderate))
def test_command_checks_reject_every_non_finite_value(bad, good):
    assert validation.vector_problem(bad, "v") is not None
    assert "not finite" in validation.force_problem(bad, 1e6)
    assert "not finite" in validation.torque_problem(bad, 1e4)
    assert validation.force_problem(good, 1e6) is None
    for policy in validation.INVALID_COMMAND_POLICIES:
        gate = validation.CommandGate("force", 1e6, policy)
        gate.offer(good)
        decision = gate.offer(bad)
        assert not decision.accepted and np.isfinite(decision.applied).all()
        expected = good if policy == "hold" else np.zeros(3)
        np.testing.assert_array_equal(decision.applied, expected)
        assert gate.rejected == 1


@FAST
@given(command=vectors(), limit=st.floats(1e-3, 1e12))
def test_the_command_limit_is_a_norm_bound(command, limit):
    problem = validation.force_problem(command, limit)
    norm = math.hypot(*command.tolist())
    assert (problem is None) == (norm <= limit)
    if problem is not None:
        assert "max_force" in problem


@FAST
@given(position=vectors(moderate), q=unit_quaternions(), velocity=vectors(moderate),
       omega=vectors(moderate), bad=with_one_non_finite(),
       field=st.sampled_from(["position", "linear_velocity", "angular_velocity",
                              "quaternion"]))
def test_measurement_and_envelope_checks_reject_every_non_finite_state(
        position, q, velocity, omega, bad, field):
    parts = {"position": position, "quaternion": q, "linear_velocity": velocity,
             "angular_velocity": omega}
    good = plant.Measurement(**parts)
    envelope = validation.Envelope(1e4, 1e4, 1e4)
    assert validation.measurement_problem(good) is None
    assert validation.check_envelope(good, envelope) is None
    if field == "quaternion":
        bad = np.append(bad, 1.0)
    faulty = plant.Measurement(**{**parts, field: bad})
    problem = validation.measurement_problem(faulty)
    assert problem is not None and problem.startswith(field)
    divergence = validation.check_envelope(faulty, envelope)
    assert divergence is not None
    assert divergence.quantity == {"position": "position", "linear_velocity": "speed",
                                   "angular_velocity": "angular_rate",
                                   "quaternion": "quaternion"}[field]
    state = plant.RigidBodyState(faulty.position, faulty.linear_velocity, faulty.quaternion,
                                 faulty.angular_velocity)
    again = validation.check_envelope(state, envelope)
    assert (again.quantity, again.parameter) == (divergence.quantity, divergence.parameter)


@FAST
@given(position=vectors(st.floats(-2e3, 2e3)), velocity=vectors(st.floats(-2e3, 2e3)),
       omega=vectors(st.floats(-200.0, 200.0)))
def test_the_envelope_is_three_norm_bounds(position, velocity, omega):
    envelope = validation.Envelope(1e3, 1e3, 1e2)
    state = plant.make_state(position, velocity, [0.0, 0.0, 0.0, 1.0], omega)
    divergence = validation.check_envelope(state, envelope)
    inside = (np.linalg.norm(position) <= 1e3 and np.linalg.norm(velocity) <= 1e3
              and np.linalg.norm(omega) <= 1e2)
    # (np.linalg.norm and hypot may differ in the last bit exactly at a limit)
    assume(all(abs(np.linalg.norm(v) - limit) > 1e-9 for v, limit in
               ((position, 1e3), (velocity, 1e3), (omega, 1e2))))
    assert (divergence is None) == inside
    if divergence is not None:
        assert divergence.parameter in str(divergence)
        recorded = validation.first_outside_envelope(position[None], velocity[None],
                                                     omega[None], envelope)
        assert recorded is not None and recorded[0] == 0
        assert recorded[1].quantity == divergence.quantity
