"""A mission's world: its height map and the inflated map every stage checks against.

Where the mission file meets the pure core: the map image is read here, and the core's
settings records are built here from the mission model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import shapely

from ..core.controller import FollowerLimits, FollowerSettings
from ..core.heightmap import HeightMap, InflatedMap, heights_from_image, inflation_footprint
from ..core.timing import MIN_GROUND_SPEED_M_S
from ..core.wind import CALM, Wind, wind_from_bearing
from ..errors import LinkError, MissionError
from ..link.urls import parse_url
from ..mission import Mission
from ..mission.zones import ZoneSettings
from .place import Place, place_picture_points, real_height_map
from .zones import CIRCLE_SIDES, Zone, zoned_height_map

MAX_MAP_CELLS = 100_000_000
"""Largest map image, in pixels (10000 x 10000): the read image and each float32 map layer
stay under 0.5 GB (8000 x 8000 plans in under 1.5 GB: bench/memory_bench.py)."""
INFLATION_WORK_LIMIT = 3e11
"""Map cells x inflation footprint cells: the dilation's work, about 10 s at ~30 G cell
operations a second; also bounds the footprint's own arrays."""
MAX_PATH_POINTS = 50_000
"""Points the smoothed path, or RRT*'s seed chain, may be resampled into (at least the
straight start-goal distance over the step)."""


def image_size(path: Path) -> tuple[int, int] | None:
    """(cols, rows) from the image file's header without decoding it; None when the header
    is not one Pillow knows (the image is then read as it is)."""
    from PIL import Image

    Image.MAX_IMAGE_PIXELS = None  # our own limit, MAX_MAP_CELLS, is checked on the size
    try:
        with Image.open(path) as image:
            return image.size
    except (OSError, ValueError, Image.DecompressionBombError):
        return None


def check_resources(mission: Mission, cols: int, rows: int,
                    resolution_m: float | None = None) -> None:
    """Before any big allocation: refuse, in one line naming the field and the limit
    (MissionError: exit 2), a mission whose arrays or work would not fit the fixed limits
    above (fixed, not a fraction of free memory, so a mission that passes on one machine
    passes on another)."""
    source, m = mission.source, mission.map
    resolution_m = resolution_m or m.resolution_m or 1.0
    if rows * cols > MAX_MAP_CELLS:
        raise MissionError(f"{source}: map.image: {cols} x {rows} px is over the limit of "
                           f"{MAX_MAP_CELLS / 1e6:g} M px (10000 x 10000)")
    clearance = mission.vehicle.clearance_m + mission.smoothing.margin_m
    reach = math.ceil(clearance / resolution_m) + 1
    kernel_cells = float(2 * reach + 1) ** 2
    if rows * cols * kernel_cells > INFLATION_WORK_LIMIT:
        raise MissionError(
            f"{source}: vehicle.clearance_m: {mission.vehicle.clearance_m:g} m (+ "
            f"smoothing.margin_m) is {reach - 1:.3g} cells of map.resolution_m "
            f"{resolution_m:g} m: inflating the {cols} x {rows} map by it takes about "
            f"{rows * cols * kernel_cells:.2g} cell operations, over the limit of "
            f"{INFLATION_WORK_LIMIT:.0e}; lower the clearance or coarsen the resolution")
    if mission.start == "vehicle" or not isinstance(mission.start, tuple) \
            or not isinstance(mission.goal, tuple):
        distance = 0.0
    else:
        distance = math.dist(mission.start, mission.goal)
    for field, step in (("smoothing.resample_step_m", mission.smoothing.resample_step_m),
                        ("planner.step_m", mission.planner.step_m)):
        if step is not None and distance / step > MAX_PATH_POINTS:
            raise MissionError(
                f"{source}: {field}: {step:g} m splits the path into at least "
                f"{distance / step:.2g} points (the {distance:g} m from start to goal over the "
                f"step), over the limit of {MAX_PATH_POINTS}; raise it")
    step = mission.smoothing.resample_step_m
    if 2.0 * m.ceiling_m / step > MAX_PATH_POINTS:  # a route over the top climbs and descends
        raise MissionError(
            f"{source}: map.ceiling_m: {m.ceiling_m:g} m: a path over the top, up and down, "
            f"is {2.0 * m.ceiling_m / step:.2g} points of smoothing.resample_step_m {step:g} m, "
            f"over the limit of {MAX_PATH_POINTS}; lower it")


