"""Where a mission's map lies on Earth, and its start and goal in the map frame.

A picture map is placed by `home` (its origin). A real map (`map.source`) places itself: its
survey is read onto a LocalGrid (gcs_planner.maps), nodata and the ground are made known, and
the map frame's z = 0 is the ground under the start (the vehicle's home, so MAVLink's
relative altitudes are map z), its x, y the grid's. The mission is then rewritten in map
terms (start, goal, home = the grid's origin at that datum) for every later stage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.heightmap import HeightMap
from ..errors import MissionError
from ..geo import global_to_map
from ..maps import SourceError, SourceOptions, Survey, read_source
from ..maps.grid import Bounds, LocalGrid, crs_label
from ..maps.terrain import estimate_ground, fill_ground, fill_nodata
from ..mission import Mission
from ..mission.model import GeoPoint, HomeSettings

__all__ = ["SOURCE_CLEARANCE_CAP_M", "Place", "measure_source_clearance", "place_picture_points",
           "real_height_map"]

SOURCE_CLEARANCE_CAP_M = 20.0
"""The clearance measured against the source is capped here (nothing nearer: this)."""


@dataclass(frozen=True, eq=False)
class Place:
    """A real map's survey on its grid, and what `check` says about it."""

    survey: Survey
    ground_m: np.ndarray
    """Bare ground AMSL per cell (no NaN), image row order."""
    datum_m: float
    """AMSL of map z = 0: the ground under the start."""
    home_lat_deg: float
    home_lon_deg: float
    notes: tuple[str, ...]
    source: Path | None = None
    """The survey file (map.source), read again to measure against it; None: not kept."""
    options: SourceOptions = field(default_factory=SourceOptions)
    """What the survey was read with (map.crs, map.bounds, the flat ground's altitude...)."""

    @property
    def grid(self) -> LocalGrid:
        return self.survey.grid

    def describe(self) -> list[str]:
        s = self.survey
        return [f"{s.kind} in {crs_label(s.source_crs)}, heights {s.vertical_datum}",
                *self.notes,
                f"home (the start's ground): {self.home_lat_deg:.7f}, {self.home_lon_deg:.7f}, "
                f"{self.datum_m:.2f} m AMSL"]


def source_options(mission: Mission) -> SourceOptions:
    from pyproj import CRS

    m = mission.map
    bounds = None if m.bounds is None else Bounds(*m.bounds.box, wgs84=m.bounds.in_degrees)
    return SourceOptions(
        crs=None if m.crs is None else CRS.from_user_input(m.crs), bounds=bounds,
        resolution_m=m.resolution_m, nodata=m.nodata, level_height_m=m.level_height_m,
        default_building_height_m=m.default_building_height_m,
        ground_alt_m=mission.home.alt_m if mission.home != HomeSettings() else 0.0)


def read_place(mission: Mission) -> tuple[Survey, np.ndarray, np.ndarray, list[str]]:
    """(survey, surface without nodata, ground, notes) of a real map; MissionError naming the
    key on bad input."""
    m = mission.map
    assert m.source is not None
    options = source_options(mission)
    key = "map.source"
    try:
        survey = read_source(m.source, options)
        notes = list(survey.notes)
        ground = survey.ground_m
        surface = survey.surface_m
        flat_ground = survey.kind == "OpenStreetMap"  # its tops stand on options.ground_alt_m
        if m.ground is not None:
            from ..maps.raster import read_ground_raster

            key = "map.ground"
            ground = read_ground_raster(m.ground, survey.grid, options)
            notes.append(f"ground from {m.ground.name}")
            if flat_ground:  # the buildings stand on the terrain instead
                surface = ground + (surface - np.float32(options.ground_alt_m))
        elif flat_ground:
            ground = np.full_like(surface, np.float32(options.ground_alt_m))
        key = "map.source"
        matter_top = float(np.nanmax(surface)) + m.ceiling_m if np.isfinite(surface).any() \
            else 0.0
        surface, holes = fill_nodata(surface, m.nodata, matter_top)
    except SourceError as exc:
        raise MissionError(f"{mission.source}: {key}: {exc}") from None
    except ValueError as exc:  # fill_nodata: nothing at all
        raise MissionError(f"{mission.source}: {key}: {m.source.name}: {exc}") from None
    if holes:
        how = "filled from the surface around them" if m.nodata == "fill" else \
            "made matter (map.nodata: matter)"
        notes.append(f"{holes} of {surface.size} cells had no data: {how}")
    if ground is None:
        ground = estimate_ground(surface, survey.grid.resolution_m)
        notes.append("ground estimated from the surface (an opening 80 m wide: anything "
                     "narrower stands on it)")
    else:
        ground, gaps = fill_ground(ground)
        if gaps:
            notes.append(f"{gaps} cells had no ground point: ground from the nearest one")
        ground = np.minimum(ground, surface)
    return survey, surface, ground.astype(np.float32, copy=False), notes


