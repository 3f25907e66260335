#!/usr/bin/env python3
"""Planner benchmark (issue 3): every mission in missions/ x N seeds, plus a 4000 x 4000 map.

Per mission: success, median end-to-end time (map loaded -> verified smoothed path) and per
stage, RRT* length, the no-GA baseline (shortcut of the RRT* path, then the same local
search), the chosen candidate and the final smoothed length, the ratio to a reference
shortest path computed here independently (Lazy Theta* on a voxel grid of the inflated
map, string-pulled, verified with segments_free), the least clearance (HeightMap.distance),
whether a seed repeats exactly, and peak memory (a fresh process per mission: max RSS and
tracemalloc's peak inside plan_path). Then OMPL's RRT*, Informed RRT*, BIT* and RRTConnect
(+ simplifyMax) on our exact segment check, compiled (bench/ompl_harness.py, the harness
bench/hard_maps_bench.py uses too), given our median wall time and 5 s. Then the 4000 x 4000
case, and the numba compile time of a first run.

    python bench/plan_bench.py [--seeds 5] [--ompl-runs 5] [--quick] [--no-ompl] [--no-big]

Targets: median end-to-end <= 1.0 s per env, <= 10 s at 4000 x 4000; final <= 1.05 x the
reference (median) and no longer than OMPL's best at the same wall time; 100 % success;
identical output per seed; peak memory < 500 MB on env1..env4.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from numba import njit

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from ompl_harness import OMPL_PLANNERS, Ompl  # noqa: E402

from gcs_planner.core.checker import segment_free  # noqa: E402
from gcs_planner.core.heightmap import HeightMap, heights_from_image  # noqa: E402
from gcs_planner.core.shortcut import local_search, path_length, shortcut  # noqa: E402
from gcs_planner.mission import Mission, load_mission  # noqa: E402
from gcs_planner.plan.pipeline import PlanResult, plan_path  # noqa: E402
from gcs_planner.plan.world import World, load_world  # noqa: E402

BIG_SIZE = 4000


# -- reference: Lazy Theta* on a voxel grid --------------------------------------------------

@njit(cache=True)
def _lazy_theta_star(h, top, res, lo, hi, free_vox, origin, cell, start_v, goal_v):
    nx, ny, nz = free_vox.shape
    g = np.full(nx * ny * nz, np.inf)
    parent = np.full(nx * ny * nz, -1, dtype=np.int64)
    closed = np.zeros(nx * ny * nz, dtype=np.bool_)
    s = (start_v[0] * ny + start_v[1]) * nz + start_v[2]
    t = (goal_v[0] * ny + goal_v[1]) * nz + goal_v[2]
    tx = origin[0] + goal_v[0] * cell[0]
    ty = origin[1] + goal_v[1] * cell[1]
    tz = origin[2] + goal_v[2] * cell[2]
    g[s] = 0.0
    parent[s] = s
    heap = [(0.0, s)]
    while len(heap) > 0:
        _, v = heapq.heappop(heap)
        if closed[v]:
            continue
        k, j, i = v % nz, (v // nz) % ny, v // (nz * ny)
        vx, vy, vz = origin[0] + i * cell[0], origin[1] + j * cell[1], origin[2] + k * cell[2]
        p = parent[v]
        pk, pj, pi = p % nz, (p // nz) % ny, p // (nz * ny)
        px, py, pz = origin[0] + pi * cell[0], origin[1] + pj * cell[1], origin[2] + pk * cell[2]
        if p != v and not segment_free(h, top, res, lo, hi, px, py, pz, vx, vy, vz):
            # Lazy Theta*: no line of sight to the parent; take the best closed neighbour.
            best, best_w = np.inf, -1
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    for dk in range(-1, 2):
                        a, b, c = i + di, j + dj, k + dk
                        if (di == 0 and dj == 0 and dk == 0) or a < 0 or b < 0 or c < 0 \
                                or a >= nx or b >= ny or c >= nz:
                            continue
                        w = (a * ny + b) * nz + c
                        if not closed[w]:
                            continue
                        d = g[w] + math.sqrt((di * cell[0]) ** 2 + (dj * cell[1]) ** 2
                                             + (dk * cell[2]) ** 2)
                        wx, wy = origin[0] + a * cell[0], origin[1] + b * cell[1]
                        wz = origin[2] + c * cell[2]
                        if d < best and segment_free(h, top, res, lo, hi, wx, wy, wz, vx, vy, vz):
                            best, best_w = d, w
            if best_w < 0:
                continue
            parent[v], g[v] = best_w, best
            p = best_w
            pk, pj, pi = p % nz, (p // nz) % ny, p // (nz * ny)
            px, py = origin[0] + pi * cell[0], origin[1] + pj * cell[1]
            pz = origin[2] + pk * cell[2]
        closed[v] = True
        if v == t:
            break
        for di in range(-1, 2):
            for dj in range(-1, 2):
                for dk in range(-1, 2):
                    a, b, c = i + di, j + dj, k + dk
                    if (di == 0 and dj == 0 and dk == 0) or a < 0 or b < 0 or c < 0 \
                            or a >= nx or b >= ny or c >= nz or not free_vox[a, b, c]:
                        continue
                    w = (a * ny + b) * nz + c
                    if closed[w]:
                        continue
                    wx = origin[0] + a * cell[0]
                    wy = origin[1] + b * cell[1]
                    wz = origin[2] + c * cell[2]
                    if not segment_free(h, top, res, lo, hi, vx, vy, vz, wx, wy, wz):
                        continue
                    d = g[p] + math.sqrt((px - wx) ** 2 + (py - wy) ** 2 + (pz - wz) ** 2)
                    if d < g[w]:
                        g[w], parent[w] = d, p
                        heuristic = math.sqrt((tx - wx) ** 2 + (ty - wy) ** 2 + (tz - wz) ** 2)
                        heapq.heappush(heap, (d + heuristic, w))
    if not closed[t]:
        return np.zeros((0, 3))
    chain = [t]
    while chain[-1] != s:
        chain.append(parent[chain[-1]])
    out = np.empty((len(chain), 3))
    for q in range(len(chain)):
        v = chain[len(chain) - 1 - q]
        out[q, 0] = origin[0] + (v // (nz * ny)) * cell[0]
        out[q, 1] = origin[1] + ((v // nz) % ny) * cell[1]
        out[q, 2] = origin[2] + (v % nz) * cell[2]
    return out


def reference_path(world: World, start, goal, cell_xy: float, cell_z: float) -> np.ndarray | None:
    """Any-angle shortest path on voxels (centres free in world.free), joined to the exact
    start and goal, string-pulled (greedy farthest visible vertex) and verified."""
    free = world.free
    origin = np.array([free.lo[0], free.lo[1], free.lo[2] + 1e-6])
    cell = np.array([cell_xy, cell_xy, cell_z])
    shape = np.floor((free.hi - origin) / cell).astype(int) + 1
    axes = [origin[d] + np.arange(shape[d]) * cell[d] for d in range(3)]
    xy = np.stack(np.meshgrid(axes[0], axes[1], indexing="ij"), axis=-1).reshape(-1, 2)
    top = free.height_at(xy).reshape(shape[0], shape[1])
    free_vox = axes[2][None, None, :] > top[:, :, None]
    heights = np.ascontiguousarray(free.heights[::-1])

    def visible_voxel(p: np.ndarray) -> np.ndarray:
        near = np.round((p - origin) / cell).astype(int)
        for reach in range(4):
            options = []
            for off in np.ndindex(2 * reach + 1, 2 * reach + 1, 2 * reach + 1):
                v = near + np.array(off) - reach
                if np.any(v < 0) or np.any(v >= shape) or not free_vox[tuple(v)]:
                    continue
                centre = origin + v * cell
                if free.segments_free(p[None], centre[None])[0]:
                    options.append((float(np.linalg.norm(centre - p)), tuple(v)))
            if options:
                return np.array(min(options)[1])
        raise ValueError("no voxel centre in sight of an endpoint")

    start, goal = np.asarray(start, float), np.asarray(goal, float)
    voxels = _lazy_theta_star(heights, free.checker_arrays[1], free.resolution_m, free.lo,
                              free.hi, free_vox, origin,
                              cell, visible_voxel(start), visible_voxel(goal))
    if len(voxels) == 0:
        return None
    path = shortcut(np.vstack([start, voxels, goal]), free)
    assert free.path_free(path), "reference path failed verification"
    return path


# -- our planner ------------------------------------------------------------------------------

def run_ours(world: World, start, goal, seed: int) -> tuple[PlanResult, dict]:
    result = plan_path(world, start, goal, seed=seed)
    # The no-GA baseline: the same RRT* path, shortcut, then the same local search.
    space = world.free if result.planning_clearance_m == world.free.clearance_m else \
        world.height_map.inflate(result.planning_clearance_m)
    cut = shortcut(result.rrt.path, space)
    no_ga = local_search(cut, space, world.mission.ga.local_search_iterations)
    return result, {"shortcut": path_length(cut), "no_ga": path_length(no_ga)}


def synthetic_world(size: int) -> tuple[World, np.ndarray, np.ndarray]:
    """map_bench's street-grid city, 1 m cells, corner to corner at 10 m."""
    sys.path.insert(0, str(Path(__file__).parent))
    from map_bench import synthetic_city

    height_map = HeightMap(heights_from_image(synthetic_city(size), 60.0), 1.0, 120.0)
    mission = Mission.model_validate({"name": f"synthetic {size}x{size}",
                                      "map": {"image": "synthetic.png"},
                                      "start": [60.0, 39.5, 10.0],
                                      "goal": [size - 40.0, size - 60.5, 10.0]})
    world = World(mission, height_map, height_map.inflate(mission.vehicle.clearance_m))
    return world, np.array(mission.start), np.array(mission.goal)


