"""What a path costs: its length (the thesis's criterion, the default), its flight time at the
vehicle's speed limits, or the energy the vehicle's power model spends on it.

Every stage optimises the same per-segment cost

    w_length * |ab| + w_time * t(ab) + w_air * t(ab) * |air(ab)|^2 + w_climb * max(dz, 0),
    t(ab) = max(horizontal / g(ab), climb / v_climb, descent / v_descent),

where g is the fastest ground speed along ab (v_max in calm air; in wind, what the vehicle's
airspeed limit leaves: core.wind, at the segment's mean height) and air(ab) the horizontal
airspeed vector flying ab in t(ab). It is homogeneous in the segment and, in a wind that does
not change with height, obeys the triangle inequality, so any-angle searches and shortcuts
stay sound; numba kernels (guidance) evaluate it per edge. The energy objective's weights
come from core.energy.PowerModel (the one power model): hover power for t(ab), its drag term
on the airspeed, its extra power per m/s of climb. `path_energy_j` evaluates the model itself
on a path flown at its segment speeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit
from scipy.spatial import ConvexHull

from .energy import PowerModel
from .wind import CALM, Wind, max_ground_speed

__all__ = ["OBJECTIVES", "CostModel", "cost_model", "edge_cost", "path_climb_m",
           "path_energy_j", "path_time_s", "profile_energy_j", "segment_times_s"]

OBJECTIVES = ("length", "time", "energy")


@dataclass(frozen=True)
class CostModel:
    """Weights of the per-segment cost and the speed limits t(ab) uses."""

    objective: str
    weight_length: float
    weight_time: float
    weight_climb: float
    max_speed_m_s: float
    max_climb_m_s: float
    max_descent_m_s: float
    weight_air: float = 0.0
    """Per second and (m/s of horizontal airspeed) squared: the power model's drag term."""
    max_airspeed_m_s: float = math.inf
    wind: Wind = CALM

    def as_array(self) -> np.ndarray:
        """(w_length, w_time, w_climb, v_max, v_climb, v_descent, w_air, max airspeed, windy,
        *Wind.as_array(), K, *wind_facets) for the numba kernels (windy: the cost depends on
        the wind; K facets of wind_facets, 0 without)."""
        windy = not self.wind.calm and bool(self.weight_time or self.weight_air)
        facets = self.wind_facets if windy else np.zeros((0, 3))
        return np.array([self.weight_length, self.weight_time, self.weight_climb,
                         self.max_speed_m_s, self.max_climb_m_s, self.max_descent_m_s,
                         self.weight_air, min(self.max_airspeed_m_s, 1e9), float(windy),
                         *self.wind.as_array(), len(facets), *facets.ravel()])

    @cached_property
    def wind_facets(self) -> np.ndarray:
        """(K, 3) half-planes n.x <= b of a convex set whose gauge, max(n.D / b), is at most
        the cost of any horizontal displacement D at any height, and of any path flown by
        one (a gauge is subadditive): the convex hull of the distance one unit of cost buys in
        each direction at its cheapest height. (0, 3) where some direction cannot be flown at
        any height (the heuristic then falls back to least_cost_per_m)."""
        unit, least = self._cheapest_metres(48)
        if not np.isfinite(least).all() or (least <= 0).any():
            return np.zeros((0, 3))
        hull = ConvexHull(unit / least[:, None])
        normal, offset = hull.equations[:, :2], -hull.equations[:, 2]
        # Sampled directions and heights miss a little of the true set: a 2 % wider one.
        facets: np.ndarray = np.column_stack([normal, 1.02 * offset])
        return facets

    def _cheapest_metres(self, directions: int) -> tuple[np.ndarray, np.ndarray]:
        """Evenly spread horizontal unit directions (K, 2) and the cost of a metre along each
        at its cheapest height of the wind's profile (K,)."""
        angles = np.linspace(0.0, 2.0 * np.pi, directions, endpoint=False)
        unit = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
        heights = [self.wind.ground_z_m] if self.wind.profile != "sqrt" else \
            self.wind.ground_z_m + np.linspace(0.0, 1.0, 21) ** 2 * self.wind.reference_height_m
        least = np.full(directions, np.inf)
        for z in heights:
            a = np.zeros((directions, 3)) + [0.0, 0.0, z]
            least = np.minimum(least, self.costs(a, a + unit))
        return unit[:, :2], least

    def path_cost(self, path: np.ndarray) -> float:
        """Cost of a polyline (N, 3) under this model."""
        return float(self.segment_costs(path).sum())

    def segment_costs(self, path: np.ndarray) -> np.ndarray:
        p = np.asarray(path, dtype=np.float64)
        return self.costs(p[:-1], p[1:])

    def costs(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Cost of each segment a -> b, (M, 3) each (inf where the wind forbids it)."""
        delta = b - a
        costs: np.ndarray = (self.weight_length * np.linalg.norm(delta, axis=1)
                             + self.weight_climb * np.maximum(delta[:, 2], 0.0))
        if self.weight_time == 0.0 and self.weight_air == 0.0:
            return costs  # length: no times (the GA's hot path)
        seconds = self.times(a, b)
        if self.weight_time != 0.0:
            costs = costs + self.weight_time * seconds
        if self.weight_air != 0.0:
            with np.errstate(divide="ignore", invalid="ignore"):
                air = np.where(seconds[:, None] > 0, delta[:, :2] / seconds[:, None], 0.0)
            air = air - self.wind.at(0.5 * (a[:, 2] + b[:, 2]))
            costs = costs + self.weight_air * seconds * np.einsum("ij,ij->i", air, air)
        return costs

    def times(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """t(ab) of each segment a -> b (inf where the wind blows faster than it can fly)."""
        delta = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
        horizontal = np.hypot(delta[:, 0], delta[:, 1])
        ground = self.ground_speeds(delta, 0.5 * (a[:, 2] + b[:, 2]))
        vertical = np.where(delta[:, 2] > 0, delta[:, 2] / self.max_climb_m_s,
                            -delta[:, 2] / self.max_descent_m_s)
        with np.errstate(divide="ignore", invalid="ignore"):
            flat = np.where(horizontal > 0, horizontal / ground, 0.0)
        seconds: np.ndarray = np.maximum(flat, vertical)
        return seconds

    def ground_speeds(self, delta: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(M,) fastest horizontal ground speed along each displacement at map heights z."""
        return max_ground_speed(delta[:, :2], self.wind.at(z), self.max_airspeed_m_s,
                                self.max_speed_m_s)

    def least_cost_per_m(self) -> float:
        """A lower bound of the cost of a horizontal metre, any direction and height: the
        heuristic's scale."""
        if self.wind.calm:
            return self.weight_length + (self.weight_time + self.weight_air * min(
                self.max_speed_m_s, self.max_airspeed_m_s) ** 2) / min(
                    self.max_speed_m_s, self.max_airspeed_m_s)
        # The sampled directions and heights miss the exact minimum.
        return 0.95 * float(self._cheapest_metres(360)[1].min())


def cost_model(objective: str, max_speed_m_s: float, max_climb_m_s: float,
               max_descent_m_s: float, power: PowerModel = PowerModel(), *,
               max_airspeed_m_s: float = math.inf, wind: Wind = CALM) -> CostModel:
    """The cost model of an objective: "length", "time" or "energy" (joules, PowerModel), in
    this wind for a vehicle holding at most max_airspeed_m_s."""
    limits = (max_speed_m_s, max_climb_m_s, max_descent_m_s)
    if objective == "length":
        return CostModel(objective, 1.0, 0.0, 0.0, *limits, max_airspeed_m_s=max_airspeed_m_s,
                         wind=wind)
    if objective == "time":
        return CostModel(objective, 0.0, 1.0, 0.0, *limits, max_airspeed_m_s=max_airspeed_m_s,
                         wind=wind)
    if objective == "energy":
        hover_w = float(power.power_w(np.zeros((1, 3)))[0])
        climb_w = float(power.power_w(np.array([[0.0, 0.0, max_climb_m_s]]))[0]) - hover_w
        # Climbing at v_climb costs climb_w more for dz / v_climb seconds: J per metre climbed.
        return CostModel(objective, 0.0, hover_w, climb_w / max_climb_m_s, *limits,
                         weight_air=power.drag_w_s2_m2, max_airspeed_m_s=max_airspeed_m_s,
                         wind=wind)
    raise ValueError(f"unknown objective {objective!r}: one of {', '.join(OBJECTIVES)}")


def segment_times_s(path: np.ndarray, max_speed_m_s: float, max_climb_m_s: float,
                    max_descent_m_s: float, *, max_airspeed_m_s: float = math.inf,
                    wind: Wind = CALM) -> np.ndarray:
    """Time of each segment flown at the speed limits (no acceleration phases)."""
    p = np.asarray(path, dtype=np.float64)
    model = cost_model("time", max_speed_m_s, max_climb_m_s, max_descent_m_s,
                       max_airspeed_m_s=max_airspeed_m_s, wind=wind)
    return model.times(p[:-1], p[1:])


def path_time_s(path: np.ndarray, max_speed_m_s: float, max_climb_m_s: float,
                max_descent_m_s: float) -> float:
    return float(segment_times_s(path, max_speed_m_s, max_climb_m_s, max_descent_m_s).sum())


def path_climb_m(path: np.ndarray) -> float:
    """Metres climbed along a path (descents do not count)."""
    return float(np.maximum(np.diff(np.asarray(path, dtype=np.float64)[:, 2]), 0.0).sum())


def path_energy_j(path: np.ndarray, max_speed_m_s: float, max_climb_m_s: float,
                  max_descent_m_s: float, power: PowerModel = PowerModel(), *,
                  max_airspeed_m_s: float = math.inf, wind: Wind = CALM) -> float:
    """PowerModel's energy for the path flown segment by segment at the speed limits (its
    drag term on the airspeed, in this wind)."""
    p = np.asarray(path, dtype=np.float64)
    seconds = segment_times_s(p, max_speed_m_s, max_climb_m_s, max_descent_m_s,
                              max_airspeed_m_s=max_airspeed_m_s, wind=wind)
    return profile_energy_j(p, np.concatenate([[0.0], np.cumsum(seconds)]), power, wind)


def profile_energy_j(points: np.ndarray, t_s: np.ndarray, power: PowerModel = PowerModel(),
                     wind: Wind = CALM) -> float:
    """PowerModel's energy flying through points (N, 3) at times t_s (N,), each segment at
    its mean velocity, its drag term on the airspeed in this wind (a TimedPath's profile:
    its accelerations and corners included)."""
    p = np.asarray(points, dtype=np.float64)
    seconds = np.diff(np.asarray(t_s, dtype=np.float64))
    moving = seconds > 0
    velocity = np.diff(p, axis=0)[moving] / seconds[moving, None]
    air = velocity.copy()
    air[:, :2] -= wind.at(0.5 * (p[:-1, 2] + p[1:, 2])[moving])
    return float(np.sum(power.power_w(air) * seconds[moving]))


@njit(cache=True, nogil=True)
def edge_cost(w: np.ndarray, ax: float, ay: float, az: float, bx: float, by: float,
              bz: float) -> float:
    """The per-segment cost for numba kernels; w is CostModel.as_array()."""
    dx, dy, dz = bx - ax, by - ay, bz - az
    horizontal = (dx * dx + dy * dy) ** 0.5
    cost = 0.0
    if w[0] != 0.0:
        cost += w[0] * (horizontal * horizontal + dz * dz) ** 0.5
    if w[1] != 0.0 or w[6] != 0.0:
        we, wn = 0.0, 0.0
        if w[8] != 0.0:
            we, wn = w[9], w[10]
            if w[11] != 0.0:  # sqrt profile at the segment's mean height
                share = (0.5 * (az + bz) - w[13]) / w[12]
                scale = min(max(share, 0.0), 1.0) ** 0.5
                we, wn = we * scale, wn * scale
        ground = min(w[3], w[7])
        if horizontal > 0.0 and w[8] != 0.0:
            along = (dx * we + dy * wn) / horizontal
            room = w[7] * w[7] - (we * we + wn * wn) + along * along
            if room < 0.0:
                return np.inf
            ground = min(w[3], along + room**0.5)
            if ground <= 1e-9:
                return np.inf
        vertical = dz / w[4] if dz > 0.0 else -dz / w[5]
        seconds = max(horizontal / ground, vertical)
        cost += w[1] * seconds
        if w[6] != 0.0 and seconds > 0.0:
            airx, airy = dx / seconds - we, dy / seconds - wn
            cost += w[6] * seconds * (airx * airx + airy * airy)
    if w[2] != 0.0 and dz > 0.0:
        cost += w[2] * dz
    return cost
