"""Segment schedule (time and event switching) and its state across reconfiguration."""
from __future__ import annotations

import math

import numpy as np
import pytest

from trajstab_ros.core import config, controllers, plant, scenarios
from trajstab_ros.core.paths import Circle, Cylinder, Line, PlanarPath, Plane, SpaceCurve
from trajstab_ros.core.schedule import Schedule, Segment, path_distance

PHI1 = PlanarPath("phi1", Circle((-7.0, -5.0), 2.5))
PHI2 = PlanarPath("phi2", Line(math.pi / 3, 1.4))
PHI3 = PlanarPath("phi3", Circle((10.0, 10.0), 6.0))
ANYWHERE = np.zeros(3)


def _seed_schedule() -> Schedule:
    return Schedule([Segment("phi1", PHI1, "time", 60.0), Segment("phi2", PHI2, "time", 20.0),
                     Segment("phi3", PHI3)])


def test_time_switching_follows_the_seed_at_1khz():
    schedule = _seed_schedule()
    step_ns = plant.dt_ns(0.001)
    seen = {}
    for k in range(0, 100_001, 1):
        t = plant.seconds(plant.stamp_ns(k, step_ns))
        index = schedule.update(t, ANYWHERE)
        seen.setdefault(index, t)
    # φ1 for t < 60, φ2 for t < 80, φ3 after: first sample of each segment
    assert seen == {0: 0.0, 1: 60.0, 2: 80.0}


def test_coarse_sampling_does_not_shift_later_switch_times():
    schedule = _seed_schedule()
    assert schedule.update(59.9, ANYWHERE) == 0
    assert schedule.update(61.7, ANYWHERE) == 1
    assert schedule.entry_time == 60.0  # scheduled time, not the sample that saw it
    assert schedule.update(79.99, ANYWHERE) == 1
    assert schedule.update(80.0, ANYWHERE) == 2


def test_a_big_time_jump_passes_several_segments_and_the_last_is_never_left():
    schedule = _seed_schedule()
    assert schedule.update(1e6, ANYWHERE) == 2
    assert schedule.entry_time == 80.0
    assert schedule.update(2e6, ANYWHERE) == 2


def test_event_switch_when_within_tolerance_of_the_next_path_and_forward_only():
    schedule = Schedule([Segment("phi1", PHI1, "event", tolerance=0.1),
                         Segment("phi3", PHI3)])
    far = np.array([-7.0, -2.5, 0.0])
    # distance to φ3 ≈ |φ|/‖∇φ‖: at (16.05, 10) φ3 = 6.05² - 36 = 0.6025, ‖∇φ‖ = 12.1
    near = np.array([16.05, 10.0, 0.0])
    assert path_distance(PHI3, near) == pytest.approx(0.6025 / 12.1)
    assert schedule.update(0.0, far) == 0
    assert schedule.update(5.0, near) == 1
    assert schedule.entry_time == 5.0
    assert schedule.update(6.0, far) == 1  # never back


def test_event_distance_of_a_space_curve_is_the_larger_surface_distance():
    curve = SpaceCurve("curve", Cylinder((0.0, 0.0), 20.0), Plane((0.0, 1.0, 1.0), -10.0))
    q = np.array([20.0, 0.0, 10.3])  # on the cylinder, 0.3/√2 off the plane
    assert path_distance(curve, q) == pytest.approx(0.3 / math.sqrt(2.0))
    schedule = Schedule([Segment("a", PHI1, "event", tolerance=0.2),
                         Segment("b", curve)])
    assert schedule.update(0.0, q) == 0
    assert schedule.update(0.1, np.array([20.0, 0.0, 10.2])) == 1


def test_distance_at_a_singular_point_never_triggers():
    centre = np.array([10.0, 10.0, 0.0])  # ∇φ3 = 0, φ3 = -36
    assert path_distance(PHI3, centre) == math.inf


def _q1_logic() -> tuple[controllers.TrajectoryLogic, dict]:
    params = dict(scenarios.get_scenario("q1").parameters["trajectory_manager"])
    return controllers.TrajectoryLogic(config.trajectory_config_from_parameters(params)), params


def _measurement(position) -> plant.Measurement:
    state = plant.make_state(position, [0.0, 0.0, 0.0], [0, 0, 0, 1], [0, 0, 0])
    return plant.measure(state)


def test_reconfigured_gains_act_at_once_and_keep_the_schedule():
    logic, params = _q1_logic()
    m = _measurement([0.0, 1.0, 0.0])
    logic.setpoint(0.0, m)
    index, before = logic.setpoint(65.0, m)
    assert index == 1
    logic.reconfigure(config.trajectory_config_from_parameters({**params, "k_e": 20.0}))
    index, after = logic.setpoint(65.001, m)
    assert index == 1 and logic.schedule.entry_time == 60.0
    # on a line u_s is constant, so doubling k_e doubles the change u_e
    u_s = np.array([1.9319, 0.5176, 0.0])
    np.testing.assert_allclose(after.velocity - u_s, 2.0 * (before.velocity - u_s), atol=2e-4)
    assert logic.setpoint(80.0, m)[0] == 2


def test_reconfigured_segment_list_restarts_at_its_first_segment():
    logic, params = _q1_logic()
    m = _measurement([0.0, 1.0, 0.0])
    logic.setpoint(70.0, m)
    logic.reconfigure(config.trajectory_config_from_parameters(
        {**params, "segments": ["phi3", "phi1"]}))
    index, _ = logic.setpoint(70.001, m)
    assert index == 0 and logic.active_segment.name == "phi3"
    # phi3's duration is 0 = forever: the new sequence stays on it
    assert logic.setpoint(1000.0, m)[0] == 0
