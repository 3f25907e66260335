"""Keep-out zones on the map: placed in map metres, burnt into the height map the planner and
the verifier use, and measured against independently of it.

A height map holds one column of matter per cell and one ceiling over it, no overhang, so a
zone is kept out as one of two columns: a zone from the ground (floor_m 0) is matter up to
its ceiling_m (flown over when that is under the flight ceiling); a zone that starts higher
lowers the ceiling over its cells to its floor (flown under, never over). The cells burnt are
those whose centres lie within half a cell's diagonal of the polygon, so they cover it: the
vehicle's clearance from the cells is its clearance from the zone. Pure computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import shapely

from ..core.heightmap import HeightMap
from ..errors import MissionError
from ..mission.zones import ZoneSettings
from .world import World, map_xy, wgs84_of

__all__ = ["CIRCLE_SIDES", "Zone", "ground_z", "place_zone", "with_zones", "zone_distance",
           "zone_holds", "zoned_height_map"]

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


def place_zone(world: World, settings: ZoneSettings) -> Zone:
    """The zone in map metres (WGS84 corners through the map's own placing); MissionError
    when it lies wholly off the map."""
    circle = circle_wgs84 = None
    if settings.circle is not None:
        c = settings.circle
        if c.center_wgs84 is not None:
            circle_wgs84 = (float(c.center_wgs84[0]), float(c.center_wgs84[1]))
            cx, cy = map_xy(world, *circle_wgs84)
        else:
            assert c.center is not None
            cx, cy = float(c.center[0]), float(c.center[1])
        circle = (cx, cy, float(c.radius_m))
        # Circumscribed: the polygon's edges touch the circle, its corners lie outside.
        r = c.radius_m / math.cos(math.pi / CIRCLE_SIDES)
        angle = np.linspace(0.0, 2.0 * math.pi, CIRCLE_SIDES, endpoint=False)
        polygon = np.column_stack([cx + r * np.cos(angle), cy + r * np.sin(angle)])
    elif settings.polygon_wgs84 is not None:
        lat_lon = np.asarray(settings.polygon_wgs84, dtype=np.float64)
        polygon = np.array([map_xy(world, lat, lon) for lat, lon in lat_lon])
    else:
        polygon = np.asarray(settings.polygon, dtype=np.float64)
    if circle is not None and circle_wgs84 is None:
        lat, lon = wgs84_of(world, np.array([circle[:2]]))
        circle_wgs84 = (float(lat[0]), float(lon[0]))
    lat, lon = wgs84_of(world, polygon)
    zone = Zone(settings.id, polygon, np.column_stack([lat, lon]), float(settings.floor_m),
                settings.ceiling_m, circle, circle_wgs84, settings)
    hm = world.height_map
    if not zone.shape.intersects(shapely.box(0.0, 0.0, hm.x_max, hm.y_max)):
        raise MissionError(f"{world.mission.source}: zone {settings.id} lies wholly off the "
                           f"map (x 0..{hm.x_max:g}, y 0..{hm.y_max:g} m)")
    return zone


def ground_z(world: World) -> np.ndarray | None:
    """The bare ground's map z per cell (image row order), None where it is z = 0 (a
    picture map)."""
    place = world.place
    if place is None:
        return None
    return (place.ground_m - np.float32(place.datum_m)).astype(np.float32)


def _ground_at(world: World, xy: np.ndarray) -> np.ndarray:
    ground = ground_z(world)
    if ground is None:
        return np.zeros(len(xy))
    row, col = world.height_map.cell_of(xy)
    return np.asarray(ground[row, col], dtype=np.float64)


def zone_cells(height_map: HeightMap, zone: Zone) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) image order of the cells that cover the zone's polygon."""
    res = height_map.resolution_m
    grown = zone.shape.buffer(res * math.sqrt(0.5))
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
            ceiling[rows, cols] = np.minimum(ceiling[rows, cols], under + np.float32(zone.floor_m))
        else:  # matter up to the zone's top; to the ceiling when it has none
            top = ceiling[rows, cols] if zone.ceiling_m is None else \
                np.minimum(under + np.float32(zone.ceiling_m), ceiling[rows, cols])
            heights[rows, cols] = np.maximum(heights[rows, cols], top)
    # The flat ceiling stays flat where no zone lowered it (no full array for the kernels).
    flat = base.ceiling is None and bool((ceiling == np.float32(base.ceiling_m)).all())
    return HeightMap(heights, base.resolution_m, base.ceiling_m if flat else math.nan,
                     None if flat else ceiling, base.floor_m)


def with_zones(world: World, zones: tuple[Zone, ...] | list[Zone]) -> World:
    """The world with exactly these zones kept out (from the map before any zone)."""
    bare = world.bare_height_map
    height_map = zoned_height_map(bare, tuple(zones), ground_z(world))
    free = height_map.inflated(world.free.clearance_m)
    return replace(world, height_map=height_map, free=free, zones=tuple(zones),
                   unzoned=None if not zones else bare)


def zone_distance(world: World, zone: Zone, points: np.ndarray) -> np.ndarray:
    """Distance (N,) from map-frame points (N, 3) to the zone's volume (0 inside), measured on
    the zone's own shape and band above the ground (not on the map's cells)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    across = shapely.distance(zone.shape, shapely.points(p[:, :2]))
    ground = _ground_at(world, p[:, :2])
    bottom = ground + zone.floor_m
    top = np.full(len(p), np.inf) if zone.ceiling_m is None else ground + zone.ceiling_m
    up = np.maximum.reduce([bottom - p[:, 2], p[:, 2] - top, np.zeros(len(p))])
    return np.asarray(np.hypot(across, up), dtype=np.float64)


def zone_holds(world: World, zone: Zone, point: np.ndarray) -> bool:
    """Is the point inside the zone grown by the vehicle's clearance?"""
    return bool(zone_distance(world, zone, np.asarray(point)[None])[0] < world.free.clearance_m)
