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

OMPL's validity checker: the 2.0 bindings (nanobind) accept only Python callables or Python
subclasses as state and motion validators, and the wheel ships no headers, so a C++ checker
cannot be plugged in without recompiling OMPL. The fairest reachable setup keeps the
Python crossing to one thin call per check into compiled code: a numba `cfunc` of the very
cell-traversal kernel our verifier uses (`heightmap.segment_free_kernel`), called through
ctypes with pre-built pointer arguments, as the motion validator (exact, so OMPL needs no
discretisation resolution) and, on a zero-length motion, as the state validator. The
per-call cost of that crossing is measured and printed under the table.

    python bench/hard_maps_bench.py [--seeds 0-23] [--ompl-long-s 5] [--no-ompl]
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from numba import carray, cfunc, types

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from hard_maps import hard_map  # noqa: E402
from plan_bench import _lazy_theta_star  # noqa: E402

from gcs_planner.core.checker import checker_arrays  # noqa: E402
from gcs_planner.core.heightmap import HeightMap, heights_from_image  # noqa: E402
from gcs_planner.core.heightmap import segment_free_kernel  # noqa: E402
from gcs_planner.core.shortcut import local_search, path_length, shortcut  # noqa: E402
from gcs_planner.errors import GcsPlannerError  # noqa: E402
from gcs_planner.mission import Mission  # noqa: E402
from gcs_planner.planning import plan_path  # noqa: E402
from gcs_planner.world import World  # noqa: E402

TUNING_SEEDS = range(0, 12)
OMPL_PLANNERS = ("RRTstar", "InformedRRTstar", "BITstar", "RRTConnect")
MAX_VOXELS = 12_000_000


def world_of(image: np.ndarray, data: dict) -> World:
    mission = Mission.model_validate(data)
    m = mission.map
    height_map = HeightMap(heights_from_image(image, m.max_height_m, m.invert),
                           m.resolution_m, m.ceiling_m)
    return World(mission, height_map, height_map.inflate(mission.vehicle.clearance_m))


# -- reference ---------------------------------------------------------------------------------

def reference_path(world: World, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    free = world.free
    res = free.resolution_m
    span = free.hi - free.lo
    factor = 1
    while True:
        cell = np.array([res * factor, res * factor, max(2.0, res * factor)])
        shape = np.floor(span / cell).astype(int) + 1
        if np.prod(shape) <= MAX_VOXELS:
            break
        factor += 1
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
    voxels = _lazy_theta_star(heights, res, free.lo, free.hi, free_vox, origin, cell, a, b)
    if len(voxels) == 0:
        return None
    path = shortcut(np.vstack([start, voxels, goal]), free)
    path = local_search(path, free, 300)
    assert free.path_free(path), "reference path failed verification"
    return path


# -- OMPL with a compiled checker ----------------------------------------------------------------

_SIGNATURE = types.boolean(types.CPointer(types.float32), types.intp, types.intp,
                           types.CPointer(types.float64), types.float64, types.float64,
                           types.float64, types.float64, types.float64, types.float64)


@cfunc(_SIGNATURE, cache=True, nopython=True)
def _segment_cfunc(h_ptr, rows, cols, box_ptr, ax, ay, az, bx, by, bz):
    h = carray(h_ptr, (rows, cols))
    box = carray(box_ptr, (7,))
    return segment_free_kernel(h, box[0], box[1:4], box[4:7], ax, ay, az, bx, by, bz)


_CALL = ctypes.CFUNCTYPE(ctypes.c_bool, ctypes.POINTER(ctypes.c_float), ctypes.c_ssize_t,
                         ctypes.c_ssize_t, ctypes.POINTER(ctypes.c_double), *[ctypes.c_double] * 6)


class CompiledChecker:
    """segment_free over one inflated map as a ctypes call into a numba cfunc."""

    def __init__(self, world: World) -> None:
        h, res, lo, hi = checker_arrays(world.free)
        self.h = np.ascontiguousarray(h, dtype=np.float32)
        self.box = np.concatenate([[res], lo, hi]).astype(np.float64)
        self.fn = _CALL(_segment_cfunc.address)
        self.args = (self.h.ctypes.data_as(ctypes.POINTER(ctypes.c_float)), self.h.shape[0],
                     self.h.shape[1], self.box.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))

    def segment(self, ax, ay, az, bx, by, bz) -> bool:
        return self.fn(*self.args, ax, ay, az, bx, by, bz)

    def call_cost_us(self, world: World) -> float:
        p = world.free.sample_free(np.random.default_rng(0), 2000)
        clock = time.perf_counter()
        for a, b in zip(p[:-1], p[1:]):
            self.segment(*a, *b)
        return (time.perf_counter() - clock) / (len(p) - 1) * 1e6


class Ompl:
    def __init__(self, world: World) -> None:
        from ompl import base as ob
        from ompl import util as ou

        ou.setLogLevel(ou.LOG_ERROR)
        self.ob, self.free = ob, world.free
        checker = CompiledChecker(world)
        self.checker = checker
        space = ob.RealVectorStateSpace(3)
        bounds = ob.RealVectorBounds(3)
        for d in range(3):
            bounds.setLow(d, float(world.free.lo[d]))
            bounds.setHigh(d, float(world.free.hi[d]))
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        segment = checker.segment

        class Motion(ob.MotionValidator):
            def checkMotion(self, a, b) -> bool:
                return segment(a[0], a[1], a[2], b[0], b[1], b[2])

        si.setStateValidityChecker(lambda s: segment(s[0], s[1], s[2], s[0], s[1], s[2]))
        self._motion = Motion(si)  # the bindings do not own Python subclasses
        si.setMotionValidator(self._motion)
        si.setup()
        self.space, self.si = space, si

    def solve(self, name: str, start, goal, seconds: float) -> float:
        from ompl import geometric as og

        ob = self.ob
        pdef = ob.ProblemDefinition(self.si)
        a, b = self.space.allocState(), self.space.allocState()
        for d in range(3):
            a[d], b[d] = float(start[d]), float(goal[d])
        pdef.setStartAndGoalStates(a, b)
        pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(self.si))
        planner = getattr(og, name)(self.si)
        planner.setProblemDefinition(pdef)
        planner.setup()
        planner.solve(seconds)
        if not pdef.hasExactSolution():
            return math.inf
        path = pdef.getSolutionPath()
        if name == "RRTConnect":
            og.PathSimplifier(self.si).simplifyMax(path)
        points = np.array([[path.getState(k)[d] for d in range(3)]
                           for k in range(path.getStateCount())])
        assert self.free.path_free(points), f"OMPL {name} returned an invalid path"
        return path_length(points)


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
    rows = []
    for seed in args.seeds:
        print(f"map {seed} ...", file=sys.stderr, flush=True)
        rows.append(run_map(seed, args.ompl_long_s, not args.no_ompl))
        r = rows[-1]
        print(f"  {r['name']}: ours {r['ours']:.1f} (exit {r['exit']}) ref {r['ref']:.1f} "
              f"ompl {r['ompl_same']:.1f}/{r['ompl_long']:.1f} {r['time']:.2f} s",
              file=sys.stderr, flush=True)
    print("\n| map | size, m/px | path exists | ours (m) | reference | ours/ref | OMPL best "
          "@ our time | OMPL best @ 5 s | ours time (s) | same seed same path | candidates "
          "(length/climb m) |")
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
    sys.stdout.flush()
    os._exit(0)  # the OMPL bindings report their objects as leaked at exit: skip teardown


if __name__ == "__main__":
    sys.exit(main())
