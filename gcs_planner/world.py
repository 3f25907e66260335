"""A mission's world: its height map and the inflated map every stage checks against."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .core.heightmap import HeightMap, InflatedMap, load_height_map
from .errors import MissionError
from .mission import Mission


@dataclass(frozen=True)
class World:
    mission: Mission
    height_map: HeightMap
    free: InflatedMap


def load_world(mission: Mission) -> World:
    m = mission.map
    try:
        height_map = load_height_map(m.image, m.resolution_m, m.max_height_m, m.ceiling_m, m.invert)
    except (FileNotFoundError, ValueError) as exc:
        raise MissionError(f"{mission.source}: map.image: {exc}") from None
    return World(mission, height_map, height_map.inflate(mission.vehicle.clearance_m))


def require_free(world: World, label: str, point: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """Return the point as an array, or raise MissionError saying why it cannot be flown to."""
    p = np.asarray(point, dtype=np.float64)
    free = world.free
    where = f"{world.mission.source}: {label} ({', '.join(f'{v:g}' for v in p)})"
    if not (np.all(p[:2] >= free.lo[:2]) and np.all(p[:2] <= free.hi[:2])):
        raise MissionError(
            f"{where} is outside the map (x 0..{free.hi[0]:g} m, y 0..{free.hi[1]:g} m)"
        )
    if not free.lo[2] <= p[2] <= free.hi[2]:
        raise MissionError(
            f"{where} is outside the flyable altitudes {free.lo[2]:g}..{free.hi[2]:g} m "
            f"(ground and ceiling less the {free.clearance_m:g} m clearance)"
        )
    if not free.points_free(p[None])[0]:
        ground = float(world.height_map.height_at(p[None, :2])[0])
        raise MissionError(
            f"{where} is inside an obstacle or within the {free.clearance_m:g} m clearance "
            f"(matter there is {ground:.1f} m high)"
        )
    return p


def check_mission(world: World) -> None:
    """Start (unless taken from the vehicle) and goal must be free with clearance."""
    if world.mission.start != "vehicle":
        require_free(world, "start", world.mission.start)
    require_free(world, "goal", world.mission.goal)


def column_clear(world: World, xy: np.ndarray) -> bool:
    """Can the vehicle climb from (or descend to) the matter at xy vertically without coming
    within the clearance of anything else? True when the inflated height there is only the
    matter's own height plus the clearance (nothing taller within reach)."""
    xy = np.asarray(xy, dtype=np.float64)[None, :2]
    floor = float(world.free.height_at(xy)[0])
    ground = float(world.height_map.height_at(xy)[0])
    return floor <= ground + world.free.clearance_m + 1e-6
