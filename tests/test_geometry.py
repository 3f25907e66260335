"""Polyline helpers: checked against independent dense sampling and hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_planner.core.geometry import (
    arc_length,
    closest_point_on_polyline,
    elevation_rad,
    heading_rad,
    point_at,
    resample_polyline,
    segment_tangents,
    vertex_tangents,
    wrap_angle,
    yaw_enu_from_ned,
)


def _random_polyline(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.cumsum(rng.normal(0.0, 5.0, size=(n, 3)), axis=0)


def _dense(points: np.ndarray, step_m: float) -> np.ndarray:
    """Independent dense sampling: every segment split into pieces <= step_m."""
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:], strict=True):
        k = max(int(np.ceil(np.linalg.norm(b - a) / step_m)), 1)
        out.append(a + (b - a) * (np.arange(1, k + 1)[:, None] / k))
    return np.concatenate(out)


def test_arc_length_of_a_known_polyline() -> None:
    points = np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12]], dtype=float)
    np.testing.assert_allclose(arc_length(points), [0.0, 5.0, 17.0])


def test_resample_spacing_is_even_bounded_and_keeps_the_ends(rng) -> None:
    points = _random_polyline(rng, 12)
    out = resample_polyline(points, 1.0)
    gaps = np.linalg.norm(np.diff(out, axis=0), axis=1)
    assert gaps.max() <= 1.0 + 1e-9
    np.testing.assert_array_equal(out[0], points[0])
    np.testing.assert_array_equal(out[-1], points[-1])
    # Every sample lies on the original polyline.
    on_path = closest_point_on_polyline(points, out).distance_m
    assert on_path.max() < 1e-9
    # Even spacing along the original arc (chords between samples may cut corners).
    s_of_samples = closest_point_on_polyline(points, out).s_m
    np.testing.assert_allclose(np.diff(s_of_samples), arc_length(points)[-1] / (len(out) - 1))


def test_resample_of_a_straight_line_keeps_its_length() -> None:
    out = resample_polyline(np.array([[0, 0, 0], [10.5, 0, 0]], dtype=float), 1.0)
    assert len(out) == 12
    assert arc_length(out)[-1] == pytest.approx(10.5)


def test_resample_drops_repeated_points_and_handles_a_single_point() -> None:
    points = np.array([[0, 0, 0], [0, 0, 0], [2, 0, 0], [2, 0, 0]], dtype=float)
    np.testing.assert_allclose(resample_polyline(points, 1.0), [[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    single = resample_polyline(np.zeros((3, 3)), 1.0)
    assert single.shape == (1, 3)
    with pytest.raises(ValueError):
        resample_polyline(points, 0.0)
    with pytest.raises(ValueError):
        resample_polyline(np.zeros((4, 2)), 1.0)


def test_closest_point_matches_dense_sampling(rng) -> None:
    points = _random_polyline(rng, 30)
    queries = rng.uniform(points.min(0) - 5, points.max(0) + 5, size=(400, 3))
    result = closest_point_on_polyline(points, queries)
    dense = _dense(points, 0.01)
    brute = np.min(np.linalg.norm(queries[:, None, :] - dense[None, :, :], axis=2), axis=1)
    # Exact distance is never more than the sampled one and within half a sample of it.
    assert np.all(result.distance_m <= brute + 1e-9)
    assert np.all(result.distance_m >= brute - 0.005 - 1e-9)
    # The returned point, its distance, its arc length and its segment agree with each other.
    np.testing.assert_allclose(np.linalg.norm(result.point - queries, axis=1), result.distance_m)
    np.testing.assert_allclose(point_at(points, arc_length(points), result.s_m), result.point,
                               atol=1e-9)
    s = arc_length(points)
    seg = result.segment
    assert np.all((s[seg] <= result.s_m + 1e-9) & (result.s_m <= s[seg + 1] + 1e-9))


def test_closest_point_window_keeps_to_its_stretch_of_a_path_that_doubles_back() -> None:
    # Out along y = 0, back along y = 1: a query at y = 0.9 is closest to the way back.
    points = np.array([[0, 0, 0], [10, 0, 0], [10, 1, 0], [0, 1, 0]], dtype=float)
    query = np.array([5.0, 0.9, 0.0])
    anywhere = closest_point_on_polyline(points, query)
    assert anywhere.segment[0] == 2 and anywhere.distance_m[0] == pytest.approx(0.1)
    outbound = closest_point_on_polyline(points, query, first_segment=0, last_segment=0)
    assert outbound.segment[0] == 0 and outbound.distance_m[0] == pytest.approx(0.9)
    assert outbound.s_m[0] == pytest.approx(5.0)


def test_closest_point_on_a_single_point_and_on_a_zero_length_segment() -> None:
    one = closest_point_on_polyline(np.array([[1.0, 2.0, 3.0]]), np.array([[1.0, 2.0, 7.0]]))
    assert one.distance_m[0] == pytest.approx(4.0)
    repeated = np.array([[0, 0, 0], [0, 0, 0], [4, 0, 0]], dtype=float)
    hit = closest_point_on_polyline(repeated, np.array([[3.0, 2.0, 0.0]]))
    assert hit.distance_m[0] == pytest.approx(2.0) and hit.s_m[0] == pytest.approx(3.0)


def test_tangents_heading_and_elevation() -> None:
    points = np.array([[0, 0, 0], [1, 1, 0], [1, 1, 2]], dtype=float)
    seg = segment_tangents(points)
    np.testing.assert_allclose(seg, [[1 / math.sqrt(2), 1 / math.sqrt(2), 0], [0, 0, 1]])
    np.testing.assert_allclose(np.linalg.norm(vertex_tangents(points), axis=1), 1.0)
    line = np.array([[0, 0, 0], [1, 0, 1], [2, 0, 2], [3, 0, 3]], dtype=float)
    diagonal = np.array([2**-0.5, 0.0, 2**-0.5])
    np.testing.assert_allclose(vertex_tangents(line), np.tile(diagonal, (4, 1)))
    assert heading_rad(diagonal) == pytest.approx(0.0)
    assert elevation_rad(diagonal) == pytest.approx(math.pi / 4)
    assert heading_rad(np.array([0.0, 1.0, 0.0])) == pytest.approx(math.pi / 2)
    assert heading_rad(np.array([-1.0, 0.0, 5.0])) == pytest.approx(math.pi)
    assert elevation_rad(np.array([0.0, 0.0, -1.0])) == pytest.approx(-math.pi / 2)


def test_angle_wrapping_and_ned_yaw_conversion() -> None:
    angles = np.linspace(-20, 20, 1001)
    wrapped = wrap_angle(angles)
    assert np.all((wrapped >= -math.pi) & (wrapped < math.pi))
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-12)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(angles), atol=1e-12)
    # NED yaw 0 faces north (ENU pi/2); NED yaw pi/2 faces east (ENU 0); it is an involution.
    assert yaw_enu_from_ned(0.0) == pytest.approx(math.pi / 2)
    assert yaw_enu_from_ned(math.pi / 2) == pytest.approx(0.0)
    assert yaw_enu_from_ned(math.pi) == pytest.approx(-math.pi / 2)
    back = yaw_enu_from_ned(yaw_enu_from_ned(wrapped))
    np.testing.assert_allclose(np.cos(back - wrapped), 1.0)
