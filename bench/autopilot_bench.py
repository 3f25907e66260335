#!/usr/bin/env python3
"""The stub beside the real autopilots: every shipped mission in both modes, flown on the SITL
stub (in process, virtual time) and on the real autopilot its mission names (PX4 SITL for
env1/env3, ArduPilot Copter SITL for env2/env4, through ../shared/autopilots/with-autopilot).

    python bench/autopilot_bench.py [--env env3 ...] [--mode offboard|mission] [--no-real]
                                    [--probe]

Prints one Markdown table, a row per flight: reached, traverse / planned time, max and rms
cross-track, corner deviation (the largest least distance from the track to an interior
mission waypoint: how far a corner is cut), closest approach to matter outside the vertical
legs (targets: >= clearance, 2 m), flown / planned length, energy (and where it came from).
Targets (issue 9): offboard max cross-track <= 1.0 m and time <= 1.15 x plan, mission time
<= 1.25 x plan. Then the stub's conformance to the real autopilot, flight by flight: traverse
time within 5 %, max cross-track and corner deviation within 25 % of the real ones. --probe
adds bench/response_probe.py's scripted flights (velocity steps, a 40 m square at 5 and
10 m/s) on stub and real, judged the same way. About 1 min a real flight on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from helpers.autopilots import (  # noqa: E402
    WRAPPER,
    closest_approach_m,
    corner_deviation_m,
    fly_on_autopilot,
    unavailable,
)

from gcs_planner.flight import FlyOptions, fly  # noqa: E402
from gcs_planner.link.clock import run_virtual  # noqa: E402
from gcs_planner.mission import load_mission  # noqa: E402
from gcs_planner.plan.world import load_world  # noqa: E402

AUTOPILOT = {"env1": "px4", "env2": "ardupilot", "env3": "px4", "env4": "ardupilot"}
TOLERANCE = {"traverse_time_s": 0.05, "max_cross_track_m": 0.25, "corner_m": 0.25}
"""Stub within this share of the real autopilot (issue 9, item 6)."""


def stub_row(mission_path: Path, mode: str) -> dict:
    world = load_world(load_mission(mission_path).with_overrides(link={"mode": mode}))
    outcome = run_virtual(fly(world, FlyOptions(in_process=True), say=lambda _line: None))
    r = outcome.report.to_json_dict()
    track = outcome.samples.position[: outcome.report.traverse_samples]
    return {**r, "closest_m": closest_approach_m(mission_path, track), "ok": True, "why": "",
            "corner_m": corner_deviation_m(outcome.plan.mission_waypoints, track),
            "corners": outcome.plan.mission_waypoints}


def real_row(mission_path: Path, autopilot: str, mode: str,
             corners: np.ndarray | None) -> dict:
    """corners: the stub flight's mission waypoints (the same plan: same mission, same seed,
    both start at the mission's start)."""
    out = Path(tempfile.mkdtemp(prefix=f"bench-{mission_path.stem}-{mode}-"))
    flight = fly_on_autopilot(mission_path, autopilot, out, "--mode", mode)
    if flight.report is None or flight.samples is None:
        last = flight.output.strip().splitlines()[-1:] or ["no output"]
        return {"ok": False, "why": last[0][:120]}
    track = flight.samples[: flight.report["traverse_samples"]]
    return {**flight.report, "closest_m": closest_approach_m(mission_path, track),
            "ok": flight.returncode == 0, "why": "", "corner_m": corner_deviation_m(
                np.asarray(corners), track) if corners is not None else float("nan")}


def cells(row: dict) -> str:
    if "reached_goal" not in row:
        return f"failed: {row['why']} | | | | | | |"
    energy = row["energy_wh"]
    return (f"{'yes' if row['reached_goal'] else 'NO'} | "
            f"{row['traverse_time_s']:.1f} / {row['planned_duration_s']:.1f} s "
            f"({row['time_ratio']:.2f}) | {row['max_cross_track_m']:.2f} / "
            f"{row['rms_cross_track_m']:.2f} m | {row['corner_m']:.2f} m | "
            f"{row['closest_m']:.2f} m | "
            f"{row['flown_length_m']:.1f} / {row['planned_length_m']:.1f} m | "
            + ("-" if energy is None else f"{energy:.2f} Wh ({row['energy_source']})"))


