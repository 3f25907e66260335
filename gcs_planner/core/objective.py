"""What a path costs: its length (the thesis's criterion, the default), its flight time at the
vehicle's speed limits, or the energy the vehicle's power model spends on it.

Every stage optimises the same per-segment cost

    w_length * |ab| + w_time * t(ab) + w_climb * max(dz, 0),
    t(ab) = max(horizontal / v_max, climb / v_climb, descent / v_descent),

a linear form that numba kernels (guidance, local search) evaluate per edge and that obeys
the triangle inequality, so any-angle searches and shortcuts stay sound. The energy
objective's weights come from core.energy.PowerModel (the one power model): cruising costs
the power at the speed limit for t(ab), climbing the model's extra power per m/s of climb.
`path_energy_j` evaluates the model itself on a path flown at its segment speeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .energy import PowerModel

__all__ = ["OBJECTIVES", "CostModel", "cost_model", "edge_cost", "path_climb_m",
           "path_energy_j", "path_time_s", "segment_times_s"]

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

    def as_array(self) -> np.ndarray:
        """(w_length, w_time, w_climb, v_max, v_climb, v_descent) for the numba kernels."""
        return np.array([self.weight_length, self.weight_time, self.weight_climb,
                         self.max_speed_m_s, self.max_climb_m_s, self.max_descent_m_s])

    def path_cost(self, path: np.ndarray) -> float:
        """Cost of a polyline (N, 3) under this model."""
        return float(self.segment_costs(path).sum())

    def segment_costs(self, path: np.ndarray) -> np.ndarray:
        return self.delta_costs(np.diff(np.asarray(path, dtype=np.float64), axis=0))

    def delta_costs(self, delta: np.ndarray) -> np.ndarray:
        """Cost of each segment b - a given as (M, 3) deltas."""
        costs: np.ndarray = (
            self.weight_length * np.linalg.norm(delta, axis=1)
            + self.weight_time * _times(delta, self.max_speed_m_s, self.max_climb_m_s,
                                        self.max_descent_m_s)
            + self.weight_climb * np.maximum(delta[:, 2], 0.0))
        return costs


def cost_model(objective: str, max_speed_m_s: float, max_climb_m_s: float,
               max_descent_m_s: float, power: PowerModel = PowerModel()) -> CostModel:
    """The cost model of an objective: "length", "time" or "energy" (joules, PowerModel)."""
    limits = (max_speed_m_s, max_climb_m_s, max_descent_m_s)
    if objective == "length":
        return CostModel(objective, 1.0, 0.0, 0.0, *limits)
    if objective == "time":
        return CostModel(objective, 0.0, 1.0, 0.0, *limits)
    if objective == "energy":
        cruise_w = float(power.power_w(np.array([[max_speed_m_s, 0.0, 0.0]]))[0])
        hover_w = float(power.power_w(np.zeros((1, 3)))[0])
        climb_w = float(power.power_w(np.array([[0.0, 0.0, max_climb_m_s]]))[0]) - hover_w
        # Climbing at v_climb costs climb_w more for dz / v_climb seconds: J per metre climbed.
        return CostModel(objective, 0.0, cruise_w, climb_w / max_climb_m_s, *limits)
    raise ValueError(f"unknown objective {objective!r}: one of {', '.join(OBJECTIVES)}")


def _times(delta: np.ndarray, v: float, climb: float, descent: float) -> np.ndarray:
    vertical = np.where(delta[:, 2] > 0, delta[:, 2] / climb, -delta[:, 2] / descent)
    seconds: np.ndarray = np.maximum(np.hypot(delta[:, 0], delta[:, 1]) / v, vertical)
    return seconds


def segment_times_s(path: np.ndarray, max_speed_m_s: float, max_climb_m_s: float,
                    max_descent_m_s: float) -> np.ndarray:
    """Time of each segment flown at the speed limits (no acceleration phases)."""
    return _times(np.diff(np.asarray(path, dtype=np.float64), axis=0), max_speed_m_s,
                  max_climb_m_s, max_descent_m_s)


def path_time_s(path: np.ndarray, max_speed_m_s: float, max_climb_m_s: float,
                max_descent_m_s: float) -> float:
    return float(segment_times_s(path, max_speed_m_s, max_climb_m_s, max_descent_m_s).sum())


def path_climb_m(path: np.ndarray) -> float:
    """Metres climbed along a path (descents do not count)."""
    return float(np.maximum(np.diff(np.asarray(path, dtype=np.float64)[:, 2]), 0.0).sum())


def path_energy_j(path: np.ndarray, max_speed_m_s: float, max_climb_m_s: float,
                  max_descent_m_s: float, power: PowerModel = PowerModel()) -> float:
    """PowerModel's energy for the path flown segment by segment at the speed limits."""
    p = np.asarray(path, dtype=np.float64)
    seconds = segment_times_s(p, max_speed_m_s, max_climb_m_s, max_descent_m_s)
    moving = seconds > 0
    velocity = np.diff(p, axis=0)[moving] / seconds[moving, None]
    return float(np.sum(power.power_w(velocity) * seconds[moving]))


@njit(cache=True, nogil=True)
def edge_cost(w: np.ndarray, ax: float, ay: float, az: float, bx: float, by: float,
              bz: float) -> float:
    """The per-segment cost for numba kernels; w is CostModel.as_array()."""
    dx, dy, dz = bx - ax, by - ay, bz - az
    horizontal = (dx * dx + dy * dy) ** 0.5
    cost = 0.0
    if w[0] != 0.0:
        cost += w[0] * (horizontal * horizontal + dz * dz) ** 0.5
    if w[1] != 0.0:
        vertical = dz / w[4] if dz > 0.0 else -dz / w[5]
        cost += w[1] * max(horizontal / w[3], vertical)
    if w[2] != 0.0 and dz > 0.0:
        cost += w[2] * dz
    return cost
