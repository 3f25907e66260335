"""Seeded synthetic survey data of a dense city (issue 20 item 8): a surface GeoTIFF and a
LAZ point cloud that look like a real old town, for bench/geo_bench.py.

The city, in metres on a north-up grid: streets 6-15 m wide on an irregular grid (blocks
25-110 m, side streets that stop at T-junctions and wander a few metres off line, main
streets every few blocks straight through), each block cut into houses 8-40 m tall (adjoining,
or apart by a 5-6 m alley), big blocks hollow round a courtyard, trees as domes 2-5 m in
radius along wide streets and in courtyards, a canal (no data: lidar and photogrammetry see
nothing on water) with quays, and terrain rising gently (about 1 %, 25 m over 2 km).

    city = make_city(cells=4000, resolution_m=0.5, seed=0)
    write_surface_tiff(city, path, crs="EPSG:28992", west=84000.0, south=445000.0)
    write_point_cloud(city, path, points=10_000_000, ...)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

STREET_M = (6.0, 15.0)
BLOCK_M = (25.0, 110.0)
MAIN_STREET_EVERY = 4
"""Every this many streets (each way) is a main street: straight through the whole map."""
ALLEY_M = (5.0, 6.0)
ALLEY_SHARE = 0.3
"""Share of the cuts between houses of a block that are an alley (the rest adjoin)."""
HOUSE_M = (8.0, 30.0)
HEIGHT_M = (8.0, 40.0)
COURTYARD_MIN_M = 45.0
"""Blocks at least this wide and deep are a ring of houses round a courtyard."""
RING_M = (11.0, 16.0)
ANNEX_M = (4.0, 10.0)
ANNEX_HEIGHT_M = (3.0, 8.0)
"""Sheds and extensions in a courtyard, against its ring: 0-3 of them."""
TREE_RADIUS_M = (2.0, 5.0)
TREE_HEIGHT_M = (6.0, 16.0)
TREES_PER_KM2 = 1500
"""Scattered trees (courtyards, quays, open ground)."""
STREET_LANE_M = 6.0
"""The middle of a street no canopy overhangs (a bus's lane)."""
STREET_TREE_SPACING_M = (8.0, 14.0)
"""Rows of trees along both sides of half the streets at least 11 m wide."""
CANAL_M = (18.0, 30.0)
QUAY_M = 8.0
SLOPE = (0.009, 0.004)
"""Terrain rise per metre east and north (25 m over the 2 km diagonal)."""

GROUND_CLASS, VEGETATION_CLASS, BUILDING_CLASS, NOISE_CLASS = 2, 5, 6, 7


@dataclass(frozen=True)
class City:
    """Row 0 north. surface_m: top of everything AMSL (NaN: water); ground_m: bare terrain;
    kind: 0 ground, 1 building, 2 tree, 3 water; junctions_m: crossings of a main north-south
    street with an east-west one (x, y), metres east and north of the area's south-west
    corner."""

    surface_m: np.ndarray
    ground_m: np.ndarray
    kind: np.ndarray
    junctions_m: np.ndarray
    resolution_m: float

    @property
    def size_m(self) -> float:
        return self.surface_m.shape[1] * self.resolution_m


def _streets(rng: np.random.Generator, size_m: float) -> list[tuple[float, float, bool]]:
    """(centre, width, main) of the streets across one axis, from 0 to size_m."""
    streets = []
    at, index = rng.uniform(0, BLOCK_M[1] / 2), 0
    while at < size_m:
        width = rng.uniform(*STREET_M)
        main = index % MAIN_STREET_EVERY == 0
        streets.append((at + width / 2, max(width, 10.0) if main else width, main))
        at += width + rng.uniform(*BLOCK_M)
        index += 1
    return streets


def make_city(cells: int, resolution_m: float, seed: int = 0) -> City:
    """A cells x cells city at resolution_m (see the module's docstring)."""
    rng = np.random.default_rng(seed)
    res, size_m = resolution_m, cells * resolution_m
    above = np.zeros((cells, cells), np.float32)  # height above the ground; row 0 south here
    kind = np.zeros((cells, cells), np.uint8)

    def span(lo_m: float, hi_m: float) -> slice:
        return slice(max(int(round(lo_m / res)), 0), max(int(round(hi_m / res)), 0))

    east_west = _streets(rng, size_m)  # streets along x: their centres are y values
    north_south = _streets(rng, size_m)
    bands = [(-1e9, 0.0)] + [(c - w / 2, c + w / 2) for c, w, _ in east_west] + [(size_m, 1e9)]
    for (_, south), (north, _) in zip(bands[:-1], bands[1:], strict=True):
        if north - south < 8.0:
            continue
        # This band's cross streets: main ones straight, others wander or stop (T-junctions).
        cuts = [(-1e9, 0.0)]
        for centre, width, main in north_south:
            if not main and rng.random() < 0.3:
                continue
            shift = 0.0 if main else rng.uniform(-8.0, 8.0)
            cuts.append((centre + shift - width / 2, centre + shift + width / 2))
        cuts.append((size_m, 1e9))
        for (_, west), (east, _) in zip(cuts[:-1], cuts[1:], strict=True):
            if east - west >= 8.0:
                _block(rng, above, kind, west, south, east, north, span)
    for centre, width, _ in east_west:  # the streets themselves stay open
        above[span(centre - width / 2, centre + width / 2), :] = 0.0
        kind[span(centre - width / 2, centre + width / 2), :] = 0
    _trees(rng, above, kind, res, east_west, north_south)
    _canal(rng, above, kind, res)
    xs = ys = (np.arange(cells, dtype=np.float32) + 0.5) * np.float32(res)
    terrain = (2.0 + SLOPE[0] * xs[None, :] + SLOPE[1] * ys[:, None]
               + 2.0 * np.sin(xs[None, :] / 240.0) * np.cos(ys[:, None] / 310.0))
    ground = terrain.astype(np.float32)
    surface = ground + above
    surface[kind == 3] = np.nan
    mains_x = [c for c, _, m in north_south if m and c < size_m - 5]
    mains_y = [c for c, _, _ in east_west if c < size_m - 5]  # every east-west street is straight
    # A crossing counts where the ground is open 3 m round it (not on the canal or under a tree).
    reach = int(3.0 / res)
    junctions = np.array([(x, y) for x in mains_x for y in mains_y
                          if not kind[max(int(y / res) - reach, 0):int(y / res) + reach,
                                      max(int(x / res) - reach, 0):int(x / res) + reach].any()],
                         dtype=np.float64)
    return City(surface[::-1].copy(), ground[::-1].copy(), kind[::-1].copy(), junctions, res)


def _block(rng: np.random.Generator, above: np.ndarray, kind: np.ndarray, west: float,
           south: float, east: float, north: float, span) -> None:
    """Houses on one block: cut along its long side, each house its own height; a big block
    is a ring of them round a courtyard."""
    along_x = east - west >= north - south
    lo, hi = (west, east) if along_x else (south, north)
    at = lo
    while at < hi - 4.0:
        length = rng.uniform(*HOUSE_M)
        end = min(at + length, hi)
        if hi - end < 6.0:
            end = hi
        height = rng.triangular(HEIGHT_M[0], 16.0, HEIGHT_M[1])
        rows, cols = (span(south, north), span(at, end)) if along_x else \
            (span(at, end), span(west, east))
        above[rows, cols] = np.float32(height)
        kind[rows, cols] = 1
        gap = rng.uniform(*ALLEY_M) if rng.random() < ALLEY_SHARE else 0.0
        if gap:
            rows, cols = (span(south, north), span(end, end + gap)) if along_x else \
                (span(end, end + gap), span(west, east))
            above[rows, cols] = 0.0
            kind[rows, cols] = 0
        at = end + gap
    if east - west >= COURTYARD_MIN_M and north - south >= COURTYARD_MIN_M:
        ring = rng.uniform(*RING_M)
        rows, cols = span(south + ring, north - ring), span(west + ring, east - ring)
        above[rows, cols] = 0.0
        kind[rows, cols] = 0
        for _ in range(rng.integers(0, 4)):
            width, depth = rng.uniform(*ANNEX_M, 2)
            x0 = rng.uniform(west + ring, east - ring - width)
            on_south = rng.random() < 0.5  # against the ring's south or north side
            y0 = south + ring if on_south else north - ring - depth
            rows, cols = span(y0, y0 + depth), span(x0, x0 + width)
            above[rows, cols] = np.float32(rng.uniform(*ANNEX_HEIGHT_M))
            kind[rows, cols] = 1


def _trees(rng: np.random.Generator, above: np.ndarray, kind: np.ndarray, res: float,
           east_west: list, north_south: list) -> None:
    """Domes on open ground: along the wide streets' sides and in courtyards (a street keeps
    its middle STREET_LANE_M open, a narrow one all of it: a way at street level)."""
    cells = above.shape[0]
    size_m = cells * res
    count = int(TREES_PER_KM2 * (size_m / 1000.0) ** 2)
    xs, ys = list(rng.uniform(0, size_m, count)), list(rng.uniform(0, size_m, count))
    for streets, axis in ((east_west, 0), (north_south, 1)):
        for centre, width, _ in streets:
            if width < 11.0 or rng.random() < 0.5:
                continue
            along = np.cumsum(rng.uniform(*STREET_TREE_SPACING_M, int(size_m / 8)))
            along = along[along < size_m]
            for side in (-1.0, 1.0):
                across = np.full(along.size, centre + side * (width / 2 - 1.5))
                xs += list(across if axis == 1 else along)
                ys += list(along if axis == 1 else across)
    radii = rng.uniform(*TREE_RADIUS_M, len(xs))
    heights = rng.uniform(*TREE_HEIGHT_M, len(xs))
    keep_open = np.zeros((cells, cells), np.bool_)
    for streets, axis in ((east_west, 0), (north_south, 1)):
        for centre, width, _ in streets:
            lane = width if width < 11.0 else STREET_LANE_M
            lo, hi = int((centre - lane / 2) / res), int((centre + lane / 2) / res)
            index = slice(max(lo, 0), max(hi, 0))
            if axis == 0:
                keep_open[index, :] = True
            else:
                keep_open[:, index] = True
    for x, y, radius, height in zip(xs, ys, radii, heights, strict=True):
        col, row = int(x / res), int(y / res)
        if kind[min(row, cells - 1), min(col, cells - 1)] != 0:
            continue
        reach = int(math.ceil(radius / res))
        r0, r1, c0, c1 = max(row - reach, 0), min(row + reach + 1, cells), \
            max(col - reach, 0), min(col + reach + 1, cells)
        rr, cc = np.mgrid[r0:r1, c0:c1]
        d2 = ((rr + 0.5) * res - y) ** 2 + ((cc + 0.5) * res - x) ** 2
        dome = np.float32(height) * np.sqrt(np.clip(1.0 - d2 / radius ** 2, 0.0, 1.0)) ** 0.5
        canopy = (dome > 0) & (kind[r0:r1, c0:c1] == 0) & ~keep_open[r0:r1, c0:c1]
        window = above[r0:r1, c0:c1]
        window[canopy] = np.maximum(window[canopy], dome[canopy].astype(np.float32))
        kind[r0:r1, c0:c1][canopy] = 2


def _canal(rng: np.random.Generator, above: np.ndarray, kind: np.ndarray, res: float) -> None:
    """A canal winding south to north through the west third, quays on both banks."""
    cells = above.shape[0]
    size_m = cells * res
    y = (np.arange(cells) + 0.5) * res
    phase = rng.uniform(0, 2 * math.pi)
    centre = size_m * 0.3 + 40.0 * np.sin(y / 170.0 + phase)
    half = rng.uniform(*CANAL_M) / 2
    x = (np.arange(cells) + 0.5) * res
    off = np.abs(x[None, :] - centre[:, None])
    quay = off <= half + QUAY_M
    above[quay] = 0.0
    kind[quay] = 0
    kind[off <= half] = 3


def write_surface_tiff(city: City, path: Path, crs: str, west: float, south: float) -> None:
    """The surface as a tiled, deflate-compressed float32 GeoTIFF (as survey agencies ship
    them), nodata -9999 on the water."""
    import rasterio
    from rasterio.transform import from_origin

    rows, cols = city.surface_m.shape
    data = np.where(np.isnan(city.surface_m), np.float32(-9999.0), city.surface_m)
    transform = from_origin(west, south + rows * city.resolution_m, city.resolution_m,
                            city.resolution_m)
    with rasterio.open(path, "w", driver="GTiff", width=cols, height=rows, count=1,
                       dtype="float32", crs=crs, transform=transform, nodata=-9999.0,
                       tiled=True, blockxsize=256, blockysize=256, compress="deflate",
                       predictor=3) as ds:
        ds.write(data.astype(np.float32), 1)


def write_point_cloud(city: City, path: Path, points: int, crs: str, west: float,
                      south: float, seed: int = 0) -> None:
    """A LAS 1.4 point format 6 LAZ of the city: `points` returns spread uniformly (none on
    water), the top of whatever is there with 3 cm of noise; roofs class 6, trees class 5
    (a third of the returns under a tree reach the ground: class 2), open ground class 2,
    0.2 % noise (class 7) far above or below. Written in chunks, as a survey is."""
    import laspy
    from pyproj import CRS

    rng = np.random.default_rng(seed)
    res = city.resolution_m
    rows, cols = city.surface_m.shape
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([west, south, 0.0])
    header.add_crs(CRS.from_user_input(crs))
    chunk = 2_000_000
    with laspy.open(path, mode="w", header=header, do_compress=True,
                    laz_backend=laspy.LazBackend.LazrsParallel) as writer:
        written = 0
        while written < points:
            n = min(chunk, points - written)
            x = rng.uniform(0, cols * res, n)
            y = rng.uniform(0, rows * res, n)
            r = np.clip(rows - 1 - (y / res).astype(np.int64), 0, rows - 1)
            c = np.clip((x / res).astype(np.int64), 0, cols - 1)
            kind = city.kind[r, c]
            dry = kind != 3
            x, y, r, c, kind = x[dry], y[dry], r[dry], c[dry], kind[dry]
            z = city.surface_m[r, c].astype(np.float64) + rng.normal(0, 0.03, x.size)
            classes = np.full(x.size, GROUND_CLASS, np.uint8)
            classes[kind == 1] = BUILDING_CLASS
            tree = kind == 2
            through = tree & (rng.random(x.size) < 1 / 3)
            classes[tree & ~through] = VEGETATION_CLASS
            z[through] = city.ground_m[r[through], c[through]] + rng.normal(0, 0.03,
                                                                            int(through.sum()))
            noise = rng.random(x.size) < 0.002
            z[noise] += np.where(rng.random(int(noise.sum())) < 0.5,
                                 -rng.uniform(5, 30, int(noise.sum())),
                                 rng.uniform(50, 200, int(noise.sum())))
            classes[noise] = NOISE_CLASS
            record = laspy.ScaleAwarePointRecord.zeros(x.size, header=header)
            record.x, record.y, record.z = x + west, y + south, z
            record.classification = classes
            writer.write_points(record)
            written += x.size  # water drew none: the next chunk makes up for it