@dataclass(frozen=True)
class World:
    mission: Mission
    """In map terms: start and goal map-frame metres, home the map origin's anchor."""
    height_map: HeightMap
    free: InflatedMap
    place: Place | None = None
    """A real map's survey and placing; None for a picture map."""
    zones: tuple[Zone, ...] = ()
    """The keep-out zones burnt into height_map (plan.zones)."""
    unzoned: HeightMap | None = None
    """The map before the zones (None: no zones, height_map itself)."""

    @property
    def bare_height_map(self) -> HeightMap:
        return self.height_map if self.unzoned is None else self.unzoned


def read_image(path: str | Path, invert: bool = True) -> np.ndarray:
    """Read an image as BGR uint8; raise FileNotFoundError / ValueError with a one-line cause.
    Transparency means no matter: a pixel is laid over the ground's colour (white with
    `invert`, the thesis's convention, black without) as far as it is transparent."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image not found: {path}")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"not a readable image: {path}")
    if image.dtype == np.uint16:  # 16-bit PNG / TIFF: the same grey levels in 8 bits
        image = cv2.convertScaleAbs(image, alpha=255.0 / 65535.0)
    elif image.dtype != np.uint8:
        raise ValueError(f"{path}: {image.dtype} pixels; expected an 8- or 16-bit image")
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] == 4:
        alpha = image[:, :, 3:4].astype(np.float32) / 255.0
        ground = 255.0 if invert else 0.0
        image = (image[:, :, :3] * alpha + ground * (1.0 - alpha)).round().astype(np.uint8)
    if min(image.shape[:2]) < 2:
        raise ValueError(f"{path}: a map needs at least 2 x 2 pixels, got "
                         f"{image.shape[1]} x {image.shape[0]}")
    return image


def load_height_map(
    path: str | Path,
    resolution_m: float,
    max_height_m: float,
    ceiling_m: float,
    invert: bool = True,
) -> HeightMap:
    """The height map of a top-view image file (see core.heightmap.heights_from_image)."""
    heights = heights_from_image(read_image(path, invert), max_height_m, invert)
    return HeightMap(heights, float(resolution_m), float(ceiling_m))


def mission_height_map(mission: Mission) -> HeightMap:
    """The mission's height map, its size and the work it implies checked first (MissionError
    naming map.image or the field over a limit)."""
    if mission.map.source is not None:
        return load_world(mission).height_map
    m = mission.map
    assert m.image is not None and m.resolution_m is not None
    size = image_size(m.image) if m.image.is_file() else None
    if size is not None:
        check_resources(mission, *size)
    try:
        height_map = load_height_map(m.image, m.resolution_m, m.max_height_m, m.ceiling_m, m.invert)
    except (FileNotFoundError, ValueError) as exc:
        raise MissionError(f"{mission.source}: map.image: {exc}") from None
    if size is None:
        check_resources(mission, height_map.cols, height_map.rows)
    return height_map


def load_world(mission: Mission) -> World:
    """The mission's world; for a real map, the mission comes back in map terms."""
    place = None
    if mission.map.source is not None:
        height_map, mission, place = real_height_map(mission)
        check_resources(mission, height_map.cols, height_map.rows, height_map.resolution_m)
    else:
        mission = place_picture_points(mission)
        height_map = mission_height_map(mission)
    world = World(mission, height_map, height_map.inflated(mission.vehicle.clearance_m), place)
    if mission.zones:

        world = with_zones(world, [place_zone(world, zone) for zone in mission.zones])
    return world


