"""Time parameterisation: at rest at both ends, within every speed and acceleration limit
(checked on the profile itself and on the reference it flies), slower in bends, and a
first-order-lag vehicle tracking it arrives within the controller's 1.15 x budget."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_planner.core.geometry import resample_polyline
from gcs_planner.core.timing import TimedPath, densify, time_parameterize

V, CLIMB, DESCENT, ACCEL = 8.0, 3.0, 2.0, 3.0


def _timed(points, **kw) -> TimedPath:
    return time_parameterize(np.asarray(points, float), V, CLIMB, DESCENT, ACCEL, **kw)


def _corner_path() -> np.ndarray:
    return resample_polyline(np.array([[0, 0, 10], [60, 0, 10], [60, 60, 10]], float), 1.0)


def _arc(radius: float) -> np.ndarray:
    a = np.linspace(0, math.pi, 400)
    return resample_polyline(np.column_stack([radius * np.cos(a), radius * np.sin(a),
                                              np.full_like(a, 20.0)]), 0.5)


def test_straight_line_is_a_trapezoid() -> None:
    timed = _timed([[0, 0, 10], [200, 0, 10]])
    assert timed.speed_m_s[0] == 0.0 and timed.speed_m_s[-1] == 0.0
    assert timed.speed_m_s.max() == pytest.approx(V)
    ramp = V * V / (2 * 0.8 * ACCEL)  # metres to reach cruise at the tangential limit
    expected = (200 - 2 * ramp) / V + 2 * V / (0.8 * ACCEL)
    assert timed.duration_s == pytest.approx(expected, rel=1e-4)  # ramp ends between samples
    assert timed.length_m == pytest.approx(200.0)
    assert np.all(np.diff(timed.t_s) > 0)


@pytest.mark.parametrize("points", [
    [[0, 0, 10], [10, 0, 70]],     # steep climb: climb limit
    [[0, 0, 70], [10, 5, 10]],     # steep descent: descent limit
    [[0, 0, 10], [100, 80, 30]],   # shallow climb: horizontal limit
], ids=["climb", "descent", "shallow"])
def test_vertical_and_horizontal_speed_limits(points) -> None:
    timed = _timed(points)
    unit = np.diff(timed.points, axis=0)
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    v = np.maximum(timed.speed_m_s[:-1], timed.speed_m_s[1:])
    assert np.all(v * np.hypot(unit[:, 0], unit[:, 1]) <= V + 1e-9)
    assert np.all(v * unit[:, 2] <= CLIMB + 1e-9)
    assert np.all(-v * unit[:, 2] <= DESCENT + 1e-9)
    rate = CLIMB if points[1][2] > points[0][2] else DESCENT
    if points[1][2] - points[0][2] > 40 or points[0][2] - points[1][2] > 40:
        assert np.max(np.abs(v * unit[:, 2])) == pytest.approx(rate, rel=1e-6)


@pytest.mark.parametrize("radius", [5.0, 15.0, 60.0])
def test_bends_respect_the_lateral_limit(radius) -> None:
    timed = _timed(_arc(radius))
    a_lat = 0.6 * ACCEL
    cruise = timed.speed_m_s[len(timed.speed_m_s) // 2]
    assert cruise == pytest.approx(min(V, math.sqrt(a_lat * radius)), rel=0.02)
    assert np.all(timed.speed_m_s**2 / radius <= a_lat * 1.02)


def test_reference_acceleration_stays_within_the_limit() -> None:
    """Differentiate the reference velocity the controller would fly (state_at) on a fine
    clock: tangential and lateral parts together never exceed max_accel."""
    for path in (_corner_path(), _arc(10.0), resample_polyline(
            np.array([[0, 0, 5], [40, 10, 30], [80, -20, 12], [120, 0, 12]], float), 1.0)):
        timed = _timed(path)
        t = np.arange(0.0, timed.duration_s, 0.05)
        _, velocity = timed.state_at(t)
        window = 10  # differentiate over 0.5 s: a 1 m polyline's vertices are not the vehicle
        accel = np.linalg.norm(velocity[window:] - velocity[:-window], axis=1) / (window * 0.05)
        assert accel.max() <= ACCEL * 1.05


def test_state_at_matches_the_samples_and_is_continuous() -> None:
    timed = _timed(_corner_path())
    position, velocity = timed.state_at(timed.t_s)
    np.testing.assert_allclose(position, timed.points, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(velocity, axis=1), timed.speed_m_s, atol=1e-6)
    t = np.linspace(0.0, timed.duration_s, 4001)
    p, v = timed.state_at(t)
    speed = np.linalg.norm(v, axis=1)
    # Arc length advances at the profile's speed, and position never jumps.
    ds_dt = np.diff(timed.s_at(t)) / np.diff(t)
    assert np.abs(ds_dt - 0.5 * (speed[1:] + speed[:-1])).max() < 0.01
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= V * (t[1] - t[0]) + 1e-9
    np.testing.assert_allclose(timed.s_at(timed.t_s), timed.s_m, atol=1e-6)
    np.testing.assert_allclose(timed.speed_at_s(timed.s_m), timed.speed_m_s, atol=1e-9)
    end, rest = timed.state_at(timed.duration_s + 5.0)
    np.testing.assert_allclose(end, timed.points[-1])
    np.testing.assert_allclose(rest, 0.0, atol=1e-9)


def test_lagged_vehicle_arrives_within_the_budget() -> None:
    """A vehicle whose velocity follows the command with a 0.3 s first-order lag and
    max_accel, commanded the profile's velocity plus a proportional pull to the reference."""
    for path in (_corner_path(), _arc(12.0)):
        timed = _timed(path)
        dt, tau, gain = 0.01, 0.3, 1.0
        position, velocity = timed.points[0].copy(), np.zeros(3)
        t, worst = 0.0, 0.0
        while t < 2 * timed.duration_s:
            ref_p, ref_v = timed.state_at(t)
            command = ref_v + gain * (ref_p - position)
            change = (command - velocity) / tau
            norm = np.linalg.norm(change)
            if norm > ACCEL:
                change *= ACCEL / norm
            velocity = velocity + change * dt
            position = position + velocity * dt
            worst = max(worst, float(np.linalg.norm(ref_p - position)))
            t += dt
            if t > timed.duration_s and np.linalg.norm(position - timed.points[-1]) < 0.5:
                break
        assert t <= 1.15 * timed.duration_s
        assert worst < 3.0


def test_degenerate_inputs() -> None:
    single = _timed([[1, 2, 3]])
    assert single.duration_s == 0.0 and len(single.points) == 1
    repeated = _timed([[0, 0, 5], [0, 0, 5], [10, 0, 5]])
    assert repeated.length_m == pytest.approx(10.0)
    assert repeated.speed_m_s[0] == 0.0 and repeated.speed_m_s[-1] == 0.0
    assert len(repeated.points) >= 3  # a short single leg still gets a mid-point to speed up
    np.testing.assert_array_equal(densify(np.array([[0, 0, 0], [3, 0, 0.0]]), 1.0)[:, 0],
                                  [0, 1, 2, 3])