def conformance(stub: dict, real: dict, keys: tuple[str, ...] = tuple(TOLERANCE)) -> str:
    """Cells 'stub / real (+x %)' per key, and the verdict: which are outside TOLERANCE."""
    cells, off = [], []
    for key in keys:
        a, b = stub.get(key), real.get(key)
        if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b == 0:
            cells.append("-")
            continue
        share = a / b - 1.0
        cells.append(f"{a:.2f} / {b:.2f} ({100 * share:+.0f} %)")
        if abs(share) > TOLERANCE[key]:
            off.append(key.split("_")[0] if key != "max_cross_track_m" else "cross-track")
    return " | ".join(cells) + " | " + ("within" if not off else "off: " + ", ".join(off))


def probe_rows(flavor: str) -> list[tuple[str, dict, dict]]:
    """bench/response_probe.py on the stub and on the real autopilot: (label, stub, real)."""
    from response_probe import offboard_metrics, probe_stub, square_metrics

    logs = {"stub": run_virtual(probe_stub(flavor)).as_json()}
    out = Path(tempfile.mkdtemp(prefix=f"probe-{flavor}-")) / "probe.json"
    lat_lon_alt = {"px4": "47.397742,8.545594,488", "ardupilot": "-35.363261,149.165230,584"}
    speedup = {"px4": 4, "ardupilot": 5}[flavor]
    env = {**os.environ, "TMPDIR": tempfile.mkdtemp(prefix="ap-", dir="/var/tmp"),
           "PYTHONPATH": str(REPO)}
    probe = (f"{sys.executable} {REPO / 'bench' / 'response_probe.py'} --url \"$AUTOPILOT_URL\" "
             f"--speedup {speedup} --out {out}")
    subprocess.run([str(WRAPPER), flavor, lat_lon_alt[flavor], "--speedup", str(speedup), "--",
                    "sh", "-c", probe], env=env, capture_output=True, timeout=900)
    if not out.exists():
        return []
    logs["real"] = json.loads(out.read_text())
    rows = []
    squares = {k: square_metrics(log) for k, log in logs.items()}
    for stub, real in zip(squares["stub"], squares["real"], strict=False):
        label = f"square {stub['speed_m_s']:g} m/s"
        rows.append((label, *({"traverse_time_s": sq["time_s"],
                               "max_cross_track_m": sq["max_cross_track_m"],
                               "corner_m": float(np.mean(sq["corner_deviation_m"]))}
                              for sq in (stub, real))))
    steps = {k: offboard_metrics(log) for k, log in logs.items()}
    rows.append(("offboard steps", *({"max_cross_track_m": st["max_cross_track_m"],
                                      "corner_m": st["turn_corner_deviation_m"]}
                                     for st in (steps["stub"], steps["real"]))))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", action="append", choices=tuple(AUTOPILOT))
    parser.add_argument("--mode", action="append", choices=("offboard", "mission"))
    parser.add_argument("--no-real", action="store_true", help="the stub only")
    parser.add_argument("--probe", action="store_true",
                        help="also the scripted response flights, stub against real")
    args = parser.parse_args()
    why_not = unavailable()
    real = not args.no_real and not why_not
    if why_not and not args.no_real:
        print(f"(real autopilots skipped: {why_not})")
    print("| env | mode | vehicle | reached | traverse / planned | max / rms cross-track "
          "| corner deviation | closest to matter | flown / planned | energy |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    judged = []
    for env in args.env or list(AUTOPILOT):
        path = REPO / "missions" / f"{env}.yaml"
        for mode in args.mode or ["offboard", "mission"]:
            stub = stub_row(path, mode)
            print(f"| {env} | {mode} | stub ({AUTOPILOT[env]}) | {cells(stub)} |", flush=True)
            if real:
                row = real_row(path, AUTOPILOT[env], mode, stub["corners"])
                print(f"| {env} | {mode} | real {AUTOPILOT[env]} | {cells(row)} |", flush=True)
                if "reached_goal" in row:
                    judged.append((f"{env} {mode}", stub, row))
    if args.probe and real:
        judged += [(f"probe {flavor}: {label}", stub, row)
                   for flavor in ("px4", "ardupilot") for label, stub, row in probe_rows(flavor)]
    if judged:
        print("\nStub / real (traverse within 5 %, max cross-track and corner deviation "
              "within 25 %):\n")
        print("| flight | traverse | max cross-track | corner deviation | verdict |")
        print("|---|---|---|---|---|")
        for label, stub, row in judged:
            print(f"| {label} | {conformance(stub, row)} |")


if __name__ == "__main__":
    main()
