"""OpenStreetMap buildings (.osm, .osm.pbf, .osm.gz, .osm.bz2, .o5m) onto the planning grid.

pyosmium streams the file and assembles areas in C++ (closed ways, and multipolygon relations
with their courtyards as inner rings); only `building=*` (not `no`) and `building:part=*`
areas reach Python, as WKB. Heights follow Simple 3D Buildings: `height`, else
(`building:levels` + `roof:levels`) x level height; parts over passages (`min_height`,
`building:min_level`) are solid down to the ground (a height map has one top per cell).

Where a building has parts, the parts describe it (S3DB: the outline then gives only the
footprint): a part lying mostly (over half its area) inside an outline is that outline's;
the parts' cells take the parts' heights, and the outline's own height (tagged or guessed)
goes only to what of the outline no part covers (less slivers under 2 x SLIVER_M wide). A
part with no height of its own takes its outline's tagged height, else the default.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import osmium
import shapely
import shapely.errors
from osmium.filter import KeyFilter
from pyproj import CRS, Transformer
from shapely.geometry.base import BaseGeometry

from .burn import burn_max, many_objects, polygon_shapes
from .grid import (
    WGS84,
    Bounds,
    LocalGrid,
    SourceError,
    SourceOptions,
    Survey,
    grid_covering,
    source_window,
)

__all__ = ["OSM_RESOLUTION_M", "parse_height_m", "read_osm"]

OSM_RESOLUTION_M = 1.0
"""Default cell: outlines are traced from aerial imagery to about a metre, so finer cells add
memory, not accuracy; all_touched grows each footprint by at most one cell (conservative);
a 10 x 10 km city is 100 M cells, the grid's limit."""
MAX_HEIGHT_M = 1000.0
"""Over this a height is nonsense (the tallest building stands 828 m)."""
SLIVER_M = 0.5
"""Half the width under which an outline's strip left uncovered by its parts is a tracing
mismatch, not a piece of building."""
_BATCH = 20_000
"""Areas turned into shapely geometries (and cropped) at a time: a big extract's WKB is never
all held at once."""
_HEIGHT_KEYS = ("height", "min_height", "building:levels", "roof:levels", "roof:height",
                "building:min_level")
_FEET_INCHES = re.compile(
    r"""^(\d+(?:\.\d+)?)\s*(?:'|ft|feet|foot)\s*(?:(\d+(?:\.\d+)?)\s*(?:"|''|in))?$""")
_NUMBER_UNIT = re.compile(r"^([+-]?\d+(?:\.\d+)?|[+-]?\.\d+)\s*([a-z\"']*)$")
_UNIT_M = {"": 1.0, "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
           "ft": 0.3048, "feet": 0.3048, "foot": 0.3048, "'": 0.3048, "in": 0.0254,
           '"': 0.0254, "cm": 0.01, "km": 1000.0, "mi": 1609.344, "yd": 0.9144}


@dataclass
class _Feature:
    """One assembled area: an outline (building=*) or a part (building:part=*)."""

    geometry: BaseGeometry  # (Multi)Polygon, lon/lat, then grid metres
    is_part: bool
    height_m: float | None  # from the tags; None: none given or none readable
    above_ground: bool  # min_height / building:min_level > 0: a passage under it
    unreadable: int  # tag values that were there but nonsense


@dataclass
class _Tally:
    building_ways: int = 0
    building_relations: int = 0
    part_ways: int = 0
    part_relations: int = 0
    point_buildings: int = 0
    areas: int = 0
    broken_areas: int = 0


def parse_height_m(text: str | None) -> float | None:
    """An OSM length in metres: "12", "12 m", "12.5m", "12,5", "40 ft", "40'", "12'6\"";
    several values ("10;12"): the largest. None when absent or nonsense (<= 0, > 1 km)."""
    if text is None:
        return None
    values = [_one_length_m(v) for v in text.split(";")]
    if not values or any(v is None for v in values):
        return None
    best = max(v for v in values if v is not None)
    return best if 0.0 < best <= MAX_HEIGHT_M else None


def _one_length_m(text: str) -> float | None:
    text = text.strip().lower().replace(",", ".")
    if match := _FEET_INCHES.match(text):
        feet, inches = match.group(1), match.group(2) or "0"
        return float(feet) * 0.3048 + float(inches) * 0.0254
    match = _NUMBER_UNIT.match(text)
    if match is None or match.group(2) not in _UNIT_M:
        return None
    value = float(match.group(1)) * _UNIT_M[match.group(2)]
    return value if math.isfinite(value) else None


