"""Flying the real PX4 and ArduPilot SITL of ../shared/autopilots (through its `with-autopilot`
wrapper, which runs each inside a loopback-only network namespace), for the `autopilots` test
tier and bench/autopilot_bench.py.

`fly_on_autopilot` boots the mission's autopilot at the mission's start (so the vehicle stands
where the path begins) and runs `gcs-planner fly --connect $AUTOPILOT_URL` next to it.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs_planner.geo import map_to_global
from gcs_planner.mission import load_mission
from gcs_planner.plan.world import World, load_world
from gcs_planner.report.metrics import read_flight_csv

REPO = Path(__file__).resolve().parents[2]
WRAPPER = Path(os.environ.get("GCS_AUTOPILOTS_DIR", REPO.parent / "shared" / "autopilots")
               ) / "with-autopilot"
"""../shared/autopilots beside the checkout, or $GCS_AUTOPILOTS_DIR (a worktree elsewhere)."""
SPEEDUP = {"px4": 4, "ardupilot": 5}
"""Speedups the wrapper's README found reliable on 2 cores."""
NEVER_TOOK_OFF = "waiting for take-off"
"""The fly error of a vehicle that never left the ground (fly_on_autopilot tries once more)."""
SLOW_PACE = 0.8
"""A flight whose autopilot ran slower than this share of its speedup (a loaded machine slows a
lockstep SITL, so the agent's loop-time waits no longer match its clock) is flown again."""


def unavailable() -> str | None:
    """Why the real autopilots cannot run here (None: they can)."""
    if not WRAPPER.exists():
        return f"no real autopilots here ({WRAPPER} is absent)"
    if os.geteuid() != 0 or shutil.which("ip") is None or shutil.which("unshare") is None:
        return "the real autopilots need root, ip (iproute2) and unshare for their namespaces"
    return None


@functools.cache
def placed_world(mission_path: Path) -> World:
    """The mission's world, its mission placed (start and goal in map metres; for a real map,
    home the map's anchor at the start's ground): read once per path (a real map takes
    seconds)."""
    return load_world(load_mission(mission_path))


def boot_home(mission_path: Path) -> str:
    """LAT,LON,ALT where the autopilot boots: on the ground under the mission's start (a real
    map: the start's lat/lon at its ground AMSL, the map's z = 0; a picture map: the start on
    the map's chart at home.alt_m)."""
    world = placed_world(mission_path)
    if world.place is not None:
        p = world.place
        return f"{p.home_lat_deg:.8f},{p.home_lon_deg:.8f},{p.datum_m:.2f}"
    mission = world.mission
    start = mission.start_m
    assert start is not None, f"{mission_path}: start: 'vehicle' has no place to boot at"
    lat, lon, _ = map_to_global(np.array([start[0], start[1], 0.0]), mission.home)
    return f"{float(lat):.8f},{float(lon):.8f},{mission.home.alt_m:.2f}"


def closest_approach(mission_path: Path, track: np.ndarray) -> tuple[float, np.ndarray | None]:
    """Least distance from the flown track (map frame) to the map's matter, outside the
    vertical legs (within the clearance, horizontally, of the start or the goal), and the
    track point where it is (None: no point away from those legs)."""
    world = placed_world(mission_path)
    m = world.mission
    assert m.start_m is not None
    legs = np.array([m.start_m[:2], m.goal_m[:2]], dtype=np.float64)
    near_leg = np.min(np.linalg.norm(track[:, None, :2] - legs[None], axis=2), axis=1)
    away = track[near_leg > world.free.clearance_m]
    if not len(away):
        return float("inf"), None
    distance = world.height_map.distance(away)
    at = int(np.argmin(distance))
    return float(distance[at]), away[at]


def closest_approach_m(mission_path: Path, track: np.ndarray) -> float:
    """closest_approach's distance."""
    return closest_approach(mission_path, track)[0]


