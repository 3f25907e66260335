#!/usr/bin/env python3
"""Energy and time of the length, time and energy objectives in wind (issue 22, item 5).

    python bench/wind_bench.py [--maps env1 env2 ...] [--gen 2] [--speeds 0 5 8]
                               [--from 0 90 180 270] [--profile sqrt|uniform] [--turbulence 0]
                               [--mode offboard|mission] [--real] [--seed 1]

Each map (env1-4 and --gen maps of scripts/make_envs.py's generators) is planned with each
objective in each wind (the mission's `wind:`, ArduPilot SITL's sqrt height profile by default)
and flown on the built-in SITL's ArduPilot flavor in process on virtual time, in that wind
(--turbulence m/s on top); with --real, on the real ArduPilot Copter SITL too (its SIM_WIND_*
set to the same wind, ../shared/autopilots/with-autopilot; about a minute a flight). Energy is
the battery's (the stub's power model, ArduPilot SITL's own battery model on the real one).

Prints one Markdown table, a row per map and wind: each objective's Wh and traverse time, then
the energy objective's saving against the length one. Target: the energy objective never uses
more energy than the length one in the same wind (within 1 %, the flights' own noise), and saves
at least 5 % where the height profile or the map offers a route with less headwind.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "scripts"))

from helpers import MISSIONS  # noqa: E402
from helpers.autopilots import WRAPPER, boot_home, unavailable  # noqa: E402
from helpers.virtual_flight import fly_virtual  # noqa: E402
from make_envs import ENVS, mission_yaml  # noqa: E402

from gcs_planner.errors import GcsPlannerError  # noqa: E402
from gcs_planner.mission import load_mission  # noqa: E402
from gcs_planner.plan.pipeline import plan_path  # noqa: E402
from gcs_planner.plan.world import load_world  # noqa: E402
from sitl_stub import SitlSettings  # noqa: E402

OBJECTIVES = ("length", "time", "energy")
SAVING_TARGET = 0.05
NOISE = 0.01
"""The energy objective may use this share more than the length one (flights differ by it)."""
REAL_SPEEDUP = 5


def gen_mission(directory: Path, seed: int, k: int) -> Path:
    """scripts/make_envs.py's k-th generator on a seed of its own (as bench/replan_bench)."""
    import cv2

    env = ENVS[k % len(ENVS)]
    name = f"gen{k + 1}-{env.name}"
    grey = env.build(np.random.default_rng([seed, 2019, k])).grey()
    cv2.imwrite(str(directory / f"{name}.png"), grey)
    path = directory / f"{name}.yaml"
    path.write_text(mission_yaml(dataclasses.replace(env, name=name)))
    return path


def sitl_params(profile: str) -> dict[str, float]:
    return {"SIM_WIND_T": 0.0 if profile == "sqrt" else 1.0, "SIM_WIND_T_ALT": 60.0}


def stub_flight(mission_path: Path, objective: str, wind: tuple[float, float], args) -> dict:
    mission = load_mission(mission_path).with_overrides(
        link={"mode": args.mode, "flavor": "ardupilot"}, planner={"objective": objective},
        wind={"speed_m_s": wind[0], "from_deg": wind[1], "profile": args.profile})
    world = load_world(mission)
    m = world.mission
    try:
        plan = plan_path(world, np.asarray(m.start), np.asarray(m.goal), seed=args.seed)
    except GcsPlannerError as exc:
        return {"ok": False, "why": str(exc)}
    settings = SitlSettings(wind=(wind[0], wind[1], args.turbulence),
                            params=sitl_params(args.profile), seed=args.seed)
    outcome, lines, _ = fly_virtual(world, plan, sitl=settings)
    r = outcome.report
    return {"ok": r.reached_goal, "wh": r.energy_wh, "time_s": r.traverse_time_s,
            "planned_s": plan.timed.duration_s, "ratio": r.time_ratio,
            "xtrack_m": r.max_cross_track_m, "why": "" if r.reached_goal else lines[-1:]}