def _levels(text: str | None) -> float | None:
    """A level count ("5", "2.5", "5;6": the largest); None when absent or nonsense."""
    if text is None:
        return None
    try:
        values = [float(v.strip().replace(",", ".")) for v in text.split(";")]
    except ValueError:
        return None
    best = max(values)
    return best if math.isfinite(best) and 0.0 <= best <= 300.0 else None


def _heights(tags: dict[str, str | None], level_m: float) -> tuple[float | None, bool, int]:
    """(height above ground or None, starts above the ground, unreadable values)."""
    unreadable = 0
    height = parse_height_m(tags["height"])
    unreadable += tags["height"] is not None and height is None
    if height is None:
        levels = _levels(tags["building:levels"])
        unreadable += tags["building:levels"] is not None and levels is None
        if levels is not None:
            roof_m = parse_height_m(tags["roof:height"])
            if roof_m is None:
                roof_m = (_levels(tags["roof:levels"]) or 0.0) * level_m
            height = levels * level_m + roof_m if levels * level_m + roof_m > 0 else None
    min_m = parse_height_m(tags["min_height"])
    if min_m is None:
        min_m = (_levels(tags["building:min_level"]) or 0.0) * level_m
    return height, min_m > 0.0, unreadable


def read_osm(path: Path, options: SourceOptions) -> Survey:
    """The buildings of an OpenStreetMap extract as a Survey on flat ground
    (options.ground_alt_m); SourceError when the file is not OSM or has no building in the
    window."""
    with many_objects():
        return _read(path, options)


def _read(path: Path, options: SourceOptions) -> Survey:
    file = osmium.io.File(str(path), _sniff_format(path))
    try:
        header_box = osmium.FileProcessor(file).header.box()
        declared = (header_box.bottom_left.lon, header_box.bottom_left.lat,
                    header_box.top_right.lon, header_box.top_right.lat) \
            if header_box.valid() and header_box.size() > 0 else None
        crop = _wgs84_bounds(options.bounds, options.crs)
        crop_box: tuple[float, float, float, float] | None
        if declared is not None:
            crop_box = source_window(WGS84, declared, crop)
        else:
            crop_box = (crop.x_min, crop.y_min, crop.x_max, crop.y_max) if crop else None
        features, tally, extent = _read_features(file, crop_box, options.level_height_m)
    except SourceError:
        raise
    except (RuntimeError, ValueError, OSError, KeyError) as exc:
        raise SourceError(f"not a readable OpenStreetMap file ({_first_line(exc)})") from None
    if extent is None:
        raise SourceError("the file holds no building outline (building=* or building:part=*)")
    window = source_window(WGS84, declared or extent, crop)
    features = _inside(features, window)
    if not features:
        raise SourceError(
            f"no building in lon {window[0]:.6f}..{window[2]:.6f}, lat {window[1]:.6f}.."
            f"{window[3]:.6f} ({tally.areas} in the file)")
    grid = grid_covering(WGS84, window, options.resolution_m or OSM_RESOLUTION_M,
                         options.max_cells)
    try:
        _to_grid(features, grid)
        return _survey(grid, features, tally, options)
    except shapely.errors.GEOSException as exc:  # make_valid should leave none: say so
        raise SourceError(f"a building outline defeats GEOS ({_first_line(exc)})") from None


def _sniff_format(path: Path) -> str:
    """osmium's format name from the file's first bytes (its name may say anything)."""
    try:
        with path.open("rb") as f:
            head = f.read(4096)
    except OSError as exc:
        raise SourceError(f"cannot read the file ({exc.strerror})") from None
    text = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if b"OSMHeader" in head[:32]:
        return "pbf"
    if head.startswith(b"\x1f\x8b"):
        return "osm.gz"
    if head.startswith(b"BZh"):
        return "osm.bz2"
    if head.startswith(b"\xff\xe0\x04o5m2"):
        return "o5m"
    if text.startswith(b"<") and b"<osm" in text:
        return "osm"
    raise SourceError("not an OpenStreetMap file (neither PBF nor OSM XML)")


def _wgs84_bounds(bounds: Bounds | None, crs: CRS | None) -> Bounds | None:
    """map.bounds in WGS84: bounds given in another CRS are in map.crs when it is set (OSM
    itself is always WGS84)."""
    if bounds is None or bounds.wgs84 or crs is None or crs.equals(WGS84, ignore_axis_order=True):
        return bounds
    box = Transformer.from_crs(crs, WGS84, always_xy=True).transform_bounds(
        bounds.x_min, bounds.y_min, bounds.x_max, bounds.y_max, densify_pts=21)
    return Bounds(*box, wgs84=True)


