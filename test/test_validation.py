"""core.validation: the reasons it gives, the command gate's policies, the envelope."""
from __future__ import annotations

import math

import numpy as np
import pytest

from trajstab_ros.core import plant, validation
from trajstab_ros.core.validation import CommandGate, Envelope


def test_command_reasons_name_the_value_and_the_limit_parameter():
    assert validation.force_problem([3.0, 4.0, 0.0], 5.0) is None  # the limit is inclusive
    assert validation.force_problem([3.0, 4.0, 0.0], 4.9) == (
        "force |force| = 5 N exceeds max_force = 4.9 N")
    assert validation.torque_problem([0.0, 0.0, -2e4], 1e4) == (
        "torque |torque| = 20000 N*m exceeds max_torque = 10000 N*m")
    assert validation.force_problem([1.0, math.nan, 0.0], 1e6) == (
        "force is not finite: [1.0, nan, 0.0]")
    assert validation.torque_problem([1.0, 2.0], 1e6) == "torque must have 3 values, got shape (2,)"
    assert validation.vector_problem(["a", 1, 2], "twist.linear").startswith(
        "twist.linear is not numeric")


def test_hold_keeps_the_last_valid_command_and_zero_drops_it():
    hold = CommandGate("force", 10.0, "hold")
    np.testing.assert_array_equal(hold.applied, np.zeros(3))  # nothing valid yet
    assert hold.offer([1.0, 2.0, 3.0]).accepted
    decision = hold.offer([100.0, 0.0, 0.0])
    assert not decision.accepted and "max_force = 10 N" in decision.problem
    np.testing.assert_array_equal(decision.applied, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(hold.offer([math.inf, 0.0, 0.0]).applied, [1.0, 2.0, 3.0])
    assert hold.rejected == 2
    np.testing.assert_array_equal(hold.offer([0.0, 0.0, 5.0]).applied, [0.0, 0.0, 5.0])

    zero = CommandGate("torque", 10.0, "zero")
    zero.offer([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(zero.offer([math.nan] * 3).applied, np.zeros(3))
    np.testing.assert_array_equal(zero.last_valid, [1.0, 2.0, 3.0])


def test_the_gate_follows_a_run_time_change_of_limit_and_policy():
    gate = CommandGate("force", 10.0, "hold")
    gate.offer([6.0, 0.0, 0.0])
    gate.reconfigure(5.0, "zero")
    decision = gate.offer([6.0, 0.0, 0.0])
    assert not decision.accepted and not np.any(decision.applied)
    with pytest.raises(ValueError, match="policy must be one of hold, zero"):
        gate.reconfigure(5.0, "ignore")
    with pytest.raises(ValueError, match="policy"):
        CommandGate("force", 1.0, "last")
    with pytest.raises(ValueError, match="kind"):
        CommandGate("wrench", 1.0)


def test_the_accepted_command_is_a_copy():
    gate = CommandGate("force", 10.0)
    command = np.array([1.0, 0.0, 0.0])
    gate.offer(command)
    command[0] = 99.0
    assert gate.applied[0] == 1.0 and gate.last_valid[0] == 1.0


def test_quaternion_tolerance_is_one_part_per_million():
    tolerance = validation.QUATERNION_NORM_TOLERANCE
    assert tolerance == 1e-6
    assert validation.quaternion_problem([0.0, 0.0, 0.0, 1.0 + 0.9 * tolerance]) is None
    assert validation.quaternion_problem([0.0, 0.0, 0.0, 1.0 - 0.9 * tolerance]) is None
    problem = validation.quaternion_problem([0.0, 0.0, 0.0, 1.0 + 1.1 * tolerance],
                                            "pose.orientation")
    assert problem.startswith("pose.orientation is not a unit quaternion: |q| = 1.0000011")
    assert "not a unit quaternion" in validation.quaternion_problem([0.0, 0.0, 0.0, 0.0])


def test_measurement_problem_names_the_first_bad_field():
    good = plant.measure(plant.make_state([1.0, 2.0, 3.0], [0.1, 0.0, 0.0],
                                          [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.2]))
    assert validation.measurement_problem(good) is None
    for field, value in (("position", [0.0, math.nan, 0.0]),
                         ("quaternion", [0.0, 0.0, 0.0, 2.0]),
                         ("linear_velocity", [math.inf, 0.0, 0.0]),
                         ("angular_velocity", [0.0, 0.0, -math.inf])):
        parts = {"position": good.position, "quaternion": good.quaternion,
                 "linear_velocity": good.linear_velocity,
                 "angular_velocity": good.angular_velocity, field: np.array(value)}
        assert validation.measurement_problem(plant.Measurement(**parts)).startswith(field)


def test_the_envelope_reports_the_quantity_and_its_parameter():
    envelope = Envelope(position=100.0, speed=10.0, angular_rate=1.0)
    inside = plant.make_state([60.0, 80.0, 0.0], [6.0, 8.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                              [0.6, 0.8, 0.0])  # every norm exactly at its limit
    assert validation.check_envelope(inside, envelope) is None
    fast = plant.make_state([0.0] * 3, [0.0, 10.5, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0] * 3)
    divergence = validation.check_envelope(fast, envelope)
    assert (divergence.quantity, divergence.parameter) == ("speed", "envelope_speed")
    assert str(divergence) == "speed 10.5 m/s beyond envelope_speed = 10 m/s"
    spinning = plant.make_state([0.0] * 3, [0.0] * 3, [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 2.0])
    assert validation.check_envelope(plant.measure(spinning), envelope).quantity == (
        "angular_rate")
    lost = plant.RigidBodyState(np.zeros(3), np.zeros(3), np.array([math.nan, 0, 0, 1.0]),
                                np.zeros(3))
    assert str(validation.check_envelope(lost, envelope)) == "quaternion is not finite (nan)"
    with pytest.raises(ValueError, match="speed must be finite and > 0"):
        Envelope(1.0, 0.0, 1.0)


def test_first_outside_envelope_finds_the_first_bad_sample_of_a_recording():
    envelope = Envelope(10.0, 10.0, 10.0)
    n = 5
    position, velocity, omega = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    assert validation.first_outside_envelope(position, velocity, omega, envelope) is None
    omega[4, 0] = 11.0
    velocity[2, 1] = math.nan
    index, divergence = validation.first_outside_envelope(position, velocity, omega, envelope)
    assert index == 2 and divergence.quantity == "speed"
