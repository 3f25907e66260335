"""`gcs-planner fly`: plan and fly a mission, on the built-in SITL unless --connect is given."""

from __future__ import annotations

import argparse
from collections.abc import Coroutine
from pathlib import Path
from typing import Any, TypeVar

from . import (
    add_force_argument,
    add_mission_argument,
    add_wind_argument,
    check_outputs,
    check_secret_files,
    seed_number,
    with_wind,
)
from .web import add_mqtt_login_arguments, listen_address, mqtt_login_fields

T = TypeVar("T")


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
    parser.add_argument("--signing-key-file", type=Path, metavar="FILE",
                        help="MAVLink 2 signing: the 32-byte key in FILE (64 hex digits or 32 "
                             "raw bytes, readable by its owner only); the built-in SITL gets "
                             "the same key (default: link.signing_key_file)")
    parser.add_argument("--mqtt", metavar="URL",
                        help="mirror telemetry/status to this broker: mqtt://[user@]host[:port] "
                             "or mqtts:// (default: the mission's mqtt section)")
    add_mqtt_login_arguments(parser)
    parser.add_argument("--web", type=listen_address, metavar="HOST:PORT",
                        help="serve a live view of the flight there, e.g. 127.0.0.1:8080")
    parser.add_argument("--report", type=Path, metavar="DIR",
                        help="write report.json, flight.csv and flight.png here")
    parser.add_argument("--seed", type=seed_number, help="planner seed (default: planner.seed)")
    add_wind_argument(parser)
    add_force_argument(parser)
    parser.add_argument("--compare-candidates", action="store_true",
                        help="fly the candidates (best route of each homotopy class) in turn "
                             "and print their length, climb, planned and flown time")


def run(args: argparse.Namespace) -> int:
    import asyncio
    import math

    from sitl_stub.cli import MAX_SPEEDUP

    from ..errors import MissionError
    from ..mission import load_mission
    from ..plan.world import check_mission, load_world
    from ..report.wind import wind_summary
    from ._progress import console, plan_progress

    mission = with_wind(load_mission(args.mission), args.wind)
    check_outputs({"the mission file": args.mission, "the map file": mission.map.file},
                  {"--report": args.report}, force=args.force, directories=("--report",))
    link = {k: v for k, v in (("url", args.connect), ("mode", args.mode),
                              ("backend", args.backend), ("flavor", args.flavor),
                              ("signing_key_file", args.signing_key_file)) if v}
    overrides: dict = {"link": link} if link else {}
    mqtt = {"url": args.mqtt} if args.mqtt else {}
    mqtt.update(mqtt_login_fields(args))
    if mqtt and not args.mqtt and mission.mqtt is None:
        raise MissionError("--mqtt-password-file, --mqtt-ca, --mqtt-cert and --mqtt-key need "
                           "--mqtt URL or an mqtt section in the mission")
    if mqtt:
        overrides["mqtt"] = mqtt
    if overrides:
        mission = mission.with_overrides(**overrides)
    check_secret_files(mission)
    if not (math.isfinite(args.speedup) and 0 < args.speedup <= MAX_SPEEDUP):
        raise MissionError(f"--speedup {args.speedup:g}: expected a positive number up to "
                           f"{MAX_SPEEDUP:g} (the fastest the built-in SITL keeps up with)")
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

            host, port = args.web
            flight = fly_with_live_view(world, options, out.print, host, port, progress=progress)
        else:
            flight = fly(world, options, say=out.print, progress=progress)
        outcome = asyncio.run(until_signal(flight))
    report = outcome.report
    ending = "goal reached" if report.reached_goal else "goal NOT reached"
    if outcome.aborted:
        ending += ", aborted: back at the start" if report.segments and \
            report.segments[-1]["purpose"] == "return" else ", aborted"
    planned_s = report.planned_duration_s or outcome.plan.timed.duration_s
    wind = wind_summary(report.wind)
    print(
        f"{mission.name}: {outcome.mode} flight on {outcome.flavor}: {ending}, "
        f"{report.collisions} collisions, {report.traverse_time_s:.1f} s "
        f"(plan {planned_s:.1f} s, objective {outcome.plan.objective}), "
        f"flown {report.flown_length_m:.1f} m "
        f"of {report.planned_length_m:.1f} m, cross-track max {report.max_cross_track_m:.2f} m "
        f"rms {report.rms_cross_track_m:.2f} m, energy {report.energy_wh or 0:.2f} Wh"
        + ("" if wind is None else f", {wind}"))
    if args.report:
        print(f"report: {args.report}/report.json, flight.csv, flight.png")
    ok = report.reached_goal and report.collisions == 0 and not outcome.aborted
    return 0 if ok else 5


async def until_signal(flight: Coroutine[Any, Any, T]) -> T:
    """Await a flight; SIGINT, SIGTERM or SIGHUP cancels it, which leaves the vehicle safe and
    writes the report of what was flown (a second signal stops at once); then Interrupted,
    exit 128 + the signal's number."""
    import asyncio
    import signal

    from ..errors import Interrupted

    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    received: list[signal.Signals] = []
    signals = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def stop(sig: signal.Signals) -> None:
        received.append(sig)
        if task is not None:
            task.cancel()

    for sig in signals:
        loop.add_signal_handler(sig, stop, sig)
    try:
        return await flight
    except asyncio.CancelledError:
        if not received:
            raise
        raise Interrupted(received[0], f"interrupted by {received[0].name}") from None
    finally:
        for sig in signals:
            loop.remove_signal_handler(sig)


def _compare_candidates(world, options, out) -> int:
    """Fly the candidates in turn (the best route of each homotopy class, each smoothed,
    verified and timed) and print their length, climb, planned and flown time."""
    import asyncio
    import dataclasses

    import numpy as np

    from ..errors import MissionError
    from ..flight import fly
    from ..plan.pipeline import plan_path, with_candidate
    from ..report.metrics import THESIS_TIMES_S, candidates_table

    mission = world.mission
    if mission.start == "vehicle":
        raise MissionError(f"{mission.source}: --compare-candidates needs start: [x, y, z]")
    base = plan_path(world, np.asarray(mission.start), np.asarray(mission.goal),
                     seed=options.seed)
    rows = []
    for candidate in base.candidates:
        plan = with_candidate(world, base, candidate.name)
        report_dir = None if options.report_dir is None else options.report_dir / candidate.name
        out.print(f"candidate {candidate.name} ({candidate.origin}): {plan.length_m:.1f} m, "
                  f"{plan.timed.duration_s:.1f} s, climb {candidate.climb_m:.1f} m")
        outcome = asyncio.run(until_signal(fly(world, dataclasses.replace(
            options, plan=plan, report_dir=report_dir), say=out.print)))
        rows.append((mission.name, candidate, outcome.report))
    print(candidates_table(rows, reference=THESIS_TIMES_S))
    return 0 if all(r.reached_goal and r.collisions == 0 for _, _, r in rows) else 5