def _read_features(file: osmium.io.File, crop: tuple[float, float, float, float] | None,
                   level_m: float) -> tuple[list[_Feature], _Tally,
                                            tuple[float, float, float, float] | None]:
    """The building areas (cropped to `crop`, lon/lat), what was seen, and the extent of all
    building areas in the file."""
    tally = _Tally()
    wkb_factory = osmium.geom.WKBFactory()
    features: list[_Feature] = []
    pending: list[tuple[str, bool, dict[str, str | None]]] = []
    extent = [math.inf, math.inf, -math.inf, -math.inf]
    processor = (osmium.FileProcessor(file)
                 .with_areas(KeyFilter("building", "building:part"))
                 .with_filter(KeyFilter("building", "building:part")))
    for obj in processor:
        tag_list = obj.tags  # a new wrapper on each access: take it once
        building, part = tag_list.get("building"), tag_list.get("building:part")
        is_building, is_part = building not in (None, "no"), part not in (None, "no")
        if not (is_building or is_part):
            continue
        if isinstance(obj, osmium.osm.Area):
            tally.areas += 1
            try:
                wkb = wkb_factory.create_multipolygon(obj)
            except RuntimeError:  # an area osmium assembled but cannot write: self-touching
                tally.broken_areas += 1
                continue
            # Both tags: a part that is also tagged a building; its heights are its own.
            pending.append((wkb, is_part, {key: tag_list.get(key) for key in _HEIGHT_KEYS}))
            if len(pending) >= _BATCH:
                features += _flush(pending, crop, extent, level_m)
        elif isinstance(obj, osmium.osm.Way):
            tally.building_ways += is_building
            tally.part_ways += is_part and not is_building
        elif isinstance(obj, osmium.osm.Relation):
            if tag_list.get("type") == "multipolygon":
                tally.building_relations += is_building
                tally.part_relations += is_part and not is_building
        else:
            tally.point_buildings += is_building
    features += _flush(pending, crop, extent, level_m)
    found = extent if math.isfinite(extent[0]) else None
    return features, tally, (found[0], found[1], found[2], found[3]) if found else None


def _flush(pending: list[tuple[str, bool, dict[str, str | None]]],
           crop: tuple[float, float, float, float] | None, extent: list[float],
           level_m: float) -> list[_Feature]:
    """Turn a batch of WKB into shapely geometries; widen `extent`; keep those in `crop`,
    with their heights read."""
    if not pending:
        return []
    geoms = shapely.from_wkb([wkb for wkb, _, _ in pending])
    x0, y0, x1, y1 = shapely.total_bounds(geoms)
    extent[:] = [min(extent[0], x0), min(extent[1], y0), max(extent[2], x1), max(extent[3], y1)]
    keep = shapely.intersects(geoms, shapely.box(*crop)) if crop else np.ones(len(geoms), bool)
    kept = [_Feature(geom, is_part, *_heights(tags, level_m))
            for (_, is_part, tags), geom, inside in zip(pending, geoms, keep, strict=True)
            if inside]
    pending.clear()
    return kept


def _inside(features: list[_Feature], window: tuple[float, float, float, float]) -> list[_Feature]:
    if not features:
        return []
    geoms = np.array([f.geometry for f in features], dtype=object)
    keep = shapely.intersects(geoms, shapely.box(*window))
    return [f for f, inside in zip(features, keep, strict=True) if inside]


def _to_grid(features: list[_Feature], grid: LocalGrid) -> None:
    """Lon/lat -> grid metres, every feature at once."""
    transformer = grid.from_crs(WGS84)

    def project(coords: np.ndarray) -> np.ndarray:
        x, y = transformer.transform(coords[:, 0], coords[:, 1])
        return np.column_stack([x, y])

    geoms = shapely.transform(np.array([f.geometry for f in features], dtype=object), project)
    invalid = ~shapely.is_valid(geoms)  # few: osmium assembles valid rings
    geoms[invalid] = shapely.make_valid(geoms[invalid])
    for feature, geom in zip(features, geoms, strict=True):
        feature.geometry = geom


@dataclass
class _Counts:
    outlines: int = 0
    guessed: int = 0  # outlines whose default height is in the map
    covered_unknown: int = 0  # outlines without a height, wholly described by their parts
    parts: int = 0
    parts_guessed: int = 0
    passages: int = 0
    unreadable: int = 0


