#!/usr/bin/env python3
"""Real-map benchmark (issue 20 item 8): survey files to a planned path, one table.

Cases, each timed in a fresh child process (its peak RSS is its own: ru_maxrss from wait4):
- city raster: a seeded 4000 x 4000 float32 GeoTIFF at 0.5 m in RD New (EPSG:28992), a
  2 km x 2 km dense old town (bench/geo_city.py: streets 6-15 m on an irregular grid,
  courtyards, houses 8-40 m, 5-6 m alleys, trees, a canal of no data, a gentle slope):
  load + map (`load_world`) <= 5 s, plan a ~1.5 km route between two street crossings
  (`plan_path`, as `gcs-planner plan` calls it) <= 5 s, peak RSS <= 2 GB.
- city raster, street level: the same file and route under map.ceiling_m 12 m (10 m
  flyable, below every house): the route must thread streets, alleys and trees, as over
  real dense surfaces; plan <= 5 s and the ratio below.
- city LAZ: a seeded 10 M-point LAZ of the same kind of city (1 km x 1 km, 10 points/m²:
  roofs class 6, trees class 5, ground class 2, 0.2 % noise class 7, none on water) to the
  0.5 m grid (`load_world`) <= 10 s.
- Helsinki (missions/helsinki.yaml, OpenStreetMap): load <= 2 s; and its plan.
- Delft (missions/delft.yaml, AHN3 lidar): load and plan.
- length ratio: ours / a near-optimal reference on the same World (bench/hard_maps_bench.py's
  Lazy Theta* on voxels of the inflated map, string-pulled, tightened by the local search):
  target <= 1.03. The reference's voxels stop above the tallest matter there (no shortest
  path climbs higher) and may number REFERENCE_VOXELS; where the map needs coarser voxels
  than its cells the row says at what size. The city's full routes need 2 m voxels (they
  miss the 5-6 m alleys, which leave 1-2 m free), so "crop" rows add routes between open
  ground near opposite corners of crops along our route (300 m; 600 m at street level),
  where the reference runs at the map's 0.5 m: the dense-city ratio that means something.

Timings are wall seconds inside the child (the interpreter's start and imports apart, shown
as "import s"); a warm-up child plans Delft first, so numba's caches are compiled. Run under
`flock /tmp/heavy.lock` on a shared machine: timings beside other jobs are wrong.

    python bench/geo_bench.py [--quick] [--keep DIR] [--no-reference]

--quick: a 1000 x 1000 raster city (500 m, a ~350 m route), a 600 x 600 cell 1 M-point LAZ,
one crop per city case: under a minute; its targets are the full run's (smaller inputs pass
them more easily). Exit 1 when a target fails.

Timings here vary by up to 1.5 s a case: this VM's first touch of fresh huge pages costs
6-270 ms per 64 MB array (NUMPY_MADVISE_HUGEPAGE=0 steadies it at ~45 ms).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

CRS = "EPSG:28992"  # RD New: the Netherlands' grid, as AHN's surface models come
WEST, SOUTH = 84000.0, 445000.0  # the city's south-west corner in RD New (Delft's area)
RESOLUTION_M = 0.5
FLIGHT_HEIGHT_M = 10.0  # start and goal above the street: lower than most roofs
STREET_CEILING_M = 12.0
"""The street-level case's map.ceiling_m: 10 m flyable, below every house (8 m + 2 m
clearance): the route threads streets, alleys and the gaps between trees."""
STREET_HEIGHT_M = 6.0
REFERENCE_VOXELS = 40_000_000
"""The reference's voxel budget here (hard_maps_bench: 12 M): ~700 MB of search arrays."""
CROP_M = {"city raster": 300.0, "city raster, street level": 600.0}
"""Side of the city crops whose reference runs at the map's own cells (a thin flyable band
leaves room for more cells)."""
LOAD_TARGET_S, PLAN_TARGET_S, RSS_TARGET_MB = 5.0, 5.0, 2048.0
LAZ_TARGET_S, HELSINKI_TARGET_S, RATIO_TARGET = 10.0, 2.0, 1.03


@dataclass(frozen=True)
class Sizes:
    city_cells: int
    route_m: float
    laz_cells: int
    laz_points: int
    crops: int


