"""Time parameterisation: a speed profile along a path within the vehicle's limits.

The profile is the classic two-pass one (forward: accelerate, backward: brake) over a speed
ceiling that combines

- the horizontal speed limit and the climb / descent limits for the direction of travel (in
  wind, the horizontal ground speed the vehicle's airspeed limit leaves: core.wind),
- a lateral-acceleration limit v <= sqrt(a_lat / kappa) on the discrete curvature, applied
  over a window of +-(v_max * lag_s) of arc length, so a vehicle whose velocity lags the
  command by lag_s has already slowed when it reaches a bend,

and a tangential acceleration limit. Lateral and tangential limits split the total
acceleration budget as a friction circle (0.6 / 0.8 of max_accel by default: 0.6^2 + 0.8^2
= 1), so a vehicle never needs more than max_accel at once. Between samples the acceleration
is constant, hence v^2 is linear in s and dt = 2 ds / (v0 + v1) exactly. It starts and ends
at rest.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .wind import CALM, Wind, max_ground_speed

__all__ = ["MIN_GROUND_SPEED_M_S", "TimedPath", "densify", "time_parameterize"]

MIN_GROUND_SPEED_M_S = 1.0
"""Least horizontal ground speed a path may be planned with into the wind."""


@dataclass(frozen=True, eq=False)
class TimedPath:
    """A path with a speed profile. Arrays are (N, 3) and (N,); constant acceleration between
    samples.

    points: map-frame metres; s_m: arc length from the start; speed_m_s: speed along the path
    at each point (0 at both ends); t_s: time at each point (t_s[0] = 0); duration_s = t_s[-1].
    """

    points: np.ndarray
    s_m: np.ndarray
    speed_m_s: np.ndarray
    t_s: np.ndarray
    duration_s: float

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def _locate(
        self, t: np.ndarray | float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Segment index, time into it, its start speed, acceleration and length, for each t."""
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration_s)
        last = max(len(self.t_s) - 2, 0)
        seg = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, last)
        ds = np.diff(self.s_m, append=self.s_m[-1])[seg]
        v0 = self.speed_m_s[seg]
        v1 = self.speed_m_s[np.minimum(seg + 1, len(self.s_m) - 1)]
        accel = np.where(ds > 0, (v1 * v1 - v0 * v0) / np.maximum(2.0 * ds, 1e-12), 0.0)
        return seg, t - self.t_s[seg], v0, accel, ds

    def s_at(self, t: np.ndarray | float) -> np.ndarray:
        """Arc length reached at time t (clipped to [0, duration])."""
        seg, tau, v0, accel, ds = self._locate(t)
        s: np.ndarray = self.s_m[seg] + np.clip(v0 * tau + 0.5 * accel * tau * tau, 0.0, ds)
        return s

    def state_at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Reference position (..., 3) and velocity (..., 3) at time t, as the profile flies it."""
        seg, tau, v0, accel, ds = self._locate(t)
        along = np.clip(v0 * tau + 0.5 * accel * tau * tau, 0.0, ds)
        speed = np.maximum(v0 + accel * tau, 0.0)
        if len(self.points) < 2:
            zero = np.zeros(np.shape(seg) + (3,))
            return self.points[0] + zero, zero
        start = self.points[seg]
        delta = self.points[seg + 1] - start
        unit = delta / np.maximum(ds, 1e-12)[..., None]
        return start + unit * along[..., None], unit * speed[..., None]

    def speed_at_s(self, s: np.ndarray | float) -> np.ndarray:
        """Profile speed at arc length s (v^2 is linear in s between samples)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length_m)
        v2 = np.interp(s, self.s_m, self.speed_m_s**2)
        speed: np.ndarray = np.sqrt(np.maximum(v2, 0.0))
        return speed

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "duration_s": round(self.duration_s, 3),
            "points": np.round(self.points, 3).tolist(),
            "s_m": np.round(self.s_m, 3).tolist(),
            "speed_m_s": np.round(self.speed_m_s, 3).tolist(),
            "t_s": np.round(self.t_s, 3).tolist(),
        }