def corner_deviation_m(corners: np.ndarray, track: np.ndarray) -> float:
    """How far the flown track keeps from the path's inside corners at most: the largest, over
    the interior mission waypoints (M, 3), of the least horizontal distance from the track to
    it (an autopilot that cuts a corner or stops short of it)."""
    inner = np.asarray(corners, dtype=np.float64)[1:-1, :2]
    if len(inner) == 0 or len(track) == 0:
        return 0.0
    gaps = np.linalg.norm(track[None, :, :2] - inner[:, None], axis=2).min(axis=1)
    return float(gaps.max())


@dataclass
class AutopilotFlight:
    returncode: int
    output: str
    report: dict | None
    samples: np.ndarray | None
    """flight.csv's x, y, z columns."""
    console: str
    """The end of the autopilot's own console log (its failsafe and mode decisions)."""
    pace: float | None = None
    """The autopilot's real speedup over the recorded flight: vehicle seconds per wall second
    (flight.csv's t_s over time_unix_s; None: no samples)."""


def flight_pace(csv_file: Path) -> float | None:
    """Vehicle seconds per wall second over a flight.csv (None: too short to tell)."""
    if not csv_file.exists():
        return None
    samples = read_flight_csv(csv_file)
    t, unix = samples.t_s, samples.time_unix_s
    if len(t) < 2 or unix is None or not np.isfinite(unix).all() or unix[-1] <= unix[0]:
        return None
    return float(t[-1] - t[0]) / float(unix[-1] - unix[0])


def fly_on_autopilot(mission_path: Path, autopilot: str, out_dir: Path, *extra: str,
                     timeout_s: float = 400.0,
                     interrupt: tuple[signal.Signals, float] | None = None,
                     pause: tuple[float, float] | None = None,
                     abort: float | None = None,
                     commands: list[tuple[dict[str, object], float]] | None = None,
                     params: dict[str, float] | None = None,
                     ) -> AutopilotFlight:
    """`gcs-planner fly` on the real autopilot; the report goes to out_dir. interrupt (signal,
    wall seconds): send it that long after the flight starts following the path (offboard) or
    flying the mission. pause (after, for: wall seconds): with a Mosquitto of its own in the
    namespace, send an MQTT pause that long after the flight starts, and resume after the
    second. abort (wall seconds): so, an MQTT abort that long after the flight starts.
    commands: (payload, wall seconds after the one before) published so (a zone, a goto).
    params: the autopilot's parameters set at boot (e.g. ArduPilot's SIM_WIND_*)."""
    speedup = SPEEDUP[autopilot]
    console = out_dir / "autopilot.log"
    command = (f'{sys.executable} -m gcs_planner fly --mission {mission_path} '
               f'--connect "$AUTOPILOT_URL" --speedup {speedup} --report {out_dir / "report"} '
               + " ".join(extra))
    # This file, run inside the namespace, starts `fly` and signals or pauses it.
    if pause is not None:
        commands = [({"command": "pause"}, pause[0]), ({"command": "resume"}, pause[1])]
    elif abort is not None:
        commands = [({"command": "abort"}, abort)]
    if interrupt is not None:
        command = f"{sys.executable} {__file__} {int(interrupt[0])} {interrupt[1]} {command}"
    elif commands is not None:
        schedule = out_dir / "commands.json"
        schedule.write_text(json.dumps(commands))
        command = f"{sys.executable} {__file__} commands {schedule} {out_dir} {command}"
    fly = f'{command}; code=$?; tail -40 "$AUTOPILOT_LOG" > {console}; exit $code'
    # PX4 mounts a private /tmp: the wrapper's run folder must live elsewhere.
    env = {**os.environ, "TMPDIR": tempfile.mkdtemp(prefix="ap-", dir="/var/tmp"),
           "COLUMNS": "300", "PYTHONPATH": str(REPO)}
    report_file = out_dir / "report" / "report.json"
    csv_file = out_dir / "report" / "flight.csv"
    retried = ""
    try:
        # Tried once more on a freshly booted autopilot: the real PX4 now and then never
        # climbs after an accepted take-off (docs/autopilots.md), and a loaded machine may
        # slow it below its speedup, where the timing targets no longer mean anything.
        for _attempt in range(2):
            shutil.rmtree(out_dir / "report", ignore_errors=True)
            boot = [item for name, value in (params or {}).items()
                    for item in ("--param", f"{name}={value:g}")]
            result = subprocess.run([str(WRAPPER), autopilot, boot_home(mission_path),
                                     "--speedup", str(speedup), *boot, "--", "sh", "-c", fly],
                                    cwd=REPO, env=env, capture_output=True, text=True,
                                    timeout=timeout_s)
            pace = flight_pace(csv_file)
            if NEVER_TOOK_OFF in result.stdout + result.stderr:
                retried = "flown again: the first never took off\n"
            elif pace is not None and pace < SLOW_PACE * speedup:
                retried = (f"flown again: the first ran at speedup {pace:.2f}, not {speedup}\n")
            else:
                break
    finally:
        shutil.rmtree(env["TMPDIR"], ignore_errors=True)
    report = json.loads(report_file.read_text()) if report_file.exists() else None
    if report is not None:
        report["autopilot_pace"] = pace  # in the tests' messages beside the figures it explains
    return AutopilotFlight(
        result.returncode, result.stdout + result.stderr + retried, report,
        np.loadtxt(csv_file, delimiter=",", skiprows=1, usecols=(1, 2, 3), ndmin=2)
        if csv_file.exists() else None,
        console.read_text(errors="replace") if console.exists() else "", pace)