def real_flight(mission_path: Path, objective: str, wind: tuple[float, float], args) -> dict:
    """The same on the real ArduPilot (the mission's wind planned, its SIM_WIND_* flown)."""
    with tempfile.TemporaryDirectory(dir="/var/tmp") as folder:
        out = Path(folder)
        text = load_mission(mission_path).model_dump(mode="json", exclude_none=True)
        text["map"]["image" if "image" in text["map"] else "source"] = str(
            mission_path.parent / text["map"].get("image", text["map"].get("source", "")))
        text["planner"]["objective"] = objective
        text["wind"] = {"speed_m_s": wind[0], "from_deg": wind[1], "profile": args.profile}
        text.setdefault("link", {})["flavor"] = "ardupilot"
        path = out / "mission.yaml"
        path.write_text(json.dumps(text))
        params = [f"SIM_WIND_SPD={wind[0]:g}", f"SIM_WIND_DIR={wind[1]:g}",
                  f"SIM_WIND_TURB={args.turbulence:g}",
                  *(f"{k}={v:g}" for k, v in sitl_params(args.profile).items())]
        fly = (f"{sys.executable} -m gcs_planner fly --mission {path} --connect "
               f'"$AUTOPILOT_URL" --speedup {REAL_SPEEDUP} --mode {args.mode} '
               f"--seed {args.seed} --report {out / 'report'}")
        command = [str(WRAPPER), "ardupilot", boot_home(mission_path), "--speedup",
                   str(REAL_SPEEDUP), *(f"--param={p}" for p in params), "--", "sh", "-c", fly]
        command = [c for p in command for c in (p.split("=", 1) if p.startswith("--param=")
                                                 else [p])]
        env = {**os.environ, "TMPDIR": folder, "PYTHONPATH": str(REPO)}
        done = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True,
                              timeout=900)
        report_file = out / "report" / "report.json"
        if not report_file.exists():
            return {"ok": False, "why": (done.stdout + done.stderr).strip().splitlines()[-1:]}
        r = json.loads(report_file.read_text())
        return {"ok": r["reached_goal"], "wh": r["energy_wh"], "time_s": r["traverse_time_s"],
                "ratio": r["time_ratio"], "xtrack_m": r["max_cross_track_m"], "why": ""}


def cell(row: dict | None) -> str:
    if row is None:
        return ""
    if not row["ok"]:
        return f"fail: {str(row['why'])[:60]}"
    return f"{row['wh']:.2f} Wh / {row['time_s']:.0f} s"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", nargs="*", default=["env1", "env2", "env3", "env4"])
    parser.add_argument("--gen", type=int, default=2, help="generated maps (default 2)")
    parser.add_argument("--speeds", nargs="*", type=float, default=[0.0, 5.0, 8.0])
    parser.add_argument("--from", dest="bearings", nargs="*", type=float,
                        default=[0.0, 90.0, 180.0, 270.0])
    parser.add_argument("--profile", choices=("sqrt", "uniform"), default="sqrt")
    parser.add_argument("--turbulence", type=float, default=0.0)
    parser.add_argument("--mode", choices=("offboard", "mission"), default="offboard")
    parser.add_argument("--real", action="store_true", help="fly the real ArduPilot too")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    if args.real and (why := unavailable()):
        print(f"--real: {why}", file=sys.stderr)
        return 2
    folder = Path(tempfile.mkdtemp(prefix="wind-bench-"))
    missions = [MISSIONS / f"{name}.yaml" for name in args.maps]
    missions += [gen_mission(folder, args.seed, k) for k in range(args.gen)]
    winds = [(0.0, 0.0)] if 0.0 in args.speeds else []
    winds += [(s, b) for s in args.speeds if s > 0 for b in args.bearings]
    sides = ["stub", "real"] if args.real else ["stub"]
    header = ["map", "wind"] + [f"{o} ({side})" for side in sides for o in OBJECTIVES] + [
        f"energy saving ({side})" for side in sides]
    print(f"wind_bench: {args.profile} profile, turbulence {args.turbulence:g} m/s, "
          f"{args.mode}, seed {args.seed}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    clock = time.perf_counter()
    misses, savers = [], []
    for path in missions:
        for wind in winds:
            rows: dict[str, dict[str, dict]] = {}
            for side in sides:
                flight = stub_flight if side == "stub" else real_flight
                rows[side] = {o: flight(path, o, wind, args) for o in OBJECTIVES}
            cells = [path.stem, f"{wind[0]:g} from {wind[1]:g}" if wind[0] else "calm"]
            cells += [cell(rows[side][o]) for side in sides for o in OBJECTIVES]
            for side in sides:
                length, energy = rows[side]["length"], rows[side]["energy"]
                if not (length["ok"] and energy["ok"]):
                    cells.append("")
                    continue
                saving = 1.0 - energy["wh"] / length["wh"]
                cells.append(f"{100 * saving:+.1f} %")
                if saving < -NOISE:
                    misses.append(f"{path.stem} {cells[1]} ({side}): {100 * saving:+.1f} %")
                if saving >= SAVING_TARGET:
                    savers.append(f"{path.stem} {cells[1]} ({side})")
            print("| " + " | ".join(cells) + " |", flush=True)
    print(f"\n{time.perf_counter() - clock:.0f} s")
    print(f"energy objective above the length one by more than {100 * NOISE:g} %: "
          + (", ".join(misses) if misses else "never"))
    print(f"saves >= {100 * SAVING_TARGET:g} %: " + (", ".join(savers) if savers else "nowhere"))
    return 1 if misses else 0


if __name__ == "__main__":
    sys.exit(main())