def real_height_map(mission: Mission) -> tuple[HeightMap, Mission, Place]:
    """The height map of a real map, the mission in its map frame, and the Place."""
    if (mission.home.lat_deg, mission.home.lon_deg) != (HomeSettings().lat_deg,
                                                       HomeSettings().lon_deg):
        raise MissionError(f"{mission.source}: home: a real map places itself (home is the "
                           "start's ground); only home.alt_m may be given")
    survey, surface, ground, notes = read_place(mission)
    grid = survey.grid
    start_xy = _map_xy(mission, grid, mission.start, "start")
    if start_xy is None:
        raise MissionError(f"{mission.source}: start: 'vehicle' is not possible on a real map "
                           "yet: give start as {lat_deg, lon_deg, height_m} or [x, y, z]")
    datum = float(_ground_at(grid, ground, start_xy))
    # Each made once, north-up (HeightMap's own layout: no copy there), of an image-order view.
    heights = np.subtract(surface[::-1], np.float32(datum))[::-1]
    ceiling = np.subtract(ground[::-1], np.float32(datum))
    ceiling += np.float32(mission.map.ceiling_m)
    ceiling = ceiling[::-1]
    height_map = HeightMap(heights, grid.resolution_m, float(ceiling.max()), ceiling=ceiling,
                           floor_m=float(ground.min()) - datum)
    lat, lon = grid.to_wgs84(np.array(start_xy[0]), np.array(start_xy[1]))
    place = Place(survey, ground, datum, float(lat), float(lon), tuple(notes),
                  source=mission.map.source, options=source_options(mission))
    start = _map_point(mission.start, start_xy, grid, ground, datum)
    goal_xy = _map_xy(mission, grid, mission.goal, "goal")
    assert goal_xy is not None
    goal = _map_point(mission.goal, goal_xy, grid, ground, datum)
    home = HomeSettings(lat_deg=grid.origin_lat_deg, lon_deg=grid.origin_lon_deg, alt_m=datum)
    placed = mission.model_copy(update={"start": start, "goal": goal, "home": home})
    placed._source = mission._source
    return height_map, placed, place


def measure_source_clearance(place: Place, path: np.ndarray, mission_source: str = "mission",
                             cap_m: float = SOURCE_CLEARANCE_CAP_M) -> float | None:
    """Least distance from a map-frame path (N, 3), resampled densely, to the source's own
    matter (maps.clearance), capped at cap_m; None where the source cannot be measured so (a
    raster in degrees). MissionError naming map.source when the file cannot be read again."""
    from ..maps.clearance import dense_points, source_clearance_m

    if place.source is None:
        return None
    try:
        return source_clearance_m(place.survey, place.source, place.options, dense_points(path),
                                  place.datum_m, cap_m)
    except SourceError as exc:
        raise MissionError(f"{mission_source}: map.source: {exc}") from None


def place_picture_points(mission: Mission) -> Mission:
    """A picture map's lat/lon start and goal in map metres (its home is its origin; the
    ground is at z = 0)."""
    update: dict[str, tuple[float, float, float]] = {}
    for name in ("start", "goal"):
        point = getattr(mission, name)
        if isinstance(point, GeoPoint):
            p = global_to_map(point.lat_deg, point.lon_deg, point.height_m, mission.home)
            update[name] = (float(p[0]), float(p[1]), float(p[2]))
    if not update:
        return mission
    placed = mission.model_copy(update=update)
    placed._source = mission._source
    return placed


def _map_xy(mission: Mission, grid: LocalGrid, point: object,
            name: str) -> tuple[float, float] | None:
    if point == "vehicle":
        return None
    if isinstance(point, GeoPoint):
        x, y = grid.from_wgs84(np.array(point.lat_deg), np.array(point.lon_deg))
        xy = (float(x), float(y))
    else:
        xy = (float(point[0]), float(point[1]))  # type: ignore[index]
    x_max, y_max = (grid.cols - 1) * grid.resolution_m, (grid.rows - 1) * grid.resolution_m
    if not (0.0 <= xy[0] <= x_max and 0.0 <= xy[1] <= y_max):
        where = f"{point.lat_deg:.7f}, {point.lon_deg:.7f}" if isinstance(point, GeoPoint) \
            else f"{xy[0]:g}, {xy[1]:g}"
        raise MissionError(f"{mission.source}: {name} ({where}) is outside the map's data "
                           f"(x 0..{x_max:.1f} m, y 0..{y_max:.1f} m of its grid)")
    return xy


def _ground_at(grid: LocalGrid, ground: np.ndarray, xy: tuple[float, float]) -> float:
    res = grid.resolution_m
    col = min(max(int(np.floor(xy[0] / res + 0.5)), 0), grid.cols - 1)
    north = min(max(int(np.floor(xy[1] / res + 0.5)), 0), grid.rows - 1)
    return float(ground[grid.rows - 1 - north, col])


def _map_point(point: object, xy: tuple[float, float], grid: LocalGrid, ground: np.ndarray,
               datum: float) -> tuple[float, float, float]:
    if isinstance(point, GeoPoint):
        return (xy[0], xy[1], _ground_at(grid, ground, xy) - datum + point.height_m)
    return (xy[0], xy[1], float(point[2]))  # type: ignore[index]
