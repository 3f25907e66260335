#!/usr/bin/env python3
"""The stub beside the real autopilots: every shipped mission in both modes, flown on the SITL
stub (in process, virtual time) and on the real autopilot its mission names (PX4 SITL for
env1/env3, ArduPilot Copter SITL for env2/env4, through ../shared/autopilots/with-autopilot).

    python bench/autopilot_bench.py [--env env3 ...] [--mode offboard|mission] [--no-real]

Prints one Markdown table, a row per flight: reached, traverse / planned time, max and rms
cross-track, closest approach to matter outside the vertical legs (targets: >= clearance,
2 m), flown / planned length, energy (and where it came from). Targets (issue 9): offboard
max cross-track <= 1.0 m and time <= 1.15 x plan, mission time <= 1.25 x plan. About 1 min a
real flight on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from autopilots import closest_approach_m, fly_on_autopilot, unavailable  # noqa: E402

from gcs_planner.flight import FlyOptions, fly  # noqa: E402
from gcs_planner.link.clock import run_virtual  # noqa: E402
from gcs_planner.mission import load_mission  # noqa: E402
from gcs_planner.world import load_world  # noqa: E402

AUTOPILOT = {"env1": "px4", "env2": "ardupilot", "env3": "px4", "env4": "ardupilot"}


def stub_row(mission_path: Path, mode: str) -> dict:
    world = load_world(load_mission(mission_path).with_overrides(link={"mode": mode}))
    outcome = run_virtual(fly(world, FlyOptions(in_process=True), say=lambda _line: None))
    r = outcome.report.to_json_dict()
    track = outcome.samples.position[: outcome.report.traverse_samples]
    return {**r, "closest_m": closest_approach_m(mission_path, track), "ok": True, "why": ""}


def real_row(mission_path: Path, autopilot: str, mode: str) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"bench-{mission_path.stem}-{mode}-"))
    flight = fly_on_autopilot(mission_path, autopilot, out, "--mode", mode)
    if flight.report is None or flight.samples is None:
        last = flight.output.strip().splitlines()[-1:] or ["no output"]
        return {"ok": False, "why": last[0][:120]}
    track = flight.samples[: flight.report["traverse_samples"]]
    return {**flight.report, "closest_m": closest_approach_m(mission_path, track),
            "ok": flight.returncode == 0, "why": ""}


def cells(row: dict) -> str:
    if "reached_goal" not in row:
        return f"failed: {row['why']} | | | | | |"
    energy = row["energy_wh"]
    return (f"{'yes' if row['reached_goal'] else 'NO'} | "
            f"{row['traverse_time_s']:.1f} / {row['planned_duration_s']:.1f} s "
            f"({row['time_ratio']:.2f}) | {row['max_cross_track_m']:.2f} / "
            f"{row['rms_cross_track_m']:.2f} m | {row['closest_m']:.2f} m | "
            f"{row['flown_length_m']:.1f} / {row['planned_length_m']:.1f} m | "
            + ("-" if energy is None else f"{energy:.2f} Wh ({row['energy_source']})"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", action="append", choices=tuple(AUTOPILOT))
    parser.add_argument("--mode", action="append", choices=("offboard", "mission"))
    parser.add_argument("--no-real", action="store_true", help="the stub only")
    args = parser.parse_args()
    why_not = unavailable()
    if why_not and not args.no_real:
        print(f"(real autopilots skipped: {why_not})")
    print("| env | mode | vehicle | reached | traverse / planned | max / rms cross-track "
          "| closest to matter | flown / planned | energy |")
    print("|---|---|---|---|---|---|---|---|---|")
    for env in args.env or list(AUTOPILOT):
        path = REPO / "missions" / f"{env}.yaml"
        for mode in args.mode or ["offboard", "mission"]:
            print(f"| {env} | {mode} | stub ({AUTOPILOT[env]}) | {cells(stub_row(path, mode))} |",
                  flush=True)
            if not args.no_real and not why_not:
                row = real_row(path, AUTOPILOT[env], mode)
                print(f"| {env} | {mode} | real {AUTOPILOT[env]} | {cells(row)} |", flush=True)


if __name__ == "__main__":
    main()
