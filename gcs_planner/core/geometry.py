"""Pure polyline helpers shared by the controller, the report and the plots.

A polyline is an (N, 3) float array of map-frame points (ENU metres). Angles follow the map
frame: heading is counter-clockwise from east (the thesis's psi and beta), elevation is up
from the horizontal plane (alpha). MAVLink's yaw is clockwise from north: convert at the edge
with `yaw_enu_from_ned` (it is its own inverse).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = [
    "ClosestPoints",
    "arc_length",
    "closest_point_on_polyline",
    "drop_repeated_points",
    "elevation_rad",
    "heading_rad",
    "point_at",
    "resample_polyline",
    "segment_tangents",
    "vertex_tangents",
    "wrap_angle",
    "yaw_enu_from_ned",
]


def _as_polyline(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"expected an (N, 3) polyline, got shape {points.shape}")
    return points


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) from the first point; arc_length(p)[-1] is the length."""
    points = _as_polyline(points)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate(([0.0], np.cumsum(steps)))


def drop_repeated_points(points: np.ndarray, tolerance_m: float = 1e-9) -> np.ndarray:
    """Indices of the points kept when consecutive points closer than tolerance collapse.

    The last point is always kept (a repeated run keeps its last member), so the goal stays
    exact.
    """
    points = _as_polyline(points)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate((steps > tolerance_m, [True]))
    return np.flatnonzero(keep) if len(points) > 1 else np.array([0])


def resample_polyline(points: np.ndarray, step_m: float) -> np.ndarray:
    """Points evenly spaced along the polyline, at most step_m apart, both ends kept exactly.

    The spacing is length / ceil(length / step_m), so every gap is equal and <= step_m.
    Corners between samples are cut by at most step_m / 2; a polyline already sampled at
    step_m keeps its shape.
    """
    if step_m <= 0:
        raise ValueError("step_m must be positive")
    points = _as_polyline(points)
    points = points[drop_repeated_points(points)]
    s = arc_length(points)
    if len(points) < 2 or s[-1] == 0.0:
        first: np.ndarray = points[:1].copy()
        return first
    count = int(np.ceil(s[-1] / step_m - 1e-9))
    targets = np.linspace(0.0, s[-1], count + 1)
    out = np.column_stack([np.interp(targets, s, points[:, k]) for k in range(3)])
    out[0], out[-1] = points[0], points[-1]
    return out


def point_at(points: np.ndarray, s_m: np.ndarray, at_m: float | np.ndarray) -> np.ndarray:
    """Point(s) at arc length at_m, given the polyline and its arc_length; clamped to the ends."""
    at = np.asarray(at_m, dtype=np.float64)
    return np.stack([np.interp(at, s_m, points[:, k]) for k in range(3)], axis=-1)


