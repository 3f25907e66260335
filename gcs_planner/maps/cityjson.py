"""CityJSON city models (1.0, 1.1, 2.0; also CityJSON Text Sequences) onto the planning grid.

Each city object's geometry of the highest LoD <= 2.2 (else its lowest) is taken apart into
its surfaces' outer rings (holes are filled: conservative), lines and points. Matter
(buildings, bridges, tunnels, furniture, generic objects and vegetation: trees are matter to
a drone) is burnt with all_touched, each surface at its highest vertex, so a wall, seen from
above a line, still marks its cells. Terrain objects (TINRelief, and the land cover a
city model's terrain is made of: Road, Railway, TransportSquare, LandUse, WaterBody,
Waterway) give the ground: each surface at its mean height, the lowest where they overlap;
where none is, the base of the building standing there, and elsewhere the nearest of these.
The surface is the higher of ground and matter. In a model with terrain, a cell with neither
terrain nor matter is outside the model: no data (NaN); in a model of structures alone, it is
free ground (the model claims every structure in its extent, as OSM does).
"""

from __future__ import annotations

import contextlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import shapely.errors
from pyproj import CRS
from pyproj.crs import CompoundCRS
from scipy import ndimage
from shapely.geometry.base import BaseGeometry

from .burn import Shape, burn_max, many_objects, polygon_shapes
from .grid import (
    LocalGrid,
    SourceError,
    SourceOptions,
    Survey,
    crs_label,
    grid_covering,
    horizontal_unit_m,
    source_window,
)

__all__ = ["CITYJSON_RESOLUTION_M", "MAX_CITYJSON_BYTES", "crs_of_reference", "read_cityjson"]

CITYJSON_RESOLUTION_M = 0.5
"""Default cell: city models are cadastral footprints (decimetres) with lidar roofs, and at
0.5 m a 1.5 m alley between two buildings stays open after all_touched grows both."""
MAX_CITYJSON_BYTES = 1 << 30
"""A CityJSON file is loaded whole (its vertices are shared by every object): Python holds
several times the file's size, so over 1 GB is refused before reading."""
MAX_LOD = 2.2
_VERSION = re.compile(r"^(1\.0|1\.1|2\.0)(\.\d+)?$")
_EPSG = re.compile(r"EPSG(?:/[\w.]*/|:[\d.]*:|:)(\d+)", re.IGNORECASE)
GROUND_TYPES = frozenset({"TINRelief", "Road", "Railway", "TransportSquare", "LandUse",
                          "WaterBody", "Waterway"})
"""Terrain and land cover: the ground's surface, not matter."""
IGNORED_TYPES = frozenset({"CityObjectGroup"})
"""Groups only point at other objects."""
BUILDING_TYPES = frozenset({"Building", "BuildingPart"})
VEGETATION_TYPES = frozenset({"PlantCover", "SolitaryVegetationObject"})
_POLYGON, _LINE, _POINT = 0, 1, 2
_SURFACE_DEPTH = {"MultiSurface": 1, "CompositeSurface": 1, "Solid": 2, "MultiSolid": 3,
                  "CompositeSolid": 3}
_FLAT_M = 0.5
"""An LoD0 object flatter than this is a footprint without a height."""


@dataclass
class _Pieces:
    """Every ring, line and point of the chosen geometries, flat: vertex indices per piece."""

    vertex_blocks: list[np.ndarray] = field(default_factory=list)
    vertex_count: int = 0
    indices: list[int] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    block_offset: list[int] = field(default_factory=list)
    block_size: list[int] = field(default_factory=list)  # the vertices its indices may use
    kind: list[int] = field(default_factory=list)
    group: list[int] = field(default_factory=list)  # the root object's index (a footprint each)
    is_matter: list[bool] = field(default_factory=list)
    obj: list[int] = field(default_factory=list)  # the object's index
    group_names: list[str] = field(default_factory=list)
    group_types: list[str] = field(default_factory=list)
    obj_extrude_m: list[float] = field(default_factory=list)  # NaN, or LoD0: height to add
    lods: dict[str, int] = field(default_factory=dict)
    ignored: int = 0
    extension_objects: int = 0
    lod0_flat: int = 0

    def add_vertices(self, block: np.ndarray) -> int:
        offset = self.vertex_count
        self.vertex_blocks.append(block)
        self.vertex_count += len(block)
        return offset