FULL = Sizes(city_cells=4000, route_m=1500.0, laz_cells=2000, laz_points=10_000_000, crops=3)
QUICK = Sizes(city_cells=1000, route_m=350.0, laz_cells=600, laz_points=1_000_000, crops=1)


@dataclass
class Row:
    case: str
    cells: int = 0
    import_s: float = math.nan
    load_s: float = math.nan
    plan_s: float = math.nan
    length_m: float = math.nan
    reference_m: float = math.nan
    reference_note: str = ""
    clearance_m: float = math.nan
    rss_mb: float = math.nan
    targets: dict[str, float] = field(default_factory=dict)
    error: str = ""

    @property
    def ratio(self) -> float:
        return self.length_m / self.reference_m

    def checks(self) -> list[tuple[str, bool]]:
        """(what, passed) for each of this row's targets."""
        values = {"load": self.load_s, "plan": self.plan_s, "rss": self.rss_mb,
                  "ratio": self.ratio}
        return [(f"{key} <= {limit:g}", bool(values[key] <= limit))
                for key, limit in self.targets.items()]


# -- inputs ------------------------------------------------------------------------------------

def geo_point(x_m: float, y_m: float, height_m: float) -> dict[str, float]:
    """A mission point from city metres (east, north of its south-west corner)."""
    from pyproj import Transformer

    lon, lat = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True).transform(WEST + x_m,
                                                                                SOUTH + y_m)
    return {"lat_deg": round(float(lat), 9), "lon_deg": round(float(lon), 9),
            "height_m": height_m}