def segment_tangents(points: np.ndarray) -> np.ndarray:
    """Unit direction (N-1, 3) of each segment; a zero-length segment gets (0, 0, 0)."""
    d = np.diff(_as_polyline(points), axis=0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    unit: np.ndarray = np.divide(d, n, out=np.zeros_like(d), where=n > 0)
    return unit


def vertex_tangents(points: np.ndarray) -> np.ndarray:
    """Unit tangent (N, 3) at each vertex: central difference inside, one-sided at the ends.

    Continuous along a finely sampled path, unlike the per-segment direction, so a follower
    interpolating it does not see a jump at every vertex.
    """
    points = _as_polyline(points)
    if len(points) < 2:
        return np.zeros_like(points)
    d = np.empty_like(points)
    d[0] = points[1] - points[0]
    d[-1] = points[-1] - points[-2]
    d[1:-1] = points[2:] - points[:-2]
    n = np.linalg.norm(d, axis=1, keepdims=True)
    unit: np.ndarray = np.divide(d, n, out=np.zeros_like(d), where=n > 0)
    return unit


def heading_rad(vectors: np.ndarray) -> np.ndarray:
    """Heading beta of ENU vectors (..., 3), counter-clockwise from east, in [-pi, pi]."""
    v = np.asarray(vectors, dtype=np.float64)
    return np.arctan2(v[..., 1], v[..., 0])


def elevation_rad(vectors: np.ndarray) -> np.ndarray:
    """Elevation alpha of ENU vectors (..., 3): angle above the horizontal plane."""
    v = np.asarray(vectors, dtype=np.float64)
    return np.arctan2(v[..., 2], np.hypot(v[..., 0], v[..., 1]))


def wrap_angle(angle_rad: float | np.ndarray) -> float | np.ndarray:
    """Wrap to [-pi, pi)."""
    wrapped: float | np.ndarray = (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi
    return wrapped


def yaw_enu_from_ned(yaw_rad: float | np.ndarray) -> float | np.ndarray:
    """MAVLink yaw (clockwise from north) <-> map yaw (counter-clockwise from east); involution."""
    return wrap_angle(np.pi / 2.0 - np.asarray(yaw_rad))


@dataclass(frozen=True)
class ClosestPoints:
    """Closest points on a polyline for M queries (arrays of length M)."""

    point: np.ndarray
    """(M, 3) closest point on the polyline."""
    distance_m: np.ndarray
    """(M,) distance from each query to its closest point (cross-track error)."""
    s_m: np.ndarray
    """(M,) arc length of the closest point from the polyline's first point."""
    segment: np.ndarray
    """(M,) index i of the segment points[i] -> points[i+1] holding the closest point."""


@njit(cache=True, nogil=True)
def _closest_on_segments(points: np.ndarray, queries: np.ndarray, first: int, last: int,
                         seg_out: np.ndarray, frac_out: np.ndarray,
                         dist_out: np.ndarray) -> None:
    for m in range(queries.shape[0]):
        qx, qy, qz = queries[m, 0], queries[m, 1], queries[m, 2]
        best = np.inf
        best_i = first
        best_t = 0.0
        for i in range(first, last):
            ax, ay, az = points[i, 0], points[i, 1], points[i, 2]
            dx = points[i + 1, 0] - ax
            dy = points[i + 1, 1] - ay
            dz = points[i + 1, 2] - az
            len2 = dx * dx + dy * dy + dz * dz
            t = 0.0
            if len2 > 0.0:
                t = ((qx - ax) * dx + (qy - ay) * dy + (qz - az) * dz) / len2
                t = min(max(t, 0.0), 1.0)
            ex = ax + t * dx - qx
            ey = ay + t * dy - qy
            ez = az + t * dz - qz
            d2 = ex * ex + ey * ey + ez * ez
            if d2 < best:
                best, best_i, best_t = d2, i, t
        seg_out[m] = best_i
        frac_out[m] = best_t
        dist_out[m] = np.sqrt(best)


def closest_point_on_polyline(
    points: np.ndarray,
    queries: np.ndarray,
    *,
    s_m: np.ndarray | None = None,
    first_segment: int = 0,
    last_segment: int | None = None,
) -> ClosestPoints:
    """Closest point on the polyline to each query (M, 3) (or one (3,) query -> arrays of 1).

    Exact point-to-segment distances, O(M * segments) in a compiled loop (no (M, N) arrays).
    `first_segment` / `last_segment` (inclusive) restrict the search to a stretch of the
    path, which is how a follower avoids jumping to a nearby later part of a path that
    doubles back. `s_m` (the polyline's arc_length) may be passed to avoid recomputing it.
    Ties go to the earliest segment.
    """
    points = _as_polyline(points)
    queries = np.atleast_2d(np.asarray(queries, dtype=np.float64))
    if queries.shape[1] != 3:
        raise ValueError(f"expected (M, 3) queries, got shape {queries.shape}")
    if s_m is None:
        s_m = arc_length(points)
    count = len(queries)
    if len(points) == 1:
        dist = np.linalg.norm(queries - points[0], axis=1)
        return ClosestPoints(np.repeat(points, count, axis=0), dist, np.zeros(count),
                             np.zeros(count, dtype=np.int64))
    segments = len(points) - 1
    first = min(max(int(first_segment), 0), segments - 1)
    last = segments - 1 if last_segment is None else int(last_segment)
    last = min(max(last, first), segments - 1)
    seg = np.empty(count, dtype=np.int64)
    frac = np.empty(count)
    dist = np.empty(count)
    _closest_on_segments(points, np.ascontiguousarray(queries), first, last + 1, seg, frac, dist)
    a = points[seg]
    point = a + frac[:, None] * (points[seg + 1] - a)
    s_at = s_m[seg] + frac * (s_m[seg + 1] - s_m[seg])
    return ClosestPoints(point, dist, s_at, seg)
