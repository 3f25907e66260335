"""Keep-out zones on the map: placed in map metres, burnt into the height map the planner and
the verifier use (the world's side: place_zone, with_zones, zone_distance and zone_holds
are in plan.world).

A height map holds one column of matter per cell and one ceiling over it, no overhang, so a
zone is kept out as one of two columns: a zone from the ground (floor_m 0) is matter up to
its ceiling_m (flown over when that is under the flight ceiling); a zone that starts higher
lowers the ceiling over its cells to its floor (flown under, never over). The cells burnt are
those whose centres lie within half a cell's diagonal (plus ZONE_MARGIN_M) of the polygon, so
they cover it: the vehicle's clearance from the cells is at least its clearance from the zone.
Pure computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import shapely

from ..core.heightmap import HeightMap
from ..mission.zones import ZoneSettings

__all__ = ["CIRCLE_SIDES", "Zone", "zone_cells", "zoned_height_map"]

ZONE_MARGIN_M = 0.5
"""Burnt this much larger than the zone on every side (out, up, down): a path the planner keeps
the clearance from at the cells' edge would otherwise graze the zone's clearance by the
follower's tracking error (the replan bench saw 0.06-0.29 m over a zone's ceiling)."""
CIRCLE_SIDES = 64
"""A circle is kept out as the regular polygon of this many sides around it."""


@dataclass(frozen=True, eq=False)
class Zone:
    """A zone placed on the map: polygon (N, 2) map metres (a circle's: the polygon around
    it), its corners on Earth (N, 2) lat/lon, the band above the ground, and the circle
    itself ((x, y, radius_m) and its centre on Earth) when it is one."""

    id: str
    polygon: np.ndarray
    polygon_wgs84: np.ndarray
    floor_m: float
    ceiling_m: float | None
    circle: tuple[float, float, float] | None = None
    circle_wgs84: tuple[float, float] | None = None
    settings: ZoneSettings | None = field(default=None, repr=False)

    @cached_property
    def shape(self) -> shapely.Polygon:
        polygon = shapely.Polygon(self.polygon)
        return polygon if polygon.is_valid else shapely.make_valid(polygon)

    @property
    def reaches_the_sky(self) -> bool:
        """From the ground up, unlimited: kept out in 2D (what an autopilot's fence is)."""
        return self.floor_m <= 0.0 and self.ceiling_m is None

    def describe(self) -> str:
        band = (f"{self.floor_m:g}..{self.ceiling_m:g} m" if self.ceiling_m is not None
                else f"from {self.floor_m:g} m up")
        form = (f"circle r {self.circle[2]:g} m" if self.circle is not None
                else f"{len(self.polygon)} corners")
        return f"zone {self.id} ({form}, {band} above the ground)"

    def to_json_dict(self) -> dict[str, object]:
        data: dict[str, object] = {
            "id": self.id, "polygon": np.round(self.polygon, 3).tolist(),
            "polygon_wgs84": np.round(self.polygon_wgs84, 8).tolist(),
            "floor_m": self.floor_m, "ceiling_m": self.ceiling_m}
        if self.circle is not None:
            data["circle"] = {"center": [round(self.circle[0], 3), round(self.circle[1], 3)],
                              "radius_m": self.circle[2],
                              "center_wgs84": list(self.circle_wgs84 or ())}
        return data


def zone_cells(height_map: HeightMap, zone: Zone) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) image order of the cells that cover the zone's polygon."""
    res = height_map.resolution_m
    grown = zone.shape.buffer(res * math.sqrt(0.5) + ZONE_MARGIN_M)
    x0, y0, x1, y1 = grown.bounds
    cols = np.arange(max(math.ceil(x0 / res), 0),
                     min(math.floor(x1 / res), height_map.cols - 1) + 1)
    norths = np.arange(max(math.ceil(y0 / res), 0),
                       min(math.floor(y1 / res), height_map.rows - 1) + 1)
    if len(cols) == 0 or len(norths) == 0:
        return np.empty(0, np.intp), np.empty(0, np.intp)
    east, north = np.meshgrid(cols, norths)
    shapely.prepare(grown)
    inside = shapely.contains_xy(grown, east.ravel() * res, north.ravel() * res)
    return (height_map.rows - 1 - north.ravel()[inside]).astype(np.intp), \
        east.ravel()[inside].astype(np.intp)


def zoned_height_map(base: HeightMap, zones: tuple[Zone, ...] | list[Zone],
                     ground: np.ndarray | None) -> HeightMap:
    """`base` with each zone kept out (see the module docstring). ground: the bare ground's z
    per cell (image order), None for z = 0."""
    if not zones:
        return base
    heights = base.heights.copy()
    ceiling = (np.full_like(heights, base.ceiling_m) if base.ceiling is None
               else base.ceiling.copy())
    for zone in zones:
        rows, cols = zone_cells(base, zone)
        if len(rows) == 0:
            continue
        under = np.float32(0.0) if ground is None else ground[rows, cols]
        if zone.floor_m > 0.0:  # flown under: the ceiling comes down to the zone's floor
            ceiling[rows, cols] = np.minimum(ceiling[rows, cols],
                                             under + np.float32(zone.floor_m - ZONE_MARGIN_M))
        else:  # matter up to the zone's top; to the ceiling when it has none
            top = ceiling[rows, cols] if zone.ceiling_m is None else \
                np.minimum(under + np.float32(zone.ceiling_m + ZONE_MARGIN_M), ceiling[rows, cols])
            heights[rows, cols] = np.maximum(heights[rows, cols], top)
    # The flat ceiling stays flat where no zone lowered it (no full array for the kernels).
    flat = base.ceiling is None and bool((ceiling == np.float32(base.ceiling_m)).all())
    return HeightMap(heights, base.resolution_m, base.ceiling_m if flat else math.nan,
                     None if flat else ceiling, base.floor_m)


