"""`gcs-planner map`: draw the mission's height map, top view and 3D, with start and goal and
the keep-out zones."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from . import add_force_argument, add_mission_argument, check_outputs

if TYPE_CHECKING:
    from ..plan.zones import Zone


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_argument(parser)
    parser.add_argument("--out", "-o", type=Path, default=Path("out/map.png"),
                        help="image to write (PNG, SVG or PDF by suffix; default out/map.png)")
    parser.add_argument("--no-3d", dest="three_d", action="store_false",
                        help="top view only (faster)")
    add_force_argument(parser)


def run(args: argparse.Namespace) -> int:
    from ..mission import load_mission
    from ..plan.world import ground_z, load_world, mission_height_map
    from ..report.plots import map_figure, save_figure

    mission = load_mission(args.mission)
    check_outputs({"the mission file": args.mission, "the map file": mission.map.file},
                  {"--out": args.out}, force=args.force, figures=("--out",))
    place, ground = None, None
    zones: tuple[Zone, ...] = ()
    if mission.map.source is not None or mission.zones:
        # Placing a real map puts start and goal in map metres; zones are placed on the map.
        world = load_world(mission)
        mission, hm, place, zones = (world.mission, world.bare_height_map, world.place,
                                     world.zones)
        ground = ground_z(world)
    else:
        hm = mission_height_map(mission)  # drawn only: no inflated map needed
    start = mission.start_m
    what = "" if place is None else f"{place.survey.kind}, "
    title = (f"{mission.name}: {what}{hm.cols} x {hm.rows} cells at {hm.resolution_m:g} m, "
             f"matter up to {float(hm.heights.max()):.1f} m, ceiling {hm.ceiling_m:g} m")
    if zones:
        title += f", {len(zones)} keep-out zone{'s' if len(zones) > 1 else ''}"
    figure = map_figure(hm, start, mission.goal_m, title, args.three_d, place=place,
                        zones=zones, ground=ground)
    path = save_figure(figure, args.out)
    print(f"{path}: written")
    return 0
