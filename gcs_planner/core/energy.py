"""A multirotor's electrical power from its motion: hover, plus a drag term in the square of
the horizontal speed, plus a climb term. Used where a vehicle's battery data are missing or
implausible (a report must never show a negative energy) and as the cost of climbing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PowerModel:
    """Electrical power, W (defaults: a ~1.5 kg quadrotor, the SITL stub's battery model)."""

    hover_w: float = 180.0
    drag_w_s2_m2: float = 1.2
    """Extra power per (m/s of horizontal speed) squared."""
    climb_w_s_m: float = 60.0
    """Extra power per m/s of climb (about m g / efficiency); descending costs nothing extra."""

    def power_w(self, velocity_m_s: np.ndarray) -> np.ndarray:
        """(M,) power for (M, 3) map-frame velocities relative to the air (the drag term's;
        the ground velocity in calm air)."""
        v = np.asarray(velocity_m_s, dtype=np.float64).reshape(-1, 3)
        horizontal2 = v[:, 0] ** 2 + v[:, 1] ** 2
        return self.hover_w + self.drag_w_s2_m2 * horizontal2 + self.climb_w_s_m * np.maximum(
            v[:, 2], 0.0)

    def energy_j(self, t_s: np.ndarray, velocity_m_s: np.ndarray) -> float:
        """Energy over a sampled flight (trapezoids between samples)."""
        t = np.asarray(t_s, dtype=np.float64)
        if len(t) < 2:
            return 0.0
        power = self.power_w(velocity_m_s)
        return float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))
