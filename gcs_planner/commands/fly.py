"""`gcs-planner fly`: plan and fly a mission, on the built-in SITL unless --connect is given."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import add_mission_argument
from .web import listen_address


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_argument(parser)
    parser.add_argument("--connect", metavar="URL",
                        help="vehicle URL, MAVSDK scheme: udpin://0.0.0.0:14540 (PX4 SITL), "
                             "tcpout://127.0.0.1:5760 (ArduPilot SITL), udpout://, tcpin://, "
                             "serial:///dev/ttyACM0:57600; default: start the built-in SITL")
    parser.add_argument("--mode", choices=("offboard", "mission"),
                        help="stream the path-following controller's setpoints (offboard) or "
                             "upload the path as a mission (default: the mission file's link.mode)")
    parser.add_argument("--backend", choices=("pymavlink", "mavsdk"),
                        help="MAVLink client (default: link.backend)")
    parser.add_argument("--flavor", choices=("px4", "ardupilot"),
                        help="built-in SITL flavor (default: link.flavor)")
    parser.add_argument("--speedup", type=float, default=1.0,
                        help="simulated time runs S times faster than wall time: the built-in "
                             "SITL is started so, and heartbeats and timeouts scale for an "
                             "external simulator run so (default 1)")
    parser.add_argument("--mqtt", metavar="URL", help="mirror telemetry/status to this broker")
    parser.add_argument("--web", type=listen_address, metavar="HOST:PORT",
                        help="serve a live view of the flight there, e.g. 127.0.0.1:8080")
    parser.add_argument("--report", type=Path, metavar="DIR",
                        help="write report.json, flight.csv and flight.png here")
    parser.add_argument("--seed", type=int, help="planner seed (default: planner.seed)")
    parser.add_argument("--compare-candidates", action="store_true",
                        help="fly the three GA candidates in turn and print the thesis's table")


def run(args: argparse.Namespace) -> int:
    import asyncio

    from ..errors import MissionError
    from ..mission import load_mission
    from ..world import check_mission, load_world
    from ._progress import console, plan_progress

    mission = load_mission(args.mission)
    link = {k: v for k, v in (("url", args.connect), ("mode", args.mode),
                              ("backend", args.backend), ("flavor", args.flavor)) if v}
    overrides: dict = {"link": link} if link else {}
    if args.mqtt:
        overrides["mqtt"] = {"url": args.mqtt}
    if overrides:
        mission = mission.with_overrides(**overrides)
    if args.speedup <= 0:
        raise MissionError("--speedup must be positive")
    world = load_world(mission)
    check_mission(world)
    from ..flight import FlyOptions, fly

    options = FlyOptions(connect=args.connect, speedup=args.speedup, report_dir=args.report,
                         seed=args.seed)
    out = console()
    if args.compare_candidates:
        return _compare_candidates(world, options, out)
    with plan_progress(out) as progress:
        if args.web:
            from ..web.flight import fly_with_live_view

            outcome = asyncio.run(fly_with_live_view(world, options, out.print, *args.web,
                                                     progress=progress))
        else:
            outcome = asyncio.run(fly(world, options, say=out.print, progress=progress))
    report = outcome.report
    out.print(
        f"{mission.name}: {outcome.mode} flight on {outcome.flavor}: "
        f"{'goal reached' if report.reached_goal else 'goal NOT reached'}, "
        f"{report.collisions} collisions, {report.traverse_time_s:.1f} s "
        f"(plan {outcome.plan.timed.duration_s:.1f} s), flown {report.flown_length_m:.1f} m "
        f"of {report.planned_length_m:.1f} m, cross-track max {report.max_cross_track_m:.2f} m "
        f"rms {report.rms_cross_track_m:.2f} m, energy {report.energy_wh or 0:.2f} Wh")
    if args.report:
        out.print(f"report: {args.report}/report.json, flight.csv, flight.png")
    ok = report.reached_goal and report.collisions == 0 and not outcome.aborted
    return 0 if ok else 5


def _compare_candidates(world, options, out) -> int:
    """Fly the three GA candidates in turn (each smoothed, verified and timed) and print the
    thesis's table of traverse times."""
    import asyncio
    import dataclasses

    import numpy as np

    from ..flight import fly
    from ..errors import MissionError
    from ..planning import plan_path, with_candidate
    from ..report import THESIS_TIMES_S, candidates_table

    mission = world.mission
    if mission.start == "vehicle":
        raise MissionError(f"{mission.source}: --compare-candidates needs start: [x, y, z]")
    base = plan_path(world, np.asarray(mission.start), np.asarray(mission.goal),
                     seed=options.seed)
    rows = []
    for candidate in base.candidates:
        plan = with_candidate(world, base, candidate.name)
        report_dir = None if options.report_dir is None else options.report_dir / candidate.name
        out.print(f"candidate {candidate.name}: {plan.length_m:.1f} m")
        outcome = asyncio.run(fly(world, dataclasses.replace(options, plan=plan,
                                                             report_dir=report_dir),
                                  say=out.print))
        rows.append((mission.name, candidate.name, outcome.report))
    print(candidates_table(rows, reference=THESIS_TIMES_S))
    return 0 if all(r.reached_goal and r.collisions == 0 for _, _, r in rows) else 5
