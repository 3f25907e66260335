"""`gcs-planner check`: the mission file and its map are valid and start/goal are flyable."""

from __future__ import annotations

import argparse

from . import add_mission_argument, add_wind_argument, check_secret_files, with_wind


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_argument(parser)
    add_wind_argument(parser)


def run(args: argparse.Namespace) -> int:
    from ..mission import load_mission
    from ..plan.world import check_mission, load_world

    mission = with_wind(load_mission(args.mission), args.wind)
    check_secret_files(mission)
    world = load_world(mission)
    check_mission(world)
    hm = world.height_map
    if world.place is not None:
        for line in world.place.describe():
            print(f"{args.mission}: {line}")
    wind = world.mission.wind
    if wind == "autopilot":
        blowing = ", wind: the autopilot's estimate after take-off"
    else:
        blowing = "" if wind is None or wind.speed_m_s == 0 else (
            f", wind {wind.speed_m_s:g} m/s from {wind.from_deg:g} degrees ({wind.profile})")
    print(
        f"{args.mission}: ok: {hm.cols} x {hm.rows} cells at {hm.resolution_m:g} m "
        f"({hm.x_max:g} x {hm.y_max:g} m), matter up to {float(hm.heights.max()):.1f} m, "
        f"clearance {world.free.clearance_m:g} m{blowing}"
    )
    return 0
