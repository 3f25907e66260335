"""Keep-out zones: the mission's `zones:` and the MQTT `zone` command share this model.

A zone is a prism: a polygon (map metres or WGS84) or a circle, from floor_m to ceiling_m
above the ground under it. Where it is placed on the map and what it does to the plan is
gcs_planner.plan.zones.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

MAX_ZONE_VERTICES = 100
"""A polygon of more vertices is refused: a keep-out is a few corners (a crane's reach, a
block), and each vertex is a fence item uploaded to the autopilot."""
ZONE_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,63}$"

XY = tuple[float, float]
Vertices = Annotated[list[XY], Field(min_length=3, max_length=MAX_ZONE_VERTICES)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CircleSettings(_Strict):
    """A circle: exactly one of center and center_wgs84, and its radius."""

    center: XY | None = None
    """Map metres [x, y]."""
    center_wgs84: XY | None = None
    """[lat_deg, lon_deg] (a map placed on Earth)."""
    radius_m: Annotated[float, Field(gt=0)]
    """Kept out as the regular polygon of 64 sides around the circle."""

    @model_validator(mode="after")
    def _one_center(self) -> CircleSettings:
        if (self.center is None) == (self.center_wgs84 is None):
            raise ValueError("give exactly one of center [x, y] and center_wgs84 [lat, lon]")
        if self.center_wgs84 is not None:
            _check_lat_lon(self.center_wgs84)
        return self


class ZoneSettings(_Strict):
    """One keep-out volume: exactly one of polygon, polygon_wgs84 and circle."""

    id: Annotated[str, Field(pattern=ZONE_ID_PATTERN)]
    """Unique among the zones: 1 to 64 letters, digits and `_ . : -`, the first a letter or
    digit; the figures, the fence note and MQTT's clear_zone name the zone by it."""
    polygon: Vertices | None = None
    """[[x, y], ...] map metres."""
    polygon_wgs84: Vertices | None = None
    """[[lat_deg, lon_deg], ...] (a map placed on Earth)."""
    circle: CircleSettings | None = None
    """{center: [x, y] or center_wgs84: [lat_deg, lon_deg], radius_m}."""
    floor_m: Annotated[float, Field(ge=0)] = 0.0
    """Bottom above the ground under the zone (0: from the ground)."""
    ceiling_m: Annotated[float, Field(gt=0)] | None = None
    """Top above the ground (null: unlimited)."""

    @model_validator(mode="after")
    def _one_shape(self) -> ZoneSettings:
        given = [k for k in ("polygon", "polygon_wgs84", "circle") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of polygon, polygon_wgs84 and circle")
        if self.polygon_wgs84 is not None:
            for vertex in self.polygon_wgs84:
                _check_lat_lon(vertex)
        if self.ceiling_m is not None and self.ceiling_m <= self.floor_m:
            raise ValueError(f"ceiling_m {self.ceiling_m:g} must be above floor_m "
                             f"{self.floor_m:g}")
        vertices = self.polygon or self.polygon_wgs84
        if vertices is not None and _area(vertices) <= 0.0:
            raise ValueError("the polygon has no area (its corners are in a line)")
        return self

    @property
    def geographic(self) -> bool:
        """Given in WGS84 degrees (needs a map placed on Earth)."""
        return self.polygon_wgs84 is not None or (
            self.circle is not None and self.circle.center_wgs84 is not None)


def _check_lat_lon(vertex: XY) -> None:
    lat, lon = vertex
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ValueError(f"[{lat:g}, {lon:g}] is not [lat_deg, lon_deg] (-90..90, -180..180)")


def _area(vertices: list[XY]) -> float:
    x = [v[0] for v in vertices]
    y = [v[1] for v in vertices]
    twice = sum(x[i] * y[i - 1] - x[i - 1] * y[i] for i in range(len(x)))
    return math.fabs(twice) / 2.0