FLYING = ("following the path", "flying the mission")
"""Progress lines of `fly` once the vehicle is on its way (offboard, mission)."""


def _echo_until_flying(proc: subprocess.Popen[str]) -> bool:
    """Echo `fly`'s output until it says it is on its way (False: it ended before)."""
    assert proc.stdout is not None
    for line in proc.stdout:
        sys.stdout.write(line)
        if any(flying in line for flying in FLYING):
            return True
    return False


def command_fly(schedule: list[tuple[dict[str, object], float]], workdir: Path,
                command: list[str]) -> int:
    """Run `fly` mirrored to a Mosquitto of its own (the namespace reaches no other); once it
    starts flying, publish each (payload, wall seconds after the one before) of the schedule;
    return its exit code (python autopilots.py commands SCHEDULE.json DIR CMD...)."""
    from gcs_planner.mqtt.protocol import Topics
    from helpers.mqtt_broker import Mosquitto

    broker = Mosquitto(workdir)
    broker.start()
    topic = Topics.of("gcs", "uav1").command
    proc = subprocess.Popen([*command, "--mqtt", broker.url], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        if _echo_until_flying(proc):
            for payload, wait_s in schedule:
                time.sleep(wait_s)
                subprocess.run(["mosquitto_pub", "-p", str(broker.port), "-q", "1", "-t", topic,
                                "-m", json.dumps(payload)], check=True)
                print(f"(sent {payload['command']})", flush=True)
        assert proc.stdout is not None
        for line in proc.stdout:
            sys.stdout.write(line)
        return proc.wait()
    finally:
        broker.kill()


def interrupt_fly(sig: int, after_s: float, command: list[str]) -> int:
    """Run `fly`, echo its output, send it sig after_s wall seconds after it starts flying;
    return its exit code (used inside the autopilot's namespace: python autopilots.py SIG S
    CMD...)."""
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    if _echo_until_flying(proc):
        time.sleep(after_s)
        proc.send_signal(sig)
        print(f"(sent {signal.Signals(sig).name})", flush=True)
    for line in proc.stdout:
        sys.stdout.write(line)
    return proc.wait()


if __name__ == "__main__":
    sys.path.insert(0, str(REPO / "tests"))  # run as a script: `helpers` is beside this file
    if sys.argv[1] == "commands":
        steps = [(payload, float(wait)) for payload, wait in
                 json.loads(Path(sys.argv[2]).read_text())]
        sys.exit(command_fly(steps, Path(sys.argv[3]), sys.argv[4:]))
    sys.exit(interrupt_fly(int(sys.argv[1]), float(sys.argv[2]), sys.argv[3:]))
