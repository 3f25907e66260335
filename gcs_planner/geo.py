"""Map frame <-> global coordinates, anchored at the mission's home (pymap3d, WGS84).

The map frame is ENU metres with its origin at home (the ground of the map's (0, 0) cell);
home.alt_m is that ground's altitude above mean sea level. The map is a flat chart of the
ground, so map z is height above the ground and is exactly the altitude relative to home
(MAVLink's GLOBAL_RELATIVE_ALT frames); x, y convert through the ENU tangent plane at the
ground. The two functions are inverses of each other (to well under a millimetre at 10 km).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt
import pymap3d

__all__ = ["Home", "global_to_map", "map_to_global"]


class Home(Protocol):
    lat_deg: float
    lon_deg: float
    alt_m: float


def map_to_global(points: np.ndarray, home: Home) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Map-frame points (..., 3) -> (lat_deg, lon_deg, alt_rel_m), each of shape (...)."""
    p = np.asarray(points, dtype=np.float64)
    lat, lon, _ = pymap3d.enu2geodetic(
        p[..., 0], p[..., 1], np.zeros_like(p[..., 0]), home.lat_deg, home.lon_deg, home.alt_m
    )
    return np.asarray(lat), np.asarray(lon), p[..., 2].copy()


def global_to_map(
    lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_rel_m: npt.ArrayLike, home: Home
) -> np.ndarray:
    """(lat_deg, lon_deg, alt_rel_m) arrays (or scalars) of one shape -> map-frame points
    (..., 3)."""
    lat = np.asarray(lat_deg, dtype=np.float64)
    lon = np.asarray(lon_deg, dtype=np.float64)
    # The chart point lies on the tangent plane (up = 0), which rises above the ellipsoid
    # away from home: find the geodetic height that puts it there (two fixed-point steps).
    height = np.full_like(lat, home.alt_m)
    for _ in range(3):
        east, north, up = pymap3d.geodetic2enu(lat, lon, height, home.lat_deg, home.lon_deg,
                                               home.alt_m)
        height = height - np.asarray(up)
    z = np.broadcast_to(np.asarray(alt_rel_m, dtype=np.float64), lat.shape)
    return np.stack([np.asarray(east), np.asarray(north), z], axis=-1)
