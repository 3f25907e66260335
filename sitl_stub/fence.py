"""The geofence as PX4 and ArduPilot enforce it: inclusion / exclusion polygons and circles of
the fence list, a ceiling above home, checked against the vehicle's position (PX4 with
GF_PREDICT: against where it would stop, its braking distance ahead)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .mission import Item


@dataclass(frozen=True)
class Zone:
    inclusion: bool
    polygon: tuple[tuple[float, float], ...] = ()
    """ENU x, y vertices; empty for a circle."""
    centre: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.0

    def contains(self, x: float, y: float) -> bool:
        if not self.polygon:
            return math.hypot(x - self.centre[0], y - self.centre[1]) <= self.radius_m
        inside = False
        n = len(self.polygon)
        for k in range(n):
            (x1, y1), (x2, y2) = self.polygon[k], self.polygon[(k + 1) % n]
            if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
                inside = not inside
        return inside


_POLYGONS = {mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,
             mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False}
_CIRCLES = {mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True,
            mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False}


def zones(items: list[Item], to_enu: Callable[[float, float], tuple[float, float]]
          ) -> list[Zone]:
    """The fence list's zones; `to_enu(lat, lon)` gives map x, y. Polygons are runs of
    vertices whose param1 is their count."""
    found: list[Zone] = []
    k = 0
    while k < len(items):
        item = items[k]
        if item.command in _POLYGONS:
            count = max(int(item.param1), 1)
            run = items[k:k + count]
            found.append(Zone(_POLYGONS[item.command], tuple(to_enu(v.x, v.y) for v in run)))
            k += count
            continue
        if item.command in _CIRCLES:
            found.append(Zone(_CIRCLES[item.command], centre=to_enu(item.x, item.y),
                              radius_m=item.param1))
        k += 1
    return found


def breach(zone_list: list[Zone], x: float, y: float) -> bool:
    """Outside every inclusion zone (if any), or inside an exclusion zone."""
    inclusions = [z for z in zone_list if z.inclusion]
    if inclusions and not any(z.contains(x, y) for z in inclusions):
        return True
    return any(z.contains(x, y) for z in zone_list if not z.inclusion)