def map_xy(world: World, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """A point on Earth in the map frame: through a real map's grid, or a picture map's home."""
    from ..geo import global_to_map

    if world.place is not None:
        x, y = world.place.grid.from_wgs84(np.array(lat_deg), np.array(lon_deg))
        return float(x), float(y)
    p = global_to_map(lat_deg, lon_deg, 0.0, world.mission.home)
    return float(p[0]), float(p[1])


def wgs84_of(world: World, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame points (N, 2+) on Earth: (lat_deg, lon_deg) arrays, as map_xy's inverse."""
    from ..geo import map_to_global

    p = np.atleast_2d(np.asarray(xy, dtype=np.float64))
    if world.place is not None:
        lat, lon = world.place.grid.to_wgs84(p[:, 0], p[:, 1])
        return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    flat = np.column_stack([p[:, 0], p[:, 1], np.zeros(len(p))])
    lat, lon, _ = map_to_global(flat, world.mission.home)
    return lat, lon


def point_on_map(world: World, lat_deg: float, lon_deg: float,
                 height_m: float) -> tuple[float, float, float]:
    """A point on Earth, height_m above the ground there, in the map frame; MissionError when
    it is off the map."""
    x, y = map_xy(world, lat_deg, lon_deg)
    hm = world.height_map
    if not (0.0 <= x <= hm.x_max and 0.0 <= y <= hm.y_max):
        raise MissionError(f"{world.mission.source}: ({lat_deg:.7f}, {lon_deg:.7f}) is outside "
                           f"the map (x {x:.1f}, y {y:.1f} m of 0..{hm.x_max:g}, 0..{hm.y_max:g})")
    ground = 0.0
    if world.place is not None:
        row, col = hm.cell_of(np.array([x, y]))
        ground = float(world.place.ground_m[row, col]) - world.place.datum_m
    return (x, y, ground + height_m)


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
    top = float(free.top_at(p[None, :2])[0])
    if p[2] > top:  # under a per-cell ceiling
        raise MissionError(
            f"{where} is above the ceiling there less the {free.clearance_m:g} m clearance "
            f"({top:.1f} m)"
        )
    if not free.points_free(p[None])[0]:
        ground = float(world.height_map.height_at(p[None, :2])[0])
        raise MissionError(
            f"{where} is inside an obstacle or within the {free.clearance_m:g} m clearance "
            f"(matter there is {ground:.1f} m high)"
        )
    return p


def require_apart(world: World, start: np.ndarray | tuple[float, ...],
                  goal: np.ndarray | tuple[float, ...]) -> None:
    """Refuse (MissionError) a start within controller.goal_tolerance_m of the goal: the
    vehicle would be there already, so there is nothing to plan or fly (refused, not
    hovered: a user who wrote the same point twice means something else)."""
    tolerance = world.mission.controller.goal_tolerance_m
    gap = math.dist(start, goal)
    if gap <= tolerance:
        start_text, goal_text = (", ".join(f"{float(v):g}" for v in p) for p in (start, goal))
        raise MissionError(
            f"{world.mission.source}: start ({start_text}) and goal ({goal_text}) are "
            f"{gap:.2f} m apart, within controller.goal_tolerance_m ({tolerance:g} m): "
            "nothing to fly")


def check_mission(world: World) -> None:
    """Start (unless taken from the vehicle) and goal must be free with clearance and more
    than the goal tolerance apart; a link URL must parse (before any planning, not at
    connect time)."""
    mission = world.mission
    _check_zones_leave(world)
    if (start := mission.start_m) is not None:
        require_free(world, "start", start)
        require_apart(world, start, mission.goal_m)
    require_free(world, "goal", mission.goal_m)
    wind = plan_wind(world)
    for label, point in (("start", mission.start_m), ("goal", mission.goal_m)):
        if point is not None:
            require_holdable(world, wind, np.asarray(point), label)
    if mission.link.url is not None:
        try:
            parse_url(mission.link.url)
        except LinkError as exc:
            raise MissionError(f"{mission.source}: link.url: {exc}") from None


def _check_zones_leave(world: World) -> None:
    """A mission zone over the start or the goal: said as such (not as matter there)."""

    mission = world.mission
    for label, point in (("start", mission.start_m), ("goal", mission.goal_m)):
        if point is None:
            continue
        for zone in world.zones:
            if zone_holds(world, zone, np.asarray(point)):
                raise MissionError(
                    f"{mission.source}: {label} ({', '.join(f'{v:g}' for v in point)}) is "
                    f"inside zone {zone.id} or within the {world.free.clearance_m:g} m "
                    "clearance of it")


GROUND_ROUGHNESS_M = 0.3
"""How much higher than the cell it stands on the matter around a vertical climb or descent
may be and still count as the ground it leaves: a surveyed street has kerbs, drains and lidar
noise of some centimetres; a car, a bollard or a wall does not pass."""


def column_clear(world: World, xy: np.ndarray) -> bool:
    """Can the vehicle climb from (or descend to) the matter at xy vertically without coming
    within the clearance of anything else? True when the inflated height there is only the
    matter's own height (within GROUND_ROUGHNESS_M) plus the clearance."""
    xy = np.asarray(xy, dtype=np.float64)[None, :2]
    floor = float(world.free.height_at(xy)[0])
    ground = float(world.height_map.height_at(xy)[0])
    return floor <= ground + GROUND_ROUGHNESS_M + world.free.clearance_m + 1e-6


LIFT_MAX_M = 1.0
"""How far below the inflated map's free space a held vehicle may be and still be lifted
clear: an autopilot holds within some decimetres of a point set at the clearance."""


def lifted_clear(world: World, point: np.ndarray) -> np.ndarray | None:
    """The point, if it is free with the clearance; else the point straight above it where it
    is (a 2.5D map has nothing overhead, so the climb only moves away from matter), when that
    is at most LIFT_MAX_M up and under the flyable ceiling; else None."""
    p = np.asarray(point, dtype=np.float64)
    free = world.free
    if bool(free.points_free(p[None])[0]):
        return p
    floor = float(free.height_at(p[None, :2])[0]) + 0.05
    if floor - p[2] > LIFT_MAX_M:
        return None
    lifted = np.array([p[0], p[1], max(p[2], floor)])
    return lifted if bool(free.points_free(lifted[None])[0]) else None


def follower_settings(mission: Mission) -> FollowerSettings:
    """The path follower's settings: the mission's controller tuning and vehicle limits."""
    c, v = mission.controller, mission.vehicle
    limits = FollowerLimits(
        max_horizontal_m_s=v.max_speed_m_s,
        max_climb_m_s=v.max_climb_m_s,
        max_descent_m_s=v.max_descent_m_s,
        max_accel_m_s2=v.max_accel_m_s2,
        max_yaw_rate_rad_s=math.radians(v.max_yaw_rate_deg_s),
    )
    return FollowerSettings(
        k_rho=c.k_rho,
        gains=c.gains,
        goal_tolerance_m=c.goal_tolerance_m,
        lead_s=c.lead_s,
        yaw_mode=c.yaw_mode,
        search_window_m=c.search_window_m,
        max_reference_lead_m=c.max_reference_lead_m,
        limits=limits,
    )


HOME_FLOOR_RADIUS_M = 2.0
"""How far from where the vehicle says it stands its home's floor is looked for (its position's
error)."""


def home_floor_m(height_map: HeightMap, xy: np.ndarray) -> float:
    """The map height a vehicle at `xy` stands on (home, where it arms): the lowest matter within
    HOME_FLOOR_RADIUS_M, so that near a roof's edge it is the ground below, and a wrong roof can
    only raise the flight, never lower it; not below the map's floor (its lowest ground)."""
    hm = height_map
    footprint = inflation_footprint(HOME_FLOOR_RADIUS_M, hm.resolution_m)
    reach = footprint.shape[0] // 2
    row, col = hm.cell_of(np.asarray(xy)[:2])
    rows, cols = np.nonzero(footprint)
    rows, cols = rows + int(row) - reach, cols + int(col) - reach
    inside = (rows >= 0) & (rows < hm.rows) & (cols >= 0) & (cols < hm.cols)
    # Every cell within reach; outside the map is open ground, at the map's floor at the lowest.
    floor = float(hm.heights[rows[inside], cols[inside]].min()) if inside.all() else hm.floor_m
    return max(floor, hm.floor_m)


# --- zones in the world (plan.zones has the zone itself and its burning into a map) ---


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


def plan_wind(world: World) -> Wind:
    """The mission's wind, its height profile from the ground under the start (the take-off:
    the autopilot's home); calm without one (`autopilot`: until its estimate is planned in)."""
    settings = world.mission.wind
    if settings is None or settings == "autopilot" or settings.speed_m_s == 0.0:
        return CALM
    start = world.mission.start_m
    ground_z = 0.0 if start is None else float(
        world.bare_height_map.height_at(np.asarray(start, dtype=np.float64)[None, :2])[0])
    east, north = wind_from_bearing(settings.speed_m_s, settings.from_deg)
    return Wind(east, north, settings.profile, settings.reference_height_m, ground_z)


def require_holdable(world: World, wind: Wind, points: np.ndarray, label: str) -> None:
    """MissionError (one line) where the wind at any of these points leaves the vehicle less
    than MIN_GROUND_SPEED_M_S of ground speed flying into it."""
    if wind.calm:
        return
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    speeds = np.hypot(*wind.at(p[:, 2]).T)
    worst = int(np.argmax(speeds))
    airspeed = world.mission.vehicle.max_airspeed_m_s
    if speeds[worst] + MIN_GROUND_SPEED_M_S > airspeed:
        height = p[worst, 2] - wind.ground_z_m
        raise MissionError(
            f"{world.mission.source}: wind {speeds[worst]:.1f} m/s from {wind.from_deg:.0f} "
            f"degrees at the {label} ({height:.0f} m above the take-off): more than the "
            f"vehicle holds (vehicle.max_airspeed_m_s {airspeed:g}, keeping "
            f"{MIN_GROUND_SPEED_M_S:g} m/s of ground speed into it): not flying")
