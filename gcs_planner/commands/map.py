"""`gcs-planner map`: draw the mission's height map, top view and 3D, with start and goal."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import add_force_argument, add_mission_argument, check_outputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_argument(parser)
    parser.add_argument("--out", "-o", type=Path, default=Path("out/map.png"),
                        help="image to write (PNG, SVG or PDF by suffix; default out/map.png)")
    parser.add_argument("--no-3d", dest="three_d", action="store_false",
                        help="top view only (faster)")
    add_force_argument(parser)


def run(args: argparse.Namespace) -> int:
    from ..mission import load_mission
    from ..plan.world import load_world, mission_height_map
    from ..report.plots import map_figure, save_figure

    mission = load_mission(args.mission)
    check_outputs({"the mission file": args.mission, "the map file": mission.map.file},
                  {"--out": args.out}, force=args.force, figures=("--out",))
    place = None
    if mission.map.source is not None:  # placing it puts start and goal in map metres
        world = load_world(mission)
        mission, hm, place = world.mission, world.height_map, world.place
    else:
        hm = mission_height_map(mission)  # drawn only: no inflated map needed
    start = mission.start_m
    what = "" if place is None else f"{place.survey.kind}, "
    title = (f"{mission.name}: {what}{hm.cols} x {hm.rows} cells at {hm.resolution_m:g} m, "
             f"matter up to {float(hm.heights.max()):.1f} m, ceiling {hm.ceiling_m:g} m")
    figure = map_figure(hm, start, mission.goal_m, title, args.three_d, place=place)
    path = save_figure(figure, args.out)
    print(f"{path}: written")
    return 0