def route_between(junctions: np.ndarray, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The two main-street crossings whose distance is nearest length_m."""
    a, b = min(combinations(range(len(junctions)), 2),
               key=lambda p: abs(math.dist(junctions[p[0]], junctions[p[1]]) - length_m))
    return junctions[a], junctions[b]


def write_mission(path: Path, name: str, source: str, start: dict, goal: dict,
                  ceiling_m: float = 120.0) -> Path:
    """A real-map mission (missions/delft.yaml's form) over a survey file beside it."""
    path.write_text(
        f"name: {name}\nmap:\n  source: {source}\n  resolution_m: {RESOLUTION_M}\n"
        f"  ceiling_m: {ceiling_m:g}\nvehicle:\n  clearance_m: 2.0\n"
        f"start: {json.dumps(start)}\ngoal: {json.dumps(goal)}\n")
    return path


def write_inputs(folder: Path, sizes: Sizes) -> dict[str, Path]:
    """The synthetic survey files and their missions; {case: mission file}."""
    from geo_city import make_city, write_point_cloud, write_surface_tiff

    clock = time.perf_counter()
    city = make_city(sizes.city_cells, RESOLUTION_M, seed=0)
    write_surface_tiff(city, folder / "city.tif", CRS, WEST, SOUTH)
    a, b = route_between(city.junctions_m, sizes.route_m)
    missions = {"city raster": write_mission(
        folder / "city.yaml", "city", "city.tif", geo_point(*a, FLIGHT_HEIGHT_M),
        geo_point(*b, FLIGHT_HEIGHT_M))}
    missions["city raster, street level"] = write_mission(
        folder / "street.yaml", "city-street", "city.tif", geo_point(*a, STREET_HEIGHT_M),
        geo_point(*b, STREET_HEIGHT_M), ceiling_m=STREET_CEILING_M)
    del city
    laz_city = make_city(sizes.laz_cells, RESOLUTION_M, seed=1)
    write_point_cloud(laz_city, folder / "city.laz", sizes.laz_points, CRS, WEST, SOUTH, seed=1)
    a, b = route_between(laz_city.junctions_m, 0.7 * sizes.laz_cells * RESOLUTION_M)
    missions["city LAZ"] = write_mission(folder / "laz.yaml", "city-laz", "city.laz",
                                         geo_point(*a, FLIGHT_HEIGHT_M),
                                         geo_point(*b, FLIGHT_HEIGHT_M))
    print(f"inputs written in {time.perf_counter() - clock:.1f} s: "
          + ", ".join(f"{p.name} {p.stat().st_size / 2**20:.0f} MB"
                      for p in (folder / "city.tif", folder / "city.laz")),
          file=sys.stderr, flush=True)
    return missions


# -- children ----------------------------------------------------------------------------------

def child_case(mission_file: str, plan: bool, path_out: str) -> dict:
    """Load (and plan): what `gcs-planner plan` does, timed; the path saved for the reference."""
    clock = time.perf_counter()
    from gcs_planner.mission import load_mission
    from gcs_planner.plan.pipeline import plan_path
    from gcs_planner.plan.world import check_mission, load_world

    imported = time.perf_counter()
    world = load_world(load_mission(mission_file))
    check_mission(world)
    loaded = time.perf_counter()
    out = {"import_s": imported - clock, "load_s": loaded - imported,
           "cells": int(world.height_map.heights.size)}
    if plan:
        m = world.mission
        result = plan_path(world, np.asarray(m.start), np.asarray(m.goal), seed=0)
        out.update(plan_s=time.perf_counter() - loaded, length_m=result.length_m,
                   clearance_m=result.min_clearance_m)
        np.save(path_out, result.waypoints)
    return out


def crop_world(world, x0: float, y0: float, side_m: float):
    """The World of a square of the map (its south-west corner at x0, y0 map metres): the same
    heights, ceiling and clearance; map metres shift by (x0, y0). And its ground (map z)."""
    from gcs_planner.core.heightmap import HeightMap
    from gcs_planner.plan.world import World

    hm = world.height_map
    res = hm.resolution_m
    c0, c1 = int(round(x0 / res)), int(round((x0 + side_m) / res)) + 1
    north0 = int(round(y0 / res))
    r1 = hm.rows - north0
    r0 = r1 - (int(round(side_m / res)) + 1)
    heights = hm.heights[r0:r1, c0:c1].copy()
    ceiling = None if hm.ceiling is None else np.asarray(hm.ceiling)[r0:r1, c0:c1].copy()
    ceiling_m = float(ceiling.max()) if ceiling is not None else hm.ceiling_m
    ground = world.place.ground_m[r0:r1, c0:c1] - np.float32(world.place.datum_m)
    # The crop's own floor: on a slope the map's lowest ground is far below it (empty voxels).
    cropped = HeightMap(heights, res, ceiling_m, ceiling=ceiling, floor_m=float(ground.min()))
    return World(world.mission, cropped,
                 cropped.inflated(world.mission.vehicle.clearance_m)), ground


def voxel_top(world, start: np.ndarray, goal: np.ndarray) -> float:
    """Above this no shortest path climbs: the tallest matter's inflated top, or the ends."""
    return float(max(np.max(world.free.heights) + 2 * world.height_map.resolution_m,
                     start[2], goal[2])) + 2.0


def child_reference(mission_file: str, path_file: str, crops: int, crop_m: float) -> dict:
    """The reference on the case's World; then routes on CROP_M crops (ours and the reference
    on the same cropped World)."""
    from hard_maps_bench import reference_factor, reference_path

    from gcs_planner.core.shortcut import path_length
    from gcs_planner.errors import GcsPlannerError
    from gcs_planner.mission import load_mission
    from gcs_planner.plan.pipeline import plan_path
    from gcs_planner.plan.world import load_world

    world = load_world(load_mission(mission_file))
    m = world.mission
    start, goal = np.asarray(m.start), np.asarray(m.goal)
    top = voxel_top(world, start, goal)
    factor = reference_factor(world, REFERENCE_VOXELS, top)
    clock = time.perf_counter()
    reference = reference_path(world, start, goal, REFERENCE_VOXELS, top)
    out: dict = {"reference_m": path_length(reference) if reference is not None else math.nan,
                 "factor": factor, "voxel_m": factor * world.height_map.resolution_m,
                 "reference_s": time.perf_counter() - clock, "crops": []}
    print(f"  reference {out['reference_m']:.1f} m at {out['voxel_m']:g} m voxels in "
          f"{out['reference_s']:.1f} s", file=sys.stderr, flush=True)
    ours = np.load(path_file) if Path(path_file).is_file() else None
    if crops == 0 or ours is None:
        return out
    # Crops centred on points along our route (the dense blocks it threads), each flown
    # corner to corner between free cells 10 m above their ground.
    rng = np.random.default_rng(7)
    crop_m = min(crop_m, 0.6 * min(world.height_map.x_max, world.height_map.y_max))  # --quick
    along = np.cumsum(np.r_[0.0, np.linalg.norm(np.diff(ours, axis=0), axis=1)])
    for k in range(crops):
        centre = ours[np.searchsorted(along, along[-1] * (k + 1) / (crops + 1))]
        x0 = float(np.clip(centre[0] - crop_m / 2, 0, world.height_map.x_max - crop_m))
        y0 = float(np.clip(centre[1] - crop_m / 2, 0, world.height_map.y_max - crop_m))
        crop, ground = crop_world(world, x0, y0, crop_m)
        ends = street_ends(crop, ground, min(FLIGHT_HEIGHT_M, m.map.ceiling_m / 2), rng)
        if ends is None:
            continue
        a, b = ends
        row = {"x0": x0, "y0": y0, "side_m": crop_m, "cells": int(crop.height_map.heights.size)}
        clock = time.perf_counter()
        try:
            result = plan_path(crop, a, b, seed=0)
            row.update(length_m=result.length_m, clearance_m=result.min_clearance_m,
                       plan_s=time.perf_counter() - clock)
        except GcsPlannerError as exc:
            row.update(error=f"exit {exc.exit_code}")
        top = voxel_top(crop, a, b)
        row["factor"] = reference_factor(crop, REFERENCE_VOXELS, top)
        ref = reference_path(crop, a, b, REFERENCE_VOXELS, top)
        row["reference_m"] = path_length(ref) if ref is not None else math.nan
        print(f"  crop {k}: ours {row.get('length_m', math.nan):.1f} ref "
              f"{row['reference_m']:.1f} (x{row['factor']})", file=sys.stderr, flush=True)
        out["crops"].append(row)
    return out


def street_ends(crop, ground: np.ndarray, height_m: float,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
    """Two points height_m above open ground (a street, a courtyard) near opposite
    corners of a crop, free with the clearance and with a clear column under them."""
    from gcs_planner.plan.world import column_clear

    hm, free = crop.height_map, crop.free
    side = hm.x_max
    found = []
    for corner in (np.array([0.12, 0.12]), np.array([0.88, 0.88])):
        for _ in range(4000):
            xy = (corner + rng.uniform(-0.1, 0.1, 2)) * side
            row, col = hm.cell_of(xy)
            matter = float(hm.heights[row, col])
            p = np.array([xy[0], xy[1], matter + height_m])
            if matter <= float(ground[row, col]) + 0.3 and free.points_free(p[None])[0] \
                    and column_clear(crop, xy):
                found.append(p)
                break
        else:
            return None
    return found[0], found[1]


# -- the parent --------------------------------------------------------------------------------

def run_child(args: list[str]) -> tuple[dict, float]:
    """(the child's JSON, its peak RSS in MB) of `python geo_bench.py --child ...`."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--child", *args],
                             cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    stdout = child.stdout.read() if child.stdout else ""
    _, status, usage = os.wait4(child.pid, 0)
    code = os.waitstatus_to_exitcode(status)
    if code:
        return {"error": f"child exit {code}"}, math.nan
    return json.loads(stdout.strip().splitlines()[-1]), usage.ru_maxrss / 1024.0  # KiB


def measure(case: str, mission: Path, plan: bool, targets: dict[str, float], folder: Path,
            crops: int, reference: bool) -> list[Row]:
    print(f"{case} ...", file=sys.stderr, flush=True)
    path_file = folder / f"{mission.stem}_path.npy"
    data, rss = run_child(["case", str(mission), "plan" if plan else "load", str(path_file)])
    row = Row(case, targets=targets, rss_mb=rss, error=data.pop("error", ""))
    for key, value in data.items():
        setattr(row, key, value)
    rows = [row]
    if not (plan and reference and not row.error):
        row.targets.pop("ratio", None)
        return rows
    crop_m = CROP_M.get(case, 300.0)
    ref, _ = run_child(["reference", str(mission), str(path_file), str(crops), str(crop_m)])
    row.reference_m = ref.get("reference_m", math.nan)
    if ref.get("factor", 1) > 1:
        row.reference_note = f"voxels {ref['voxel_m']:g} m"
    for k, crop in enumerate(ref.get("crops", [])):
        rows.append(Row(f"{case} crop {k + 1} ({crop['side_m']:g} m at {crop['x0']:.0f}, "
                        f"{crop['y0']:.0f})", cells=crop["cells"],
                        plan_s=crop.get("plan_s", math.nan),
                        length_m=crop.get("length_m", math.nan),
                        reference_m=crop["reference_m"], clearance_m=crop.get("clearance_m",
                                                                              math.nan),
                        reference_note="" if crop["factor"] == 1 else
                        f"voxels x{crop['factor']}",
                        targets={"ratio": RATIO_TARGET}, error=crop.get("error", "")))
    return rows


def cell(value: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(value) else f"{value:.{digits}f}"


def print_table(rows: list[Row]) -> bool:
    print("| case | cells | import s | load s | plan s | length m | reference m | ratio | "
          "min clearance m | peak RSS MB | target | pass |")
    print("|" + "---|" * 12)
    passed = True
    for r in rows:
        checks = r.checks()
        ok = not r.error and all(good for _, good in checks)
        passed &= ok
        ratio = cell(r.ratio, 4) if math.isfinite(r.ratio) else "–"
        reference = cell(r.reference_m, 1) + (f" ({r.reference_note})" if r.reference_note
                                               else "")
        verdict = "pass" if ok else "FAIL: " + (r.error or ", ".join(
            what for what, good in checks if not good))
        print(f"| {r.case} | {r.cells / 1e6:.2f} M | {cell(r.import_s)} | {cell(r.load_s)} | "
              f"{cell(r.plan_s)} | {cell(r.length_m, 1)} | {reference} | {ratio} | "
              f"{cell(r.clearance_m)} | {cell(r.rss_mb, 0)} | "
              f"{'; '.join(what for what, _ in checks) or '–'} | {verdict} |", flush=True)
    return passed


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        kind, *rest = sys.argv[2:]
        if kind == "case":
            out = child_case(rest[0], rest[1] == "plan", rest[2])
        else:
            out = child_reference(rest[0], rest[1], int(rest[2]), float(rest[3]))
        print(json.dumps(out))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller inputs: under a minute")
    parser.add_argument("--keep", type=Path, help="write the inputs here and keep them")
    parser.add_argument("--no-reference", action="store_true", help="skip the length ratios")
    args = parser.parse_args()
    sizes = QUICK if args.quick else FULL
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        missions = write_inputs(folder, sizes)
        delft, helsinki = REPO / "missions" / "delft.yaml", REPO / "missions" / "helsinki.yaml"
        run_child(["case", str(delft), "plan", str(folder / "warmup.npy")])  # numba's caches
        reference = not args.no_reference
        ratio = {"ratio": RATIO_TARGET}
        rows = measure("city raster", missions["city raster"], True,
                       {"load": LOAD_TARGET_S, "plan": PLAN_TARGET_S, "rss": RSS_TARGET_MB,
                        **ratio}, folder, sizes.crops, reference)
        rows += measure("city raster, street level", missions["city raster, street level"],
                        True, {"plan": PLAN_TARGET_S, **ratio}, folder, sizes.crops, reference)
        rows += measure("city LAZ", missions["city LAZ"], False, {"load": LAZ_TARGET_S}, folder,
                        0, False)
        rows += measure("Helsinki (OSM)", helsinki, True, {"load": HELSINKI_TARGET_S, **ratio},
                        folder, 0, reference)
        rows += measure("Delft (AHN3 LAZ)", delft, True, dict(ratio), folder, 0, reference)
    sizes_note = (f"city raster {sizes.city_cells} x {sizes.city_cells} at {RESOLUTION_M:g} m, "
                  f"route ~{sizes.route_m:g} m; LAZ {sizes.laz_points / 1e6:g} M points")
    print(f"\ngeo_bench{' --quick' if args.quick else ''}: {sizes_note}\n")
    passed = print_table(rows)
    print(f"\nMachine load (1 min average, {os.cpu_count()} cores): {load_before:.1f} at the "
          f"start, {os.getloadavg()[0]:.1f} at the end.")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
