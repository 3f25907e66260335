"""A steady horizontal wind and what it leaves of a multirotor's speed.

The vehicle holds an airspeed of at most max_airspeed (what its tilt limit balances against
drag); its ground velocity is the air-relative one plus the wind. Flying along a horizontal
direction u, the fastest ground speed g solves |g u - w| = max_airspeed:

    g = u.w + sqrt(max_airspeed^2 - |w|^2 + (u.w)^2),

capped by the autopilot's ground-speed limit. The reachable ground velocities (two discs
intersected) form a convex set, so the time to cover a displacement is a norm-like gauge:
any-angle searches keep the triangle inequality.

The mean wind grows with height as ArduPilot's SITL shapes it (SIM_WIND_T 0: times
sqrt(height / reference) below the reference height, full strength above), or is uniform.
Heights are above the take-off ground (ground_z_m in the map frame), as the autopilot's
are above home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CALM", "PROFILES", "Wind", "max_ground_speed", "wind_from_bearing"]

PROFILES = ("uniform", "sqrt")


def wind_from_bearing(speed_m_s: float, from_deg: float) -> tuple[float, float]:
    """(east, north) m/s of a wind of this speed blowing from this compass bearing."""
    b = math.radians(from_deg)
    return (-speed_m_s * math.sin(b), -speed_m_s * math.cos(b))


@dataclass(frozen=True)
class Wind:
    """The air's velocity (east, north; m/s, at full strength) and its height profile."""

    east_m_s: float = 0.0
    north_m_s: float = 0.0
    profile: str = "uniform"
    """"uniform", or "sqrt": times sqrt(height / reference_height_m) below it."""
    reference_height_m: float = 60.0
    ground_z_m: float = 0.0
    """Map z of the height profile's zero: the take-off ground."""

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.east_m_s, self.north_m_s)

    @property
    def from_deg(self) -> float:
        """Compass bearing the wind blows from (0 north, 90 east)."""
        return math.degrees(math.atan2(-self.east_m_s, -self.north_m_s)) % 360.0

    @property
    def calm(self) -> bool:
        return self.east_m_s == 0.0 and self.north_m_s == 0.0

    def scale(self, z: np.ndarray | float) -> np.ndarray:
        """Share of full strength at map heights z."""
        z = np.asarray(z, dtype=np.float64)
        if self.profile != "sqrt":
            return np.ones_like(z)
        height = np.clip((z - self.ground_z_m) / self.reference_height_m, 0.0, 1.0)
        share: np.ndarray = np.sqrt(height)
        return share

    def at(self, z: np.ndarray | float) -> np.ndarray:
        """(..., 2) east, north wind at map heights z."""
        wind: np.ndarray = self.scale(z)[..., None] * np.array([self.east_m_s, self.north_m_s])
        return wind

    def as_array(self) -> np.ndarray:
        """(east, north, sqrt profile 1/0, reference height, ground z) for numba kernels."""
        return np.array([self.east_m_s, self.north_m_s, 1.0 if self.profile == "sqrt" else 0.0,
                         self.reference_height_m, self.ground_z_m])


def max_ground_speed(direction_en: np.ndarray, wind_en: np.ndarray, max_airspeed_m_s: float,
                     max_speed_m_s: float) -> np.ndarray:
    """(M,) fastest ground speed along horizontal directions or displacements (M, 2) in winds
    (M, 2): at most max_speed_m_s, 0 where the wind blows the vehicle back faster than it can
    fly (a zero displacement: the speed holding still across the wind)."""
    d = np.asarray(direction_en, dtype=np.float64).reshape(-1, 2)
    w = np.asarray(wind_en, dtype=np.float64).reshape(-1, 2)
    length = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(length[:, None] > 1e-12, d / length[:, None], 0.0)
    along = np.einsum("ij,ij->i", u, w)
    room = max_airspeed_m_s**2 - np.einsum("ij,ij->i", w, w) + along * along
    g = along + np.sqrt(np.maximum(room, 0.0))
    return np.where(room >= 0.0, np.clip(g, 0.0, max_speed_m_s), 0.0)


CALM = Wind()
"""No wind."""
