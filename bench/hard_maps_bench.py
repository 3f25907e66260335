#!/usr/bin/env python3
"""Hard-map benchmark (issue 10): ours, OMPL and a near-optimal reference on seeded maps the
planner was not tuned on (bench/hard_maps.py), one table.

Per map: whether a path exists (the reference's voxel search finds one), our result (plan
length, or "unreachable" / "budget" with the exit code the CLI would give), the reference
length, ours / reference, OMPL's best of RRT*, Informed RRT*, BIT* and RRTConnect +
simplifyMax at our wall time and at 5 s, our wall time, and our candidates (length / climb
of each route class). Summary: success where a path exists, false "unreachable", ratio
median and max, ours <= OMPL at the same time; for the tuning seeds and the held-out seeds
apart (the planner's settings were chosen on env1-4 and seeds 0-11 at most; 12-23 were
never looked at before this table).

The reference: Lazy Theta* on voxels of the inflated map at map resolution (coarser only
where the voxel count would pass 12 M), joined to start and goal, string-pulled and then
tightened by the local search, every segment verified. It shares the exact segment check
with us, not the search.

OMPL's validity checker: a numba cfunc of our exact segment check called through ctypes
(bench/ompl_harness.py, shared with bench/plan_bench.py); the per-call cost of that
crossing is measured and printed under the table.

    python bench/hard_maps_bench.py [--seeds 0-23] [--ompl-long-s 5] [--no-ompl]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from hard_maps import hard_map  # noqa: E402
from ompl_harness import OMPL_PLANNERS, Ompl  # noqa: E402
from plan_bench import _lazy_theta_star  # noqa: E402

from gcs_planner.core.heightmap import HeightMap, heights_from_image  # noqa: E402
from gcs_planner.core.shortcut import local_search, path_length, shortcut  # noqa: E402
from gcs_planner.errors import GcsPlannerError  # noqa: E402
from gcs_planner.mission import Mission  # noqa: E402
from gcs_planner.plan.pipeline import plan_path  # noqa: E402
from gcs_planner.plan.world import World  # noqa: E402

TUNING_SEEDS = range(0, 12)
MAX_VOXELS = 12_000_000


def world_of(image: np.ndarray, data: dict) -> World:
    mission = Mission.model_validate(data)
    m = mission.map
    height_map = HeightMap(heights_from_image(image, m.max_height_m, m.invert),
                           m.resolution_m, m.ceiling_m)
    return World(mission, height_map, height_map.inflate(mission.vehicle.clearance_m))


# -- reference ---------------------------------------------------------------------------------

def reference_factor(world: World, max_voxels: int = MAX_VOXELS,
                     top_m: float | None = None) -> int:
    """Map cells per voxel side the reference runs at: the finest under max_voxels."""
    free = world.free
    return _voxel_grid(free.lo, free.hi if top_m is None else np.array([*free.hi[:2], top_m]),
                       free.resolution_m, max_voxels)[0]


def _voxel_grid(lo: np.ndarray, hi: np.ndarray, res: float,
                max_voxels: int) -> tuple[int, np.ndarray, np.ndarray]:
    span = hi - lo
    factor = 1
    while True:
        cell = np.array([res * factor, res * factor, max(2.0, res * factor)])
        shape = np.floor(span / cell).astype(int) + 1
        if np.prod(shape) <= max_voxels:
            return factor, cell, shape
        factor += 1


def reference_path(world: World, start: np.ndarray, goal: np.ndarray,
                   max_voxels: int = MAX_VOXELS, top_m: float | None = None) -> np.ndarray | None:
    """top_m: the voxels' top (default the flyable top): a shortest path never climbs past
    the tallest matter's clearance, so a big map's voxels may stop there."""
    free = world.free
    res = free.resolution_m
    hi = free.hi if top_m is None else np.array([free.hi[0], free.hi[1], min(top_m, free.hi[2])])
    _, cell, shape = _voxel_grid(free.lo, hi, res, max_voxels)
    origin = np.array([free.lo[0], free.lo[1], free.lo[2] + 1e-6])
    axes = [origin[d] + np.arange(shape[d]) * cell[d] for d in range(3)]
    xy = np.stack(np.meshgrid(axes[0], axes[1], indexing="ij"), axis=-1).reshape(-1, 2)
    top = free.height_at(xy).reshape(shape[0], shape[1])
    free_vox = axes[2][None, None, :] > top[:, :, None]
    heights = np.ascontiguousarray(free.heights[::-1])

    def nearest_visible(p: np.ndarray) -> np.ndarray | None:
        near = np.round((p - origin) / cell).astype(int)
        best = None
        for off in np.ndindex(5, 5, 5):
            v = near + np.array(off) - 2
            if np.any(v < 0) or np.any(v >= shape) or not free_vox[tuple(v)]:
                continue
            centre = origin + v * cell
            d = float(np.linalg.norm(centre - p))
            if (best is None or d < best[0]) and free.segments_free(p[None], centre[None])[0]:
                best = (d, v)
        return None if best is None else best[1]

    a, b = nearest_visible(start), nearest_visible(goal)
    if a is None or b is None:
        return None
    voxels = _lazy_theta_star(heights, free.checker_arrays[1], res, free.lo, free.hi, free_vox,
                              origin, cell, a, b)
    if len(voxels) == 0:
        return None
    path = shortcut(np.vstack([start, voxels, goal]), free)
    path = local_search(path, free, 300)
    assert free.path_free(path), "reference path failed verification"
    return path


# -- the table ---------------------------------------------------------------------------------

def run_map(seed: int, ompl_long_s: float, use_ompl: bool) -> dict:
    name, image, data, _ = hard_map(seed)
    world = world_of(image, data)
    start, goal = np.array(data["start"]), np.array(data["goal"])
    row = {"seed": seed, "name": name, "size": f"{image.shape[1]}x{image.shape[0]}",
           "res": data["map"]["resolution_m"]}
    clock = time.perf_counter()
    try:
        result = plan_path(world, start, goal, seed=0)
        row["ours"], row["exit"] = result.length_m, 0
        row["routes"] = " ".join(f"{c.length_m:.0f}/{c.climb_m:.0f}" for c in result.candidates)
        again = plan_path(world, start, goal, seed=0)
        row["repeat"] = bool(np.array_equal(again.waypoints, result.waypoints))
    except GcsPlannerError as exc:
        row["ours"], row["exit"], row["routes"], row["repeat"] = math.nan, exc.exit_code, "", True
    row["time"] = time.perf_counter() - clock if row["exit"] else result.timings_s["total"]
    clock = time.perf_counter()
    reference = reference_path(world, start, goal)
    row["ref_s"] = time.perf_counter() - clock
    row["exists"] = reference is not None
    row["ref"] = path_length(reference) if reference is not None else math.nan
    row["ompl_same"] = row["ompl_long"] = math.nan
    if use_ompl and row["exists"]:
        ompl = Ompl(world)
        row["call_us"] = ompl.checker.call_cost_us(world)
        same = max(row["time"], 0.05)
        row["ompl_same"] = min(ompl.solve(p, start, goal, same) for p in OMPL_PLANNERS)
        row["ompl_long"] = min(ompl.solve(p, start, goal, ompl_long_s) for p in OMPL_PLANNERS)
    return row


def summary(rows: list[dict], label: str) -> str:
    exists = [r for r in rows if r["exists"]]
    solved = [r for r in exists if r["exit"] == 0]
    false_unreachable = sum(r["exit"] == 3 for r in exists)
    wrong_path = sum(r["exit"] == 0 for r in rows if not r["exists"])
    ratios = [r["ours"] / r["ref"] for r in solved]
    beat = [r for r in solved if np.isfinite(r["ompl_same"])]
    ok_ompl = sum(r["ours"] <= r["ompl_same"] + 1e-6 for r in beat)
    small = [r["time"] for r in rows if int(r["size"].split("x")[0]) <= 800]
    return (f"{label}: success {len(solved)}/{len(exists)} where a path exists, "
            f"false unreachable {false_unreachable}, unreachable maps correctly refused "
            f"{sum(r['exit'] == 3 for r in rows if not r['exists'])}/"
            f"{sum(not r['exists'] for r in rows)} (a path on one: {wrong_path}); "
            f"ours/ref median {np.median(ratios):.4f} max {max(ratios):.4f}; "
            f"ours <= OMPL best at our time on {ok_ompl}/{len(beat)}; "
            f"median time on maps <= 800 px {np.median(small):.2f} s")


def parse_seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(v) for v in text.split(",")]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=parse_seeds, default=list(range(24)))
    parser.add_argument("--ompl-long-s", type=float, default=5.0)
    parser.add_argument("--no-ompl", action="store_true")
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    rows = []
    for seed in args.seeds:
        print(f"map {seed} ...", file=sys.stderr, flush=True)
        rows.append(run_map(seed, args.ompl_long_s, not args.no_ompl))
        r = rows[-1]
        print(f"  {r['name']}: ours {r['ours']:.1f} (exit {r['exit']}) ref {r['ref']:.1f} "
              f"ompl {r['ompl_same']:.1f}/{r['ompl_long']:.1f} {r['time']:.2f} s",
              file=sys.stderr, flush=True)
    print("\n| map | size, m/px | path exists | ours (m) | reference | ours/ref | OMPL best "
          f"@ our time | OMPL best @ {args.ompl_long_s:g} s | ours time (s) | same seed same path "
          "| candidates (length/climb m) |")
    print("|" + "---|" * 11)
    for r in rows:
        ours = f"{r['ours']:.1f}" if r["exit"] == 0 else {3: "unreachable (3)",
                                                          6: "budget (6)"}.get(r["exit"], "?")
        ratio = f"{r['ours'] / r['ref']:.4f}" if r["exit"] == 0 and r["exists"] else "–"
        print(f"| {r['name']}{'' if r['seed'] in TUNING_SEEDS else ' (held out)'} | "
              f"{r['size']}, {r['res']:g} | {'yes' if r['exists'] else 'no'} | {ours} | "
              f"{r['ref']:.1f} | {ratio} | {r['ompl_same']:.1f} | {r['ompl_long']:.1f} | "
              f"{r['time']:.2f} | {'yes' if r['repeat'] else 'NO'} | {r['routes']} |")
    print()
    tuning = [r for r in rows if r["seed"] in TUNING_SEEDS]
    held = [r for r in rows if r["seed"] not in TUNING_SEEDS]
    for label, group in (("tuning seeds", tuning), ("held-out seeds", held), ("all", rows)):
        if group and any(r["exists"] and r["exit"] == 0 for r in group):
            print(summary(group, label))
    calls = [r["call_us"] for r in rows if "call_us" in r]
    if calls:
        print(f"OMPL validity crossing (ctypes into the numba cfunc): median "
              f"{np.median(calls):.2f} us per motion check.")
    print(f"Machine load (1 min average, {os.cpu_count()} cores): {load_before:.1f} at the start, "
          f"{os.getloadavg()[0]:.1f} at the end.")
    sys.stdout.flush()
    os._exit(0)  # the OMPL bindings report their objects as leaked at exit: skip teardown


if __name__ == "__main__":
    sys.exit(main())