def densify(points: np.ndarray, max_step_m: float, min_pieces: int = 1) -> np.ndarray:
    """Keep every vertex and split each segment into equal pieces no longer than max_step_m."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return p.copy()
    seg_len = np.linalg.norm(np.diff(p, axis=0), axis=1)
    pieces = np.maximum(np.ceil(seg_len / max_step_m).astype(np.intp), min_pieces)
    out = [p[:1]]
    for a, b, k in zip(p[:-1], p[1:], pieces, strict=True):
        frac = np.arange(1, k + 1, dtype=np.float64)[:, None] / k
        out.append(a + (b - a) * frac)
    return np.concatenate(out)


def _drop_repeats(p: np.ndarray) -> np.ndarray:
    keep = np.ones(len(p), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9
    return p[keep]


def _window_min(values: np.ndarray, s: np.ndarray, half_width: float) -> np.ndarray:
    """min of values over |s_j - s_i| <= half_width, for sorted s."""
    lo = np.searchsorted(s, s - half_width, side="left")
    hi = np.searchsorted(s, s + half_width, side="right")
    # Sparse table of minima: O(n log n), exact.
    table = [values]
    width = 1
    while 2 * width <= len(values):
        prev = table[-1]
        table.append(np.minimum(prev[:-width], prev[width:]))
        width *= 2
    span = hi - lo
    level = np.floor(np.log2(np.maximum(span, 1))).astype(np.intp)
    out = np.empty_like(values)
    for k in np.unique(level):
        idx = np.nonzero(level == k)[0]
        row = table[k]
        out[idx] = np.minimum(row[lo[idx]], row[hi[idx] - (1 << k)])
    return out


def time_parameterize(
    points: np.ndarray,
    max_speed_m_s: float,
    max_climb_m_s: float,
    max_descent_m_s: float,
    max_accel_m_s2: float,
    *,
    max_lateral_accel_m_s2: float | None = None,
    max_tangential_accel_m_s2: float | None = None,
    lag_s: float = 0.3,
    max_step_m: float = 1.0,
    start_speed_m_s: float = 0.0,
    max_airspeed_m_s: float = float("inf"),
    wind: Wind = CALM,
) -> TimedPath:
    """Speed profile along a polyline, at rest at both ends (or starting at start_speed_m_s,
    within the first point's limits: a path taken over in motion).

    max_speed_m_s bounds the horizontal ground speed (and, in `wind`, what max_airspeed_m_s
    leaves of it: at least MIN_GROUND_SPEED_M_S, the planner refuses less), max_climb_m_s /
    max_descent_m_s the vertical one; lateral and tangential accelerations default to 0.6 and
    0.8 x max_accel_m_s2.
    The returned points keep every input vertex, with segments split to <= max_step_m.
    """
    p = _drop_repeats(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    if len(p) < 2:
        z = np.zeros(len(p))
        return TimedPath(p, z, z.copy(), z.copy(), 0.0)
    a_lat = 0.6 * max_accel_m_s2 if max_lateral_accel_m_s2 is None else max_lateral_accel_m_s2
    a_tan = 0.8 * max_accel_m_s2 if max_tangential_accel_m_s2 is None else max_tangential_accel_m_s2
    p = densify(p, max_step_m, min_pieces=2 if len(p) == 2 else 1)
    delta = np.diff(p, axis=0)
    ds = np.linalg.norm(delta, axis=1)
    unit = delta / ds[:, None]
    s = np.concatenate([[0.0], np.cumsum(ds)])

    # Direction limits per segment: horizontal speed, climb, descent.
    horizontal = np.hypot(unit[:, 0], unit[:, 1])
    ground = np.full(len(ds), min(max_speed_m_s, max_airspeed_m_s))
    if not wind.calm:
        ground = np.maximum(max_ground_speed(unit[:, :2], wind.at(0.5 * (p[:-1, 2] + p[1:, 2])),
                                             max_airspeed_m_s, max_speed_m_s),
                            MIN_GROUND_SPEED_M_S)
    with np.errstate(divide="ignore"):
        seg_cap = np.minimum.reduce([
            np.where(horizontal > 1e-12, ground / horizontal, np.inf),
            np.where(unit[:, 2] > 1e-12, max_climb_m_s / unit[:, 2], np.inf),
            np.where(unit[:, 2] < -1e-12, max_descent_m_s / -unit[:, 2], np.inf),
        ])
    cap = np.empty(len(p))
    cap[0], cap[-1] = seg_cap[0], seg_cap[-1]
    cap[1:-1] = np.minimum(seg_cap[:-1], seg_cap[1:])

    # Curvature at interior points: turning angle over the mean adjacent segment length.
    cos_turn = np.clip(np.einsum("ij,ij->i", unit[:-1], unit[1:]), -1.0, 1.0)
    kappa = np.zeros(len(p))
    kappa[1:-1] = np.arccos(cos_turn) / (0.5 * (ds[:-1] + ds[1:]))
    with np.errstate(divide="ignore"):
        bend_cap = np.where(kappa > 1e-9, np.sqrt(a_lat / np.maximum(kappa, 1e-12)), np.inf)
    top_speed = float(np.max(np.where(np.isfinite(seg_cap), seg_cap, max_speed_m_s)))
    bend_cap = _window_min(bend_cap, s, top_speed * lag_s)
    cap = np.minimum(cap, bend_cap)

    v = np.minimum(cap, np.inf)
    v[0] = min(v[0], max(float(start_speed_m_s), 0.0))
    v[-1] = 0.0
    for i in range(len(p) - 1):  # forward: accelerate
        v[i + 1] = min(v[i + 1], np.sqrt(v[i] * v[i] + 2.0 * a_tan * ds[i]))
    for i in range(len(p) - 2, -1, -1):  # backward: brake
        v[i] = min(v[i], np.sqrt(v[i + 1] * v[i + 1] + 2.0 * a_tan * ds[i]))
    dt = 2.0 * ds / (v[:-1] + v[1:])
    t = np.concatenate([[0.0], np.cumsum(dt)])
    return TimedPath(p, s, v, t, float(t[-1]))