def _describe(features: list[_Feature], default_m: float) -> tuple[list[tuple[BaseGeometry, float]],
                                                                    _Counts]:
    """The shapes to rasterize with their heights above ground (see the module's rule)."""
    outlines = [f for f in features if not f.is_part]
    parts = [f for f in features if f.is_part]
    owner = _owners(outlines, parts)
    counts = _Counts(outlines=len(outlines), parts=len(parts),
                     passages=sum(p.above_ground for p in parts),
                     unreadable=sum(f.unreadable for f in features))
    shapes: list[tuple[BaseGeometry, float]] = []
    parts_of: dict[int, list[_Feature]] = {}
    for part, index in zip(parts, owner, strict=True):
        if index >= 0:
            parts_of.setdefault(index, []).append(part)
        height = part.height_m
        if height is None:
            counts.parts_guessed += 1
            outline_height = outlines[index].height_m if index >= 0 else None
            height = outline_height if outline_height is not None else default_m
        shapes.append((part.geometry, height))
    for index, outline in enumerate(outlines):
        height = outline.height_m if outline.height_m is not None else default_m
        rest = outline.geometry
        if index in parts_of:
            covered = shapely.union_all([p.geometry for p in parts_of[index]])
            rest = shapely.difference(outline.geometry, covered)
            rest = rest.buffer(-SLIVER_M, join_style="mitre").buffer(SLIVER_M,
                                                                      join_style="mitre")
        if rest.is_empty:
            counts.covered_unknown += outline.height_m is None
            continue
        counts.guessed += outline.height_m is None
        shapes.append((rest, height))
    return shapes, counts


def _owners(outlines: list[_Feature], parts: list[_Feature]) -> np.ndarray:
    """For each part, the index of the outline holding most of it (over half), else -1."""
    owner = np.full(len(parts), -1)
    if not outlines or not parts:
        return owner
    tree = shapely.STRtree([f.geometry for f in outlines])
    part_geoms = np.array([p.geometry for p in parts], dtype=object)
    part_index, outline_index = tree.query(part_geoms, predicate="intersects")
    if len(part_index) == 0:
        return owner
    shared = shapely.area(shapely.intersection(part_geoms[part_index],
                                               tree.geometries[outline_index]))
    best = np.zeros(len(parts))
    for p, o, area in zip(part_index, outline_index, shared, strict=True):
        if area > best[p]:
            best[p], owner[p] = area, o
    mostly = best > 0.5 * shapely.area(part_geoms)
    owner[~mostly] = -1
    return owner


def _survey(grid: LocalGrid, features: list[_Feature], tally: _Tally,
            options: SourceOptions) -> Survey:
    ground = options.ground_alt_m
    default = options.default_building_height_m
    shapes, counts = _describe(features, default)
    footprints = [(geom, ground + height) for geom, height in shapes]
    surface, skipped = burn_max(polygon_shapes([geom for geom, _ in footprints],
                                               [top for _, top in footprints]), grid, ground)
    notes = [f"flat ground at {ground:g} m AMSL (home.alt_m): OpenStreetMap has no "
             "terrain; tops = ground + `height`, else (building:levels + roof:levels) x "
             f"{options.level_height_m:g} m"]
    notes.append(f"{counts.guessed} of {counts.outlines} buildings had no height; given "
                 f"{default:g} m")
    if counts.covered_unknown:
        notes.append(f"{counts.covered_unknown} more buildings had no height but their "
                     "building:parts describe them wholly")
    if counts.parts:
        notes.append(f"{counts.parts_guessed} of {counts.parts} building parts had no height; "
                     f"given their building's, else {default:g} m")
    if counts.passages:
        notes.append(f"{counts.passages} building parts start above the ground (min_height / "
                     "building:min_level: upper storeys, passages, arcades); each is solid down to "
                     "the ground here (a height map cannot be flown under)")
    if counts.unreadable:
        notes.append(f"{counts.unreadable} height or level values could not be read; treated "
                     "as missing")
    missing = tally.building_ways + tally.building_relations + tally.part_ways \
        + tally.part_relations - tally.areas + tally.broken_areas
    if missing > 0:
        notes.append(f"{missing} building outlines or parts could not be assembled (nodes or "
                     "relation members missing, as at an extract's edge, or broken rings); "
                     "left out")
    if skipped:
        notes.append(f"{skipped} footprints could not be rasterized (invalid shapes); left out")
    if tally.point_buildings:
        notes.append(f"{tally.point_buildings} buildings mapped only as points (no outline); "
                     "left out")
    return Survey(
        grid=grid, surface_m=surface, ground_m=None, kind="OpenStreetMap", source_crs=WGS84,
        vertical_datum=f"flat ground at {ground:g} m AMSL (home.alt_m) + OSM building "
                       "heights",
        notes=tuple(notes), footprints=footprints,
        counts={"buildings": counts.outlines, "building_parts": counts.parts,
                "building_ways": tally.building_ways,
                "building_relations": tally.building_relations,
                "part_ways": tally.part_ways, "part_relations": tally.part_relations,
                "buildings_without_height": counts.guessed,
                "parts_without_height": counts.parts_guessed, "passages": counts.passages,
                "unreadable_heights": counts.unreadable, "not_assembled": max(missing, 0),
                "point_buildings": tally.point_buildings})


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
