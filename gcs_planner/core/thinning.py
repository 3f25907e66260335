"""Thin a dense verified path to the waypoints an autopilot needs, staying in its corridor.

An autopilot does not fly the straight legs through a corner: it turns early, within its
acceptance radius, and steers onto the next leg some way along it (PX4 aims at a point at
least 5 m down the next leg; ArduPilot blends legs with S-curves inside WPNAV_RADIUS). So the
region a corner may cut, the triangle between the legs `corner_cut_m` either side of the
waypoint, must be free with the clearance too, not just the legs.
"""

from __future__ import annotations

import numpy as np

from .heightmap import InflatedMap

AUTOPILOT_CORNER_CUT_M = 5.0
"""How far along each leg an autopilot's turn at a waypoint may reach: PX4 switches legs
within its 2 m acceptance radius and steers at a point at least 5 m down the next one (read in
its PositionSmoothing; measured: docs/autopilots.md#px4-mission-mode)."""
AUTOPILOT_TRACK_MARGIN_M = 1.25
"""How far from matter, beyond the clearance, mission legs keep where the map allows: the real
autopilots fly 0.5-0.75 m off their legs, with headroom (docs/autopilots.md#px4-mission-mode)."""


_BLOCK = 256  # chords judged at once, at most (a block costs K x _BLOCK floats, K the leg's points)


def _farthest_within(points: np.ndarray, i: int, max_deviation_m: float) -> int:
    """The j before the first j >= i + 2 whose chord points[i] -> points[j] passes farther than
    max_deviation_m from one of points[i+1:j] (the last point when none does). The chords
    are judged in blocks of up to _BLOCK at once: one at a time, a leg of a thousand points
    took a thousand numpy calls."""
    n = len(points)
    a = points[i]
    j0 = i + 2
    width = 8
    while j0 < n:
        j1 = min(j0 + width, n)
        ab = points[j0:j1] - a  # (J, 3) chords
        # (K, 3): point i + 1 + k lies between i and chord end j iff k < j - i - 1
        inner = points[i + 1:j1 - 1] - a
        span = np.einsum("ij,ij->i", ab, ab)
        dots = inner @ ab.T  # (K, J)
        t = np.clip(np.divide(dots, span, out=np.zeros_like(dots), where=span > 0), 0.0, 1.0)
        squared = np.einsum("ij,ij->i", inner, inner)[:, None] - 2.0 * t * dots + t * t * span
        between = np.arange(len(inner))[:, None] < (np.arange(j0, j1) - i - 1)[None, :]
        deviation = np.sqrt(np.maximum(np.where(between, squared, 0.0), 0.0).max(axis=0))
        over = np.flatnonzero(deviation > max_deviation_m)
        if len(over):
            return j0 + int(over[0]) - 1
        j0 = j1
        width = min(2 * width, _BLOCK)
    return n - 1


def corner_free(free: InflatedMap, before: np.ndarray, corner: np.ndarray, after: np.ndarray,
                cut_m: float) -> bool:
    """Whether the triangle an autopilot may cut at `corner` (between the legs from `before`
    and to `after`, up to cut_m along each) is free with the clearance: its three sides and a
    fan from the corner to its far side, half a cell apart, each an exact segment check."""
    legs = [np.asarray(before, dtype=np.float64) - corner,
            np.asarray(after, dtype=np.float64) - corner]
    ends = []
    for leg in legs:
        length = float(np.linalg.norm(leg))
        ends.append(corner + leg * (min(cut_m, length) / length) if length > 0 else corner)
    a, b = ends
    count = int(np.ceil(float(np.linalg.norm(b - a)) / (0.5 * free.resolution_m))) + 1
    far_side = a + (b - a) * np.linspace(0.0, 1.0, count)[:, None]
    starts = np.vstack([np.repeat(corner[None], count, axis=0), a[None]])
    return bool(free.segments_free(starts, np.vstack([far_side, b[None]])).all())


def thin_path(points: np.ndarray, free: InflatedMap, max_deviation_m: float = 0.5, *,
              corner_cut_m: float = 0.0, approach: np.ndarray | None = None,
              departure: np.ndarray | None = None,
              preferred: InflatedMap | None = None) -> np.ndarray:
    """Greedy: from each kept point, jump to the farthest point whose straight chord is free
    with the clearance, stays within max_deviation_m of the dense path and (corner_cut_m > 0)
    leaves the corner at the kept point free to cut. Returns indices.

    The straight chords between kept indices, corners cut, are what an autopilot flies in
    mission mode, so they are what is verified here. `approach` and `departure`: where the
    vehicle comes from before the first point and goes after the last (the vertical take-off
    and landing): those two corners are checked too.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n <= 2:
        return np.arange(n)

    def leg_ok(space: InflatedMap, previous: np.ndarray | None, i: int, j: int) -> bool:
        return bool(space.segments_free(points[i][None], points[j][None])[0]) and (
            corner_cut_m <= 0 or previous is None
            or corner_free(space, previous, points[i], points[j], corner_cut_m))

    spaces = [free] if preferred is None else [preferred, free]

    kept = [0]
    i = 0
    previous = approach
    while i < n - 1:
        best = _farthest_within(points, i, max_deviation_m)
        # The deviation test is monotone enough to stop at its first failure; the clearance
        # and corner tests are not (a chord can clip a corner and clear again), so walk back.
        for space in spaces:
            j = best
            while j > i + 1 and not leg_ok(space, previous, i, j):
                j -= 1
            if space is free or leg_ok(space, previous, i, j):
                break
        kept.append(j)
        previous, i = points[i], j
    if departure is not None and corner_cut_m > 0 and len(kept) > 1:
        last, before = kept[-1], points[kept[-2]]
        # The corner into the landing: where it cannot be cut, keep the dense path's points.
        if not corner_free(free, before, points[last], departure, corner_cut_m):
            kept[-2:-1] = range(kept[-2], last)
    return np.asarray(kept)
