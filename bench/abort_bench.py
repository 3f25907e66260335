"""Aborts along every env (issue 19): for each env, mode and flavor, `--points` aborts at seeded
points of the traverse, on virtual time in process; each track judged against the map by
HeightMap.distance (tests/helpers/aborts.py: the take-off and landing columns aside). Prints one
row per env, mode and flavor: the closest approach to matter over its aborts (the target: the
clearance less 0.5 m), where it was, and the aborts that failed or landed away from the start
(an abort in mission mode once the last item is landing lets it land at the goal).

    .venv/bin/python bench/abort_bench.py [--points 10] [--envs env1,env2] [--modes offboard]
"""

from __future__ import annotations

import argparse
import sys
import time
import zlib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from helpers.aborts import COLUMN_RADIUS_M, closest_approach_m, fly_and_abort  # noqa: E402

from gcs_planner.errors import GcsPlannerError  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=10)
    parser.add_argument("--envs", default="env1,env2,env3,env4")
    parser.add_argument("--modes", default="offboard,mission")
    parser.add_argument("--flavors", default="px4,ardupilot")
    args = parser.parse_args()
    print("| env | mode | flavor | aborts | closest approach m (at progress) | clearance m "
          "| failed or away | s per abort |")
    print("|---|---|---|---|---|---|---|---|")
    worst_margin = np.inf
    for env in args.envs.split(","):
        for mode in args.modes.split(","):
            for flavor in args.flavors.split(","):
                seeded = np.random.default_rng(zlib.crc32(f"{env} {mode} {flavor}".encode()))
                points = np.sort(seeded.uniform(0.05, 0.95, args.points))
                closest, at, bad = np.inf, 0.0, []
                began = time.perf_counter()
                for progress in points:
                    try:
                        world, plan, outcome, lines, _ = fly_and_abort(env, mode, flavor,
                                                                       float(progress))
                    except GcsPlannerError as exc:
                        bad.append(f"{progress:.2f}: {exc}"[:60])
                        continue
                    start = np.asarray(plan.waypoints[0])
                    d = closest_approach_m(world, outcome.samples.position, start)
                    if d < closest:
                        closest, at = d, float(progress)
                    last = outcome.samples.position[-1]
                    landing_already = any("landing already" in line for line in lines)
                    home = plan.waypoints[-1] if landing_already else start
                    if np.linalg.norm(last[:2] - home[:2]) > COLUMN_RADIUS_M or last[2] > 1.0:
                        bad.append(f"{progress:.2f}: landed at {np.round(last, 1).tolist()}")
                clearance = world.mission.vehicle.clearance_m
                worst_margin = min(worst_margin, closest - clearance)
                per_s = (time.perf_counter() - began) / len(points)
                print(f"| {env} | {mode} | {flavor} | {len(points)} | {closest:.2f} ({at:.2f}) "
                      f"| {clearance:g} | {'; '.join(bad) or 0} | {per_s:.1f} |", flush=True)
    print(f"\nworst closest approach less the clearance: {worst_margin:+.2f} m "
          "(target >= -0.5)")
    return 0 if worst_margin >= -0.5 else 1


if __name__ == "__main__":
    sys.exit(main())