def read_cityjson(path: Path, options: SourceOptions) -> Survey:
    """A CityJSON city model as a Survey with its ground; SourceError when it is not one, has
    no CRS (and no map.crs), or holds no building or structure in the window."""
    with many_objects():
        return _read(path, options)


def _read(path: Path, options: SourceOptions) -> Survey:
    doc, features = _load(path)
    crs = options.crs or crs_of_reference(doc)
    horizontal, vertical_datum, z_to_m = _horizontal(crs)
    pieces = _Pieces()
    for objects, vertices in [(doc.get("CityObjects"), _vertices(doc, doc))] + [
            (f.get("CityObjects"), _vertices(f, doc)) for f in features]:
        if not isinstance(objects, dict):
            raise SourceError("CityObjects is not an object")
        _collect(objects, vertices, pieces, _templates(doc), options.default_building_height_m)
    if not pieces.lengths:
        raise SourceError("the file holds no city object with a geometry")
    vertices_all = np.concatenate(pieces.vertex_blocks)
    vertices_all[:, 2] *= z_to_m
    try:
        return _survey(pieces, vertices_all, horizontal, crs, vertical_datum, options)
    except shapely.errors.GEOSException as exc:  # make_valid should leave none: say so
        raise SourceError(f"a surface defeats GEOS ({_first_line(exc)})") from None


