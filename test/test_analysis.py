"""app/analysis.py: the metric definitions on series with known answers (no ROS)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from trajstab_ros.app.analysis import (
    Series,
    Tolerances,
    analyse,
    format_table,
    linearized_distance,
    quaternion_angle,
    settling_index,
)


def _series(t, error, segment, names, velocity=None, quaternion=None, target=None,
            distance=None):
    n = len(t)
    velocity = np.zeros((n, 3)) if velocity is None else velocity
    return Series(t=t, position=np.zeros((n, 3)), velocity=velocity, error=error,
                  segment=segment, segment_names=names, quaternion=quaternion,
                  target_quaternion=target, distance=distance)


def test_settling_index_is_first_sample_after_last_violation():
    signal = np.array([5.0, 0.1, 3.0, 0.5, 0.2, 0.1])
    assert settling_index(signal, 1.0) == 3
    assert settling_index(signal, 10.0) == 0
    assert settling_index(np.array([0.1, 2.0]), 1.0) is None  # ends above: never
    assert settling_index(np.array([1.0]), 1.0) is None  # "below" is strict


def test_quaternion_angle_matches_scipy_and_is_accurate_near_zero():
    rng = np.random.default_rng(3)
    a = Rotation.random(200, random_state=rng)
    b = Rotation.random(200, random_state=rng)
    expected = (a.inv() * b).magnitude()
    got = quaternion_angle(a.as_quat(), b.as_quat())
    np.testing.assert_allclose(got, expected, atol=1e-12)
    # q and -q are the same rotation.
    np.testing.assert_allclose(quaternion_angle(a.as_quat(), -a.as_quat()), 0.0, atol=1e-12)
    tiny = Rotation.from_rotvec([1e-9, 0.0, 0.0])
    assert quaternion_angle(tiny.as_quat(), [0, 0, 0, 1.0])[0] == pytest.approx(1e-9,
                                                                                   rel=1e-6)


def test_linearized_distance_planar_and_space():
    # Planar circle radius 6: points 1e-3 m off the curve, d = |φ|/|∇φ| ≈ offset.
    rng = np.random.default_rng(4)
    angle = rng.uniform(0, 2 * np.pi, 50)
    offset = rng.uniform(-1e-3, 1e-3, 50)
    x, y = (6 + offset) * np.cos(angle), (6 + offset) * np.sin(angle)
    phi = (x**2 + y**2 - 36)[:, None]
    grad = np.stack([2 * x, 2 * y], axis=1)[:, None, :]
    np.testing.assert_allclose(linearized_distance(phi, grad), np.abs(offset), atol=1e-7)

    # The seed's space curve: compare with the exact distance from a numeric minimisation.
    def exact(q):
        def cost(p):
            return np.sum((p - q) ** 2)
        cons = [{"type": "eq", "fun": lambda p: p[0] ** 2 + p[1] ** 2 - 400},
                {"type": "eq", "fun": lambda p: p[1] + p[2] - 10}]
        on_curve = np.array([20 * np.cos(np.arctan2(q[1], q[0])),
                             20 * np.sin(np.arctan2(q[1], q[0])), 0.0])
        on_curve[2] = 10 - on_curve[1]
        res = minimize(cost, on_curve, constraints=cons, method="SLSQP",
                       options={"ftol": 1e-16, "maxiter": 200})
        return np.sqrt(res.fun)

    for _ in range(5):
        a = rng.uniform(0, 2 * np.pi)
        base = np.array([20 * np.cos(a), 20 * np.sin(a), 10 - 20 * np.sin(a)])
        q = base + rng.normal(size=3) * 1e-3
        phi = np.array([[q[0] ** 2 + q[1] ** 2 - 400, q[1] + q[2] - 10]])
        grads = np.array([[[2 * q[0], 2 * q[1], 0.0], [0.0, 1.0, 1.0]]])
        assert linearized_distance(phi, grads)[0] == pytest.approx(exact(q), rel=1e-3)

    # A vanishing gradient (circle centre) gives inf, not NaN.
    assert linearized_distance(np.array([[-36.0]]), np.zeros((1, 1, 2)))[0] == np.inf


def test_analyse_per_segment_metrics():
    dt = 0.01
    t = np.arange(0, 4, dt)
    segment = (t >= 2.0).astype(int)
    # Segment a: e = exp(-t) settles below 0.01 at t = ln(100) ≈ 4.6 -> never within 2 s.
    # Segment b: e = 0.1·exp(-5 (t-2)) settles at (t-2) = ln(10)/5 ≈ 0.46 s.
    phi = np.where(segment == 0, np.exp(-t), 0.1 * np.exp(-5 * (t - 2)))
    speed_error = np.where(segment == 0, 1.0, 0.25)
    error = np.stack([phi, np.zeros_like(t), speed_error], axis=1)
    velocity = np.stack([np.full_like(t, 3.0), np.full_like(t, 4.0), 0 * t], axis=1)
    report = analyse(_series(t, error, segment, ("a", "b"), velocity=velocity))
    a, b = report.segments
    assert (a.name, b.name) == ("a", "b")
    assert report.settle_on == "path_error"
    assert not a.settled and a.settling_time is None
    # Never settled: taken over the whole segment.
    assert a.path_error_max == pytest.approx(1.0)
    assert a.path_error_mean == pytest.approx(np.mean(np.exp(-t[t < 2])))
    assert b.settled
    first = np.flatnonzero((t >= 2) & (phi < 0.01))[0]
    assert b.settling_time == pytest.approx(t[first] - 2.0)
    assert b.settling_time == pytest.approx(np.log(10) / 5, abs=dt)
    window = phi[first:]
    assert b.path_error_max == pytest.approx(window.max())
    assert b.path_error_mean == pytest.approx(window.mean())
    assert a.speed_mean == pytest.approx(5.0) and b.speed_error_mean == pytest.approx(0.25)
    assert (a.start, b.start, b.end) == (0.0, pytest.approx(2.0), pytest.approx(3.99))
    assert a.distance_mean is None and a.attitude_error_final is None
    table = format_table(report)
    assert "never" in table and "path error e < 0.01" in table


def test_analyse_settles_on_distance_and_attitude_when_known():
    t = np.linspace(0, 10, 1001)
    distance = 0.5 * np.exp(-t)  # < 0.01 after ln(50) ≈ 3.91 s
    error = np.stack([40 * distance, 0 * t, 0 * t], axis=1)  # cylinder r = 20: φ ≈ 40 d
    angle = 0.5 * np.exp(-t)  # < 1e-3 after ln(500) ≈ 6.21 s
    quaternion = Rotation.from_rotvec(np.stack([angle, 0 * t, 0 * t], axis=1)).as_quat()
    target = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    report = analyse(_series(t, error, np.zeros(len(t), int), ("curve",),
                             quaternion=quaternion, target=target, distance=distance),
                     Tolerances(distance=0.01, attitude=1e-3))
    (seg,) = report.segments
    assert report.settle_on == "distance"
    assert seg.settling_time == pytest.approx(np.log(50), abs=0.011)
    assert seg.distance_max < 0.01 and seg.path_error_max == pytest.approx(40 * seg.distance_max)
    assert seg.attitude_settling_time == pytest.approx(np.log(500), abs=0.011)
    assert seg.attitude_error_final == pytest.approx(angle[-1], rel=1e-9)
    assert seg.attitude_error_max == pytest.approx(0.5)
    d = report.to_dict()
    assert d["tolerances"] == {"distance": 0.01, "path_error": 0.01, "attitude": 1e-3}
    assert d["segments"][0]["name"] == "curve"
    assert "att." in format_table(report)


def test_series_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="velocity"):
        Series(t=np.zeros(3), position=np.zeros((3, 3)), velocity=np.zeros((2, 3)),
               error=np.zeros((3, 3)), segment=np.zeros(3, int), segment_names=("a",))