# -- child processes: memory and first-run compile time --------------------------------------

def child_memory(mission_path: str) -> None:
    world = load_world(load_mission(mission_path))
    m = world.mission
    plan_path(world, np.array(m.start), np.array(m.goal), seed=0)  # compile / load caches
    tracemalloc.start()
    plan_path(world, np.array(m.start), np.array(m.goal), seed=1)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"traced_mb": peak / 2**20, "max_rss_mb": rss}))


def child_first_run(mission_path: str) -> None:
    clock = time.perf_counter()
    world = load_world(load_mission(mission_path))
    m = world.mission
    loaded = time.perf_counter()
    plan_path(world, np.array(m.start), np.array(m.goal), seed=0)
    first = time.perf_counter()
    plan_path(world, np.array(m.start), np.array(m.goal), seed=0)
    second = time.perf_counter()
    print(json.dumps({"first_s": first - loaded, "second_s": second - first,
                      "load_s": loaded - clock}))


def _child(flag: str, mission: Path, env: dict | None = None) -> dict:
    out = subprocess.run([sys.executable, __file__, flag, str(mission)], capture_output=True,
                         text=True, timeout=900, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- the table --------------------------------------------------------------------------------

def _median(values) -> float:
    return float(np.median(values)) if len(values) else math.nan


def bench_world(name: str, world: World, start, goal, seeds: int, cell: tuple[float, float],
                ompl_runs: int, ompl_long_s: float) -> dict:
    clock = time.perf_counter()
    reference = reference_path(world, start, goal, *cell)
    ref_s = time.perf_counter() - clock
    ref_len = path_length(reference) if reference is not None else math.nan
    runs, extras = [], []
    for seed in range(seeds):
        try:
            result, extra = run_ours(world, start, goal, seed)
        except Exception as exc:  # a failure is a row entry, not a crash
            print(f"  {name} seed {seed}: FAILED: {exc}", file=sys.stderr)
            continue
        runs.append(result)
        extras.append(extra)
    repeat = plan_path(world, start, goal, seed=0)
    identical = bool(runs) and np.array_equal(repeat.waypoints, runs[0].waypoints)
    row = {
        "name": name, "success": f"{len(runs)}/{seeds}", "ref_len": ref_len, "ref_s": ref_s,
        "total": _median([r.timings_s["total"] for r in runs]),
        "total_max": max((r.timings_s["total"] for r in runs), default=math.nan),
        "stages": {k: _median([r.timings_s[k] for r in runs])
                   for k in ("guidance", "rrt", "ga", "local_search", "smoothing", "verify",
                             "timing")},
        "rrt_len": _median([r.rrt.length_m for r in runs]),
        "shortcut_len": _median([e["shortcut"] for e in extras]),
        "no_ga_len": _median([e["no_ga"] for e in extras]),
        "chosen_len": _median([r.chosen_candidate.length_m for r in runs]),
        "final_len": _median([r.length_m for r in runs]),
        "ratio": _median([r.length_m / ref_len for r in runs]),
        "ratio_max": max((r.length_m / ref_len for r in runs), default=math.nan),
        "clearance": min((r.min_clearance_m for r in runs), default=math.nan),
        "identical": identical,
        "budget_hit": sum(r.rrt.stats.budget_hit for r in runs),
        "ompl": {},
    }
    if ompl_runs:
        ompl = Ompl(world)
        for planner in OMPL_PLANNERS:
            for label, seconds in (("same", row["total"]), ("long", ompl_long_s)):
                lengths = [ompl.solve(planner, start, goal, seconds) for _ in range(ompl_runs)]
                ok = [v for v in lengths if np.isfinite(v)]
                row["ompl"][(planner, label)] = (_median(ok) if ok else math.inf,
                                                 f"{len(ok)}/{ompl_runs}", seconds)
    return row


def print_tables(rows: list[dict], first_run: dict | None, long_s: float) -> None:
    print("\n## Our planner (median over seeds; lengths in m, times in s)\n")
    print("| map | success | end-to-end (max) | guidance | rrt | ga | local | smooth | verify "
          "| timing "
          "| RRT* | shortcut | shortcut+local (no GA) | GA chosen | final | reference | "
          "final/ref (max) | min clearance | same seed same path |")
    print("|" + "---|" * 20)
    for r in rows:
        s = r["stages"]
        print(f"| {r['name']} | {r['success']} | {r['total']:.3f} ({r['total_max']:.3f}) | "
              + " | ".join(f"{s[k]:.3f}" for k in ("guidance", "rrt", "ga", "local_search",
                                                      "smoothing", "verify", "timing"))
              + f" | {r['rrt_len']:.1f} | "
              f"{r['shortcut_len']:.1f} | {r['no_ga_len']:.1f} | {r['chosen_len']:.1f} | "
              f"{r['final_len']:.1f} | {r['ref_len']:.1f} | "
              f"{r['ratio']:.4f} ({r['ratio_max']:.4f}) | "
              f"{r['clearance']:.3f} | {'yes' if r['identical'] else 'NO'} |")
    if any(r["ompl"] for r in rows):
        print("\n## OMPL on the same validity checker (median length over runs, m)\n")
        print("| map | ours final | "
              + " | ".join(f"{p} @ ours | {p} @ {long_s:g} s" for p in OMPL_PLANNERS)
              + " | ours <= best OMPL @ same time |")
        print("|" + "---|" * (3 + 2 * len(OMPL_PLANNERS)))
        for r in rows:
            if not r["ompl"]:
                continue
            cells = []
            for p in OMPL_PLANNERS:
                for label in ("same", "long"):
                    length, ok, _ = r["ompl"][(p, label)]
                    cells.append(f"{length:.1f} ({ok})")
            best_same = min(r["ompl"][(p, "same")][0] for p in OMPL_PLANNERS)
            print(f"| {r['name']} | {r['final_len']:.1f} | " + " | ".join(cells)
                  + f" | {'yes' if r['final_len'] <= best_same else 'NO'} |")
    memory = [r for r in rows if "memory" in r]
    if memory:
        print("\n## Peak memory (fresh process per mission: load, plan twice)\n")
        print("| map | max RSS (MB) | tracemalloc peak in plan_path (MB) |")
        print("|---|---|---|")
        for r in memory:
            print(f"| {r['name']} | {r['memory']['max_rss_mb']:.0f} "
                  f"| {r['memory']['traced_mb']:.1f} |")
    print("\nReference: Lazy Theta* on voxels of the inflated map, string-pulled, verified; "
          + ", ".join(f"{r['name']} {r['ref_s']:.1f} s" for r in rows) + ".")
    hits = sum(r["budget_hit"] for r in rows)
    print(f"RRT* time budget hit in {hits} run(s) (a hit would break seed determinism).")
    if first_run:
        cold, warm = first_run["cold"], first_run["warm"]
        print(f"First run in a fresh process with an empty numba cache: {cold['first_s']:.1f} s "
              f"(compiles every kernel; the next call takes {cold['second_s']:.2f} s); "
              f"with the cache on disk: {warm['first_s']:.2f} s.")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--ompl-runs", type=int, default=5, help="OMPL runs per planner and budget")
    parser.add_argument("--ompl-long-s", type=float, default=5.0)
    parser.add_argument("--quick", action="store_true", help="3 seeds, 2 OMPL runs, no big map")
    parser.add_argument("--no-ompl", action="store_true")
    parser.add_argument("--no-big", action="store_true")
    parser.add_argument("--missions", nargs="*", type=Path,
                        default=sorted((REPO / "missions").glob("*.yaml")))
    parser.add_argument("--child-memory", help=argparse.SUPPRESS)
    parser.add_argument("--child-first-run", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child_memory:
        child_memory(args.child_memory)
        return 0
    if args.child_first_run:
        child_first_run(args.child_first_run)
        return 0
    if args.quick:
        args.seeds, args.ompl_runs, args.no_big = 3, 2, True
    ompl_runs = 0 if args.no_ompl else args.ompl_runs

    with tempfile.TemporaryDirectory() as cache:
        cold = _child("--child-first-run", args.missions[0],
                      {**os.environ, "NUMBA_CACHE_DIR": cache})
    first_run = {"cold": cold, "warm": _child("--child-first-run", args.missions[0])}

    rows = []
    for mission_path in args.missions:
        world = load_world(load_mission(mission_path))
        m = world.mission
        print(f"{m.name} ...", file=sys.stderr, flush=True)
        plan_path(world, np.array(m.start), np.array(m.goal), seed=0)  # load numba caches
        row = bench_world(m.name, world, np.array(m.start), np.array(m.goal), args.seeds,
                          (2.0, 2.0), ompl_runs, args.ompl_long_s)
        row["memory"] = _child("--child-memory", mission_path)
        rows.append(row)
    if not args.no_big:
        print(f"synthetic {BIG_SIZE} ...", file=sys.stderr, flush=True)
        world, start, goal = synthetic_world(BIG_SIZE)
        rows.append(bench_world(world.mission.name, world, start, goal, args.seeds, (8.0, 4.0),
                                0, args.ompl_long_s))
    print_tables(rows, first_run, args.ompl_long_s)
    print(f"Machine load (1 min average, {os.cpu_count()} cores) at the end: "
          f"{os.getloadavg()[0]:.1f}.")
    sys.stdout.flush()
    # The OMPL bindings report their own objects as leaked at interpreter exit; nothing is
    # left to clean up, so skip the noisy teardown.
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
