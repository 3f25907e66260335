"""`gcs-planner plan`: plan, optimise, smooth and verify a path; write plan.json, a figure,
a QGroundControl .plan and a QGC WPL 110 file. Progress on stderr, one summary line on stdout.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import (
    add_force_argument,
    add_mission_argument,
    add_wind_argument,
    check_outputs,
    seed_number,
    with_wind,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_argument(parser)
    parser.add_argument("--out", type=Path, help="write plan.json (map-frame metres) here")
    parser.add_argument("--plot", type=Path, help="draw tree, candidate routes (length, time, "
                        "climb) and final path (PNG, SVG, PDF)")
    parser.add_argument("--qgc", type=Path, help="write a QGroundControl .plan mission")
    parser.add_argument("--wpl", type=Path, help="write a QGC WPL 110 waypoint file (MAVProxy)")
    parser.add_argument("--flavor", choices=["px4", "ardupilot"],
                        help="autopilot the --qgc / --wpl mission is for (default: link.flavor)")
    parser.add_argument("--mode", choices=("offboard", "mission"),
                        help="plan for the way `fly --mode` flies it: mission legs keep a track "
                             "margin offboard paths do not (default: the mission's link.mode)")
    parser.add_argument("--seed", type=seed_number,
                        help="random seed (default: the mission's planner.seed)")
    add_wind_argument(parser)
    add_force_argument(parser)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..errors import MissionError
    from ..mission import load_mission
    from ..plan.pipeline import plan_path
    from ..plan.place import measure_source_clearance
    from ..plan.world import check_mission, load_world
    from ._progress import console, plan_progress

    mission = load_mission(args.mission)
    if args.mode is not None:
        mission = mission.with_overrides(link={"mode": args.mode})
    mission = with_wind(mission, args.wind)
    check_outputs({"the mission file": args.mission, "the map file": mission.map.file},
                  {"--out": args.out, "--plot": args.plot, "--qgc": args.qgc, "--wpl": args.wpl},
                  force=args.force, figures=("--plot",))
    if mission.start == "vehicle":
        raise MissionError(
            f"{args.mission}: start is 'vehicle': planning offline needs start: [x, y, z] "
            "(or use `gcs-planner fly`)"
        )
    world = load_world(mission)
    check_mission(world)
    mission = world.mission
    with plan_progress(console()) as progress:
        result = plan_path(world, np.asarray(mission.start), np.asarray(mission.goal),
                           seed=args.seed, progress=progress)
    source_clearance = None
    if world.place is not None:  # a real map: also against the survey itself, not only the grid
        source_clearance = measure_source_clearance(world.place, result.waypoints,
                                                    mission.source)
    _write_outputs(args, world, result, source_clearance)
    against_source = "" if source_clearance is None else f" (source {source_clearance:.2f} m)"
    print(
        f"{mission.name}: {mission.link.mode} plan, {result.length_m:.1f} m path, "
        f"{result.timed.duration_s:.1f} s to fly, "
        f"min clearance {result.min_clearance_m:.2f} m{against_source}, "
        f"{len(result.mission_waypoints)} mission "
        f"waypoints, objective {result.objective}, chosen {result.chosen} of "
        f"{len(result.candidates)} routes (RRT* {result.rrt.length_m:.1f} m), planned in "
        f"{result.timings_s['total']:.2f} s, seed {result.seed}"
    )
    return 0


def _write_outputs(args: argparse.Namespace, world, result,
                   source_clearance_m: float | None) -> None:
    from ..plan.export import write_mission_files, write_plan_json

    mission = world.mission
    if args.out:
        write_plan_json(args.out, result, mission.home, world.place,
                        source_clearance_m=source_clearance_m, zones=world.zones)
    if args.qgc or args.wpl:
        if mission.link.mode == "offboard":
            print(f"{mission.name}: an offboard plan: the mission files hold its legs, verified "
                  "at the clearance without mission mode's track margin (`--mode mission` "
                  "plans for flying them as a mission)", file=sys.stderr)
        write_mission_files(world, result, args.flavor or mission.link.flavor,
                            qgc=args.qgc, wpl=args.wpl)
    if args.plot:
        from ..report.plots.map import save_figure
        from ..report.plots.plan import plan_figure

        save_figure(plan_figure(world, result, title=mission.name), args.plot)