def _load(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The CityJSON document, and its features when it is a CityJSON Text Sequence."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(64).lstrip(b"\xef\xbb\xbf \t\r\n")
    except OSError as exc:
        raise SourceError(f"cannot read the file ({exc.strerror})") from None
    if not head.startswith(b"{"):
        raise SourceError("not a CityJSON file (not a JSON object)")
    if size > MAX_CITYJSON_BYTES:
        raise SourceError(f"the CityJSON file is {size / 2**30:.1f} GB, over the limit of "
                          f"{MAX_CITYJSON_BYTES / 2**30:g} GB (it is read whole); crop it "
                          "(cjio subset --bbox)")
    features: list[dict[str, Any]] = []
    try:
        text = path.read_text(encoding="utf-8-sig")
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            if not exc.msg.startswith("Extra data"):
                raise
            lines = [json.loads(line) for line in text.splitlines() if line.strip()]
            doc, features = lines[0], lines[1:]
    except (ValueError, UnicodeDecodeError) as exc:
        raise SourceError(f"not a CityJSON file (not JSON: {_first_line(exc)})") from None
    if not isinstance(doc, dict) or doc.get("type") != "CityJSON":
        raise SourceError('not a CityJSON file (no "type": "CityJSON")')
    version = str(doc.get("version", ""))
    if not _VERSION.match(version):
        raise SourceError(f"CityJSON version {version or '(none)'} is not supported "
                          "(1.0, 1.1, 2.0)")
    if any(not isinstance(f, dict) or f.get("type") != "CityJSONFeature" for f in features):
        raise SourceError("a line of the CityJSON sequence is not a CityJSONFeature")
    return doc, features


def crs_of_reference(doc: dict[str, Any]) -> CRS:
    """The CRS named by metadata.referenceSystem in any of its spellings (OGC URL, URN,
    "EPSG:7415", a compound URL or URN of two codes; CityJSON 0.x: crs.epsg)."""
    found = doc.get("metadata")
    metadata: dict[str, Any] = found if isinstance(found, dict) else {}
    reference = metadata.get("referenceSystem")
    if reference is None and isinstance(metadata.get("crs"), dict):
        reference = metadata["crs"].get("epsg")
    if reference is None or reference == "":
        raise SourceError("the file names no CRS (metadata.referenceSystem); set map.crs")
    text = str(reference).strip()
    codes = _EPSG.findall(text) or ([text] if text.isdigit() else [])
    try:
        if len(codes) == 1:
            return CRS.from_epsg(int(codes[0]))
        if len(codes) == 2:
            parts = [CRS.from_epsg(int(code)) for code in codes]
            return CompoundCRS(f"{parts[0].name} + {parts[1].name}", parts)
        return CRS.from_user_input(text)
    except Exception:  # pyproj raises CRSError, and others for odd input
        raise SourceError(f"metadata.referenceSystem {text!r} is not a CRS pyproj knows; "
                          "set map.crs") from None


def _horizontal(crs: CRS) -> tuple[CRS, str, float]:
    """(the horizontal CRS, the heights' datum as words, metres per z unit)."""
    horizontal = crs.sub_crs_list[0] if crs.is_compound else crs
    if horizontal.is_vertical:
        raise SourceError(f"CRS {crs_label(crs)} is vertical only; set map.crs to the "
                          "horizontal and vertical CRS")
    horizontal = horizontal.to_2d()
    unit_m = horizontal_unit_m(horizontal)
    if unit_m is None:
        raise SourceError(f"CRS {crs_label(crs)} is geographic (degrees); CityJSON needs a "
                          "projected CRS")
    if crs.is_compound:
        vertical = crs.sub_crs_list[1]
        return horizontal, crs_label(vertical), float(vertical.axis_info[0].unit_conversion_factor)
    return horizontal, (f"as in the file ({crs_label(crs)} names no vertical datum; taken as "
                        "above mean sea level)"), unit_m


def _vertices(part: dict[str, Any], doc: dict[str, Any]) -> np.ndarray:
    """Real coordinates (n, 3) of a document's (or a feature's) vertices: int * scale +
    translate where the document has a transform."""
    try:
        vertices = np.asarray(part.get("vertices", []), dtype=np.float64).reshape(-1, 3)
        transform = doc.get("transform")
        if transform is not None:
            vertices = vertices * np.asarray(transform["scale"], dtype=np.float64) \
                + np.asarray(transform["translate"], dtype=np.float64)
    except (ValueError, TypeError, KeyError):
        raise SourceError("vertices are not [x, y, z] numbers (or transform is not scale "
                          "and translate)") from None
    return vertices


def _templates(doc: dict[str, Any]) -> tuple[list[dict[str, Any]], np.ndarray]:
    templates = doc.get("geometry-templates") or {}
    try:
        return (list(templates.get("templates", [])),
                np.asarray(templates.get("vertices-templates", []),
                           dtype=np.float64).reshape(-1, 3))
    except (ValueError, TypeError, AttributeError):
        raise SourceError("geometry-templates are malformed") from None


def _role(kind: object) -> bool | None:
    """True: matter; False: ground; None: skipped. Unknown and extension types (+Name) are
    matter: a structure nobody described is still in the way."""
    if kind in GROUND_TYPES:
        return False
    if kind in IGNORED_TYPES:
        return None
    return True


def _lod(geometry: dict[str, Any], templates: list[dict[str, Any]]) -> float:
    lod = geometry.get("lod")
    if geometry.get("type") == "GeometryInstance":
        index = geometry.get("template")
        if isinstance(index, int) and 0 <= index < len(templates):
            lod = templates[index].get("lod")
    try:
        return float(lod)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return 0.0


def _chosen(geometries: list[dict[str, Any]], templates: list[dict[str, Any]]
            ) -> tuple[dict[str, Any], float] | None:
    """The geometry of the highest LoD <= 2.2, else of the lowest LoD; None when none."""
    usable = [(g, _lod(g, templates)) for g in geometries if isinstance(g, dict)]
    if not usable:
        return None
    upto = [item for item in usable if item[1] <= MAX_LOD + 1e-9]
    return max(upto, key=lambda item: item[1]) if upto else min(usable, key=lambda i: i[1])


def _collect(objects: dict[str, Any], vertices: np.ndarray, pieces: _Pieces,
             templates: tuple[list[dict[str, Any]], np.ndarray], default_m: float) -> None:
    """Add the pieces of every city object (one document or feature) to `pieces`."""
    group_of: dict[str, int] = {}
    offset = pieces.add_vertices(vertices)
    for name, obj in objects.items():
        try:
            _collect_object(name, obj, objects, group_of, pieces, (vertices, offset),
                            templates, default_m)
        except (TypeError, ValueError, KeyError, IndexError, AttributeError):
            raise SourceError(f"CityObjects[{name!r}]: malformed geometry") from None


def _collect_object(name: str, obj: dict[str, Any], objects: dict[str, Any],
                    group_of: dict[str, int], pieces: _Pieces,
                    block: tuple[np.ndarray, int],
                    templates: tuple[list[dict[str, Any]], np.ndarray],
                    default_m: float) -> None:
    kind = obj.get("type")
    matter = _role(kind)
    if matter is None:
        pieces.ignored += 1
        return
    pieces.extension_objects += str(kind).startswith("+")
    chosen = _chosen(obj.get("geometry") or [], templates[0])
    if chosen is None:
        return
    geometry, lod = chosen
    pieces.lods[f"{lod:g}"] = pieces.lods.get(f"{lod:g}", 0) + 1
    root = _root(name, objects)
    if root not in group_of:
        group_of[root] = len(pieces.group_names)
        pieces.group_names.append(root)
        pieces.group_types.append(str(objects.get(root, obj).get("type")))
    obj_index = len(pieces.obj_extrude_m)
    extrude = math.nan
    if matter and lod < 1.0 and kind in BUILDING_TYPES:
        height = (obj.get("attributes") or {}).get("measuredHeight")
        ok = isinstance(height, int | float) and 0 < height < 1000
        extrude = float(height) if ok else default_m  # type: ignore[arg-type]
    pieces.obj_extrude_m.append(extrude)
    offset, size = block[1], len(block[0])
    if geometry.get("type") == "GeometryInstance":
        geometry, offset = _instance(geometry, block[0], templates, pieces)
        size = len(templates[1])
    gtype, boundaries = geometry["type"], geometry["boundaries"]
    if gtype == "MultiPoint":
        pieces_of: list[tuple[int, list[int]]] = [(_POINT, [i]) for i in boundaries]
    elif gtype == "MultiLineString":
        pieces_of = [(_LINE, line) for line in boundaries]
    elif gtype in _SURFACE_DEPTH:
        surfaces = boundaries
        for _ in range(_SURFACE_DEPTH[gtype] - 1):
            surfaces = [s for shell in surfaces for s in shell]
        pieces_of = [(_POLYGON, surface[0]) for surface in surfaces if surface]
    else:
        raise ValueError(gtype)
    group = group_of[root]
    for piece_kind, ring in pieces_of:
        if not ring:
            continue
        pieces.indices.extend(ring)
        pieces.lengths.append(len(ring))
        pieces.block_offset.append(offset)
        pieces.block_size.append(size)
        pieces.kind.append(piece_kind)
        pieces.group.append(group)
        pieces.is_matter.append(matter)
        pieces.obj.append(obj_index)


def _root(name: str, objects: dict[str, Any]) -> str:
    """The object at the top of `name`'s parents (a building of its parts)."""
    seen = {name}
    while True:
        parents = (objects.get(name) or {}).get("parents") or []
        if not parents or parents[0] in seen or parents[0] not in objects:
            return name
        name = parents[0]
        seen.add(name)


def _instance(geometry: dict[str, Any], vertices: np.ndarray,
              templates: tuple[list[dict[str, Any]], np.ndarray],
              pieces: _Pieces) -> tuple[dict[str, Any], int]:
    """A GeometryInstance's template geometry, and the offset of its vertices placed (the
    matrix, then the reference point) as a new block."""
    template = templates[0][geometry["template"]]
    matrix = np.asarray(geometry["transformationMatrix"], dtype=np.float64).reshape(4, 4)
    reference = vertices[geometry["boundaries"][0]]
    placed = templates[1] @ matrix[:3, :3].T + matrix[:3, 3] + reference
    return template, pieces.add_vertices(placed)


@dataclass
class _Flat:
    """The pieces as arrays: one entry per piece, and `xy` / `z` per piece vertex."""

    starts: np.ndarray
    lengths: np.ndarray
    kind: np.ndarray
    group: np.ndarray
    is_matter: np.ndarray
    xy: np.ndarray  # (n, 2) in the source CRS, then grid metres
    z: np.ndarray
    top: np.ndarray  # per piece: highest vertex (LoD0 footprints: base + height)
    mean: np.ndarray
    base: np.ndarray


def _flatten(pieces: _Pieces, vertices: np.ndarray) -> _Flat:
    lengths = np.asarray(pieces.lengths, dtype=np.int64)
    own = np.asarray(pieces.indices, dtype=np.int64)
    # An index must stay inside its own document's (or feature's, or template's) vertices.
    if len(own) and (own.min() < 0 or (own >= np.repeat(pieces.block_size, lengths)).any()):
        raise SourceError("a geometry refers to a vertex the file does not have")
    flat = own + np.repeat(np.asarray(pieces.block_offset, dtype=np.int64), lengths)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    z = vertices[flat, 2]
    top = np.maximum.reduceat(z, starts)
    base = np.minimum.reduceat(z, starts)
    mean = np.add.reduceat(z, starts) / lengths
    # LoD0 footprints of buildings: flat objects get their base + a height.
    obj = np.asarray(pieces.obj)
    extrude = np.asarray(pieces.obj_extrude_m, dtype=np.float64)[obj]
    candidates = np.isfinite(extrude)
    if candidates.any():
        order = np.flatnonzero(candidates)
        obj_top = np.full(len(pieces.obj_extrude_m), -np.inf)
        obj_base = np.full(len(pieces.obj_extrude_m), np.inf)
        np.maximum.at(obj_top, obj[order], top[order])
        np.minimum.at(obj_base, obj[order], base[order])
        flat_obj = (obj_top - obj_base) < _FLAT_M
        lifted = candidates & flat_obj[obj]
        top[lifted] = obj_base[obj[lifted]] + extrude[lifted]
        pieces.lod0_flat = int(np.isfinite(obj_top[flat_obj]).sum())
    return _Flat(starts, lengths, np.asarray(pieces.kind), np.asarray(pieces.group),
                 np.asarray(pieces.is_matter, dtype=bool), vertices[flat, :2], z, top, mean,
                 base)


def _select(flat: _Flat, keep: np.ndarray) -> _Flat:
    """The pieces where `keep`."""
    vertex_keep = np.repeat(keep, flat.lengths)
    lengths = flat.lengths[keep]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    return _Flat(starts, lengths, flat.kind[keep], flat.group[keep], flat.is_matter[keep],
                 flat.xy[vertex_keep], flat.z[vertex_keep], flat.top[keep], flat.mean[keep],
                 flat.base[keep])


def _piece_bounds(flat: _Flat) -> np.ndarray:
    """(pieces, 4): x_min, y_min, x_max, y_max of each piece."""
    x, y = flat.xy[:, 0], flat.xy[:, 1]
    return np.column_stack([np.minimum.reduceat(x, flat.starts),
                            np.minimum.reduceat(y, flat.starts),
                            np.maximum.reduceat(x, flat.starts),
                            np.maximum.reduceat(y, flat.starts)])


def _survey(pieces: _Pieces, vertices: np.ndarray, horizontal: CRS, crs: CRS,
            vertical_datum: str, options: SourceOptions) -> Survey:
    try:
        flat = _flatten(pieces, vertices)
    except (ValueError, TypeError):
        raise SourceError("malformed geometry boundaries (not lists of vertex indices)") \
            from None
    bounds = _piece_bounds(flat)
    extent = (float(bounds[:, 0].min()), float(bounds[:, 1].min()), float(bounds[:, 2].max()),
              float(bounds[:, 3].max()))
    window = source_window(horizontal, extent, options.bounds)
    inside = ((bounds[:, 0] <= window[2]) & (bounds[:, 2] >= window[0])
              & (bounds[:, 1] <= window[3]) & (bounds[:, 3] >= window[1]))
    if not (inside & flat.is_matter).any():
        raise SourceError("no building or other structure in "
                          + ("map.bounds" if options.bounds else "the file"))
    flat = _select(flat, inside)
    grid = grid_covering(horizontal, window, options.resolution_m or CITYJSON_RESOLUTION_M,
                         options.max_cells)
    x, y = grid.from_crs(horizontal).transform(flat.xy[:, 0], flat.xy[:, 1])
    flat.xy = np.column_stack([x, y])
    area = _ring_areas(flat)
    closed = _closed(flat)
    matter, skipped = burn_max(_shapes(flat, closed, flat.is_matter, area, flat.top), grid,
                               math.nan)
    footprints, bases = _footprints(flat, area, pieces)
    ground, coverage, ground_note = _ground(flat, closed, area, grid, bases)
    surface = np.fmax(ground, matter)
    if coverage is not None:
        # Where the model has neither terrain nor matter it says nothing: no data.
        surface[~coverage & np.isnan(matter)] = np.nan
        outside = int(np.isnan(surface).sum())
        coverage_note = (f"{100.0 * outside / surface.size:.0f}% of cells lie outside the "
                         "model (no terrain, land cover or structure): no data")
    else:
        outside = 0
        coverage_note = ("the file has no terrain or land cover: cells without a structure "
                         "are taken as free ground")
    groups = np.unique(flat.group[flat.is_matter])
    buildings = sum(pieces.group_types[g] in BUILDING_TYPES for g in groups)
    lods = ", ".join(f"LoD {lod} ({n})" for lod, n in sorted(pieces.lods.items()))
    notes = [f"{len(groups)} structures ({buildings} buildings; trees and other vegetation are "
             "matter too), each surface at its highest vertex, holes filled; geometries used: "
             f"{lods} (the highest LoD <= {MAX_LOD:g})", ground_note, coverage_note]
    if pieces.lod0_flat:
        notes.append(f"{pieces.lod0_flat} LoD0 buildings (footprints only) were given their "
                     f"measuredHeight, else {options.default_building_height_m:g} m")
    if skipped:
        notes.append(f"{skipped} surfaces could not be rasterized (invalid shapes); left out")
    if pieces.extension_objects:
        notes.append(f"{pieces.extension_objects} objects of extension types (+Name) taken "
                     "as matter")
    if pieces.ignored:
        notes.append(f"{pieces.ignored} CityObjectGroup objects skipped (their members are "
                     "read)")
    return Survey(
        grid=grid, surface_m=surface.astype(np.float32), ground_m=ground.astype(np.float32),
        kind="CityJSON", source_crs=crs, vertical_datum=vertical_datum, notes=tuple(notes),
        footprints=footprints,
        counts={"structures": len(groups), "buildings": int(buildings),
                "matter_surfaces": int(flat.is_matter.sum()),
                "ground_surfaces": int((~flat.is_matter).sum()),
                "lod0_buildings": pieces.lod0_flat, "no_data_cells": outside,
                "ignored_objects": pieces.ignored,
                "extension_objects": pieces.extension_objects})


def _ring_areas(flat: _Flat) -> np.ndarray:
    """Each piece's area seen from above (shoelace; 0 for walls, lines and points)."""
    if len(flat.xy) == 0:
        return np.zeros(0)
    x = flat.xy[:, 0] - flat.xy[:, 0].mean()
    y = flat.xy[:, 1] - flat.xy[:, 1].mean()
    after = np.arange(len(x)) + 1
    after[flat.starts + flat.lengths - 1] = flat.starts
    area = 0.5 * np.abs(np.add.reduceat(x * y[after] - x[after] * y, flat.starts))
    return np.where(flat.kind == _POLYGON, area, 0.0)


def _closed(flat: _Flat) -> tuple[np.ndarray, np.ndarray]:
    """Every piece's vertices with its first repeated at its end (GeoJSON rings are closed),
    and where each piece starts in them."""
    total = len(flat.xy)
    piece = np.repeat(np.arange(len(flat.lengths)), flat.lengths)
    starts = flat.starts + np.arange(len(flat.lengths))
    index = np.empty(total + len(flat.lengths), dtype=np.int64)
    index[np.arange(total) + piece] = np.arange(total)
    index[starts + flat.lengths] = flat.starts
    return flat.xy[index], starts


def _shapes(flat: _Flat, closed: tuple[np.ndarray, np.ndarray], mask: np.ndarray,
            area: np.ndarray, values: np.ndarray) -> list[Shape]:
    """GeoJSON shapes of the pieces where `mask`: surfaces seen edge-on (walls) as their
    outline, so that they still mark the cells they stand on."""
    coords, starts = closed
    chosen = np.flatnonzero(mask)
    # Python lists: rasterio reads them twice as fast as numpy rows (and lines only so).
    points = coords.tolist()
    ends = (starts + flat.lengths + (flat.kind == _POLYGON))[chosen].tolist()
    starts_of, values_of = starts[chosen].tolist(), values[chosen].astype(float).tolist()
    polygons, lengths = (area[chosen] > 1e-6).tolist(), flat.lengths[chosen].tolist()
    shapes: list[Shape] = []
    for start, end, value, polygon, length in zip(starts_of, ends, values_of, polygons,
                                                  lengths, strict=True):
        if polygon:
            shapes.append(({"type": "Polygon", "coordinates": [points[start:end]]}, value))
        elif length >= 2:
            shapes.append(({"type": "LineString", "coordinates": points[start:end]}, value))
        else:
            shapes.append(({"type": "Point", "coordinates": points[start]}, value))
    return shapes


def _footprints(flat: _Flat, area: np.ndarray, pieces: _Pieces
                ) -> tuple[list[tuple[BaseGeometry, float]], list[tuple[BaseGeometry, float]]]:
    """Per matter surface its outline seen from above (a wall's is a line) at its own top, as
    the grid burns it (a structure's union at its highest vertex would put a spire's height
    over its low wings); and per building its outline and its base (the lowest vertex)."""
    surfaces = np.flatnonzero(flat.is_matter & (area > 1e-6))
    geometry = np.empty(len(flat.lengths), dtype=object)
    geometry[surfaces] = _polygons(flat, surfaces)
    others = np.flatnonzero(flat.is_matter & (area <= 1e-6))
    geometry[others] = [_outline(flat, int(i)) for i in others]
    matter = np.flatnonzero(flat.is_matter)
    footprints = [(geometry[i], float(flat.top[i])) for i in matter]
    bases: list[tuple[BaseGeometry, float]] = []
    order = matter[np.argsort(flat.group[matter], kind="stable")]
    groups, first = np.unique(flat.group[order], return_index=True)
    for group, members in zip(groups, np.split(order, first[1:]), strict=True):
        with_area = members[area[members] > 1e-6]
        if pieces.group_types[group] in BUILDING_TYPES and len(with_area):
            bases.append((_outline_union(geometry[with_area]),
                          float(flat.base[members].min())))
    return footprints, bases


def _outline_union(polygons: np.ndarray) -> BaseGeometry:
    """The union of a structure's surfaces seen from above. Surfaces sharing edges (a
    triangulated roof, or a solid's upward faces alone) are a coverage, united some 20 times
    faster than by a general union; any doubt (overlaps, faces not facing up and down alike)
    takes the general union."""
    with contextlib.suppress(shapely.errors.GEOSException):
        whole = shapely.coverage_union_all(polygons)
        if whole.is_valid:
            return whole
        up = shapely.is_ccw(shapely.get_exterior_ring(polygons))
        if up.any() and not up.all():
            top = shapely.coverage_union_all(polygons[up])
            bottom = shapely.coverage_union_all(polygons[~up])
            if top.is_valid and bottom.is_valid \
                    and abs(top.area - bottom.area) <= 1e-6 * top.area + 1e-6:
                return top
    return shapely.union_all(polygons)


def _polygons(flat: _Flat, which: np.ndarray) -> np.ndarray:
    """Shapely polygons of the pieces `which`, made valid, all at once."""
    piece = np.repeat(np.arange(len(flat.lengths)), flat.lengths)
    chosen = np.zeros(len(flat.lengths), dtype=bool)
    chosen[which] = True
    vertices = chosen[piece]
    rings = shapely.linearrings(flat.xy[vertices],
                                indices=np.searchsorted(which, piece[vertices]))
    polygons = shapely.polygons(rings)
    invalid = ~shapely.is_valid(polygons)
    polygons[invalid] = shapely.make_valid(polygons[invalid])
    return polygons


def _outline(flat: _Flat, i: int) -> BaseGeometry:
    coords = flat.xy[flat.starts[i]:flat.starts[i] + flat.lengths[i]]
    return shapely.LineString(coords) if len(coords) >= 2 else shapely.Point(coords[0])


def _ground(flat: _Flat, closed: tuple[np.ndarray, np.ndarray], area: np.ndarray,
            grid: LocalGrid, bases: list[tuple[BaseGeometry, float]]
            ) -> tuple[np.ndarray, np.ndarray | None, str]:
    """The bare ground, the cells the terrain covers (None: the file has no terrain), and how
    the ground was made (see the module's docstring)."""
    terrain = ~flat.is_matter & (area > 1e-6)
    # Negated: burn_max keeps the largest, the ground takes the lowest of overlapping pieces.
    burnt, _ = burn_max(_shapes(flat, closed, terrain, area, -flat.mean), grid, math.nan)
    ground = -burnt
    from_terrain = np.isfinite(ground)
    if bases:
        under, _ = burn_max(polygon_shapes([g for g, _ in bases], [-b for _, b in bases]),
                            grid, math.nan, all_touched=False)
        ground = np.where(from_terrain, ground, -under)
    known = np.isfinite(ground)
    coverage = from_terrain if terrain.any() else None
    if not known.any():
        level = float(np.median(flat.base[flat.is_matter]))
        return (np.full(grid.shape, level, dtype=np.float32), coverage,
                f"ground: flat at {level:.2f} m, the median base of the structures (the file "
                "has neither terrain nor building outlines)")
    if not known.all():
        nearest = ndimage.distance_transform_edt(~known, return_distances=False,
                                                 return_indices=True)
        ground = ground[tuple(nearest)]
    share = 100.0 / ground.size
    return ground.astype(np.float32), coverage, (
        f"ground: terrain and land-cover surfaces (TINRelief, Road, LandUse, WaterBody...) in "
        f"{from_terrain.sum() * share:.0f}% of cells, building bases in "
        f"{(known & ~from_terrain).sum() * share:.0f}%, the nearest of those in "
        f"{(~known).sum() * share:.0f}%")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
