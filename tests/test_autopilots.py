"""The real autopilots: every shipped mission on the autopilot it names (env1/env3 PX4 SITL,
env2/env4 ArduPilot Copter SITL), both modes, plus the MAVSDK backend on each, flown as a
user would (`gcs-planner fly --connect $AUTOPILOT_URL`) through ../shared/autopilots.
Skipped, with the reason, where they are absent (as on a user's machine).

Targets (issue 9): goal reached; the flown track keeps the vehicle clearance from the map
outside the vertical take-off and landing legs; offboard max cross-track <= 1.0 m and
traverse <= 1.15 x planned duration; mission mode <= 1.25 x.
"""

from __future__ import annotations

import functools
import re
import signal
import tempfile
from pathlib import Path

import numpy as np
import pytest
from helpers import MISSIONS
from helpers.autopilots import AutopilotFlight, closest_approach_m, fly_on_autopilot, unavailable

from gcs_planner.mission import load_mission

pytestmark = [pytest.mark.autopilots,
              pytest.mark.skipif(unavailable() is not None, reason=unavailable() or "")]

AUTOPILOT = {"env1": "px4", "env2": "ardupilot", "env3": "px4", "env4": "ardupilot"}
FLIGHTS = [(env, mode, "pymavlink") for env in AUTOPILOT for mode in ("offboard", "mission")]
FLIGHTS += [("env3", "offboard", "mavsdk"), ("env2", "mission", "mavsdk")]
SHORT_OF_TARGETS: dict[tuple[str, str, str], str] = {}
"""Flights that miss issue 9's targets, or meet them by a hair: expected to fail until the flight
is fixed; a pass is reported (XPASS), not hidden. Since 2026-12-20, with the follower boosting
PX4's velocity error and PX4 offboard plans timed at 90 % of the top speed and 1.5 m/s^2, the
real PX4 flew env1 offboard at 0.67-0.81 m max cross-track, time 1.07-1.08 (1.00-1.24 m
before). Since 2026-12-24, holding at the path's first point before following (PX4 had
drifted 0.9 m in a take-off climb), env3 offboard flew 0.44-0.84 m, time 1.06-1.09, in 17
flights (both backends; 0.53-1.22 m before)."""


@functools.cache
def flight(env: str, mode: str, backend: str) -> AutopilotFlight:
    """Each flight once per session (the goal and the target tests read the same one)."""
    out = Path(tempfile.mkdtemp(prefix=f"{env}-{mode}-{backend}-"))
    return fly_on_autopilot(MISSIONS / f"{env}.yaml", AUTOPILOT[env], out, "--mode", mode,
                            "--backend", backend)


@pytest.mark.parametrize("env, mode, backend", FLIGHTS)
def test_reaches_the_goal_on_the_real_autopilot(env: str, mode: str, backend: str) -> None:
    f = flight(env, mode, backend)
    assert f.returncode == 0, f.output[-2500:] + "\nautopilot:\n" + f.console[-1500:]
    assert f.report is not None and f.report["reached_goal"] and f.report["collisions"] == 0


@pytest.mark.parametrize("env, mode, backend", [
    pytest.param(*f, marks=pytest.mark.xfail(reason=SHORT_OF_TARGETS[f]))
    if f in SHORT_OF_TARGETS else f for f in FLIGHTS])
def test_keeps_the_clearance_and_the_time_targets(env: str, mode: str, backend: str) -> None:
    f = flight(env, mode, backend)
    assert f.report is not None and f.samples is not None, f.output[-2500:]
    r = f.report
    clearance = load_mission(MISSIONS / f"{env}.yaml").vehicle.clearance_m
    # The traverse: the landing from the goal is the vertical leg (PX4 drifted 2.3 m sideways
    # while landing on env1, so a horizontal radius around the goal does not bound it).
    traverse = f.samples[: r["traverse_samples"]]
    assert closest_approach_m(MISSIONS / f"{env}.yaml", traverse) >= clearance, r
    if mode == "offboard":
        assert r["max_cross_track_m"] <= 1.0, r
        assert r["time_ratio"] <= 1.15, r
    else:
        assert r["time_ratio"] <= 1.25, r
    assert 0.95 * r["planned_length_m"] <= r["flown_length_m"] <= 1.1 * r["planned_length_m"], r
    assert r["energy_wh"] is not None and r["energy_wh"] > 0, r


def _hold_and_after(csv_file: Path, first: int, last: int, after_s: float = 15.0,
                    radius_m: float = 1.5) -> tuple[float, float]:
    """In flight.csv rows first..last-1: the longest stay within radius_m of the point it
    ends at (its vehicle seconds), and the largest cross-track in the after_s that follow it.
    A stay, not a slow run: the real PX4 creeps onto its hold point at 0.2-0.8 m/s, and
    overshoots it after a brake (2026-12-25: 1.3 m/s for 2 s between two slow runs)."""
    rows = np.loadtxt(csv_file, delimiter=",", skiprows=1, usecols=(*range(7), 9), ndmin=2)
    rows = rows[first:last]
    t, position = rows[:, 0], rows[:, 1:4]
    best_s, end = 0.0, 0
    for j in range(len(rows)):
        away = np.flatnonzero(np.linalg.norm(position[:j + 1] - position[j], axis=1) > radius_m)
        begin = int(away[-1]) + 1 if len(away) else 0
        if t[j] - t[begin] > best_s:
            best_s, end = float(t[j] - t[begin]), j
    after = rows[(t > t[end]) & (t <= t[end] + after_s)]
    return best_s, float(after[:, 7].max(initial=0.0))


@pytest.mark.parametrize("env, mode, backend", [("env1", "offboard", "pymavlink"),
                                               ("env2", "mission", "pymavlink"),
                                               ("env2", "mission", "mavsdk")])
def test_an_mqtt_pause_holds_the_real_autopilot_and_resume_flies_on(
        tmp_path: Path, env: str, mode: str, backend: str) -> None:
    """An operator's pause over MQTT mid-flight (a Mosquitto of its own in the autopilot's
    namespace): the vehicle stops and holds (offboard: a position setpoint at its stopping
    point; mission: the autopilot's own hold mode); resume flies on to the goal within the
    targets."""
    mission_path = MISSIONS / f"{env}.yaml"
    f = fly_on_autopilot(mission_path, AUTOPILOT[env], tmp_path, "--mode", mode,
                         "--backend", backend, pause=(4.0, 4.0))
    assert f.returncode == 0, f.output[-2500:] + "\nautopilot:\n" + f.console[-1500:]
    assert "(sent pause)" in f.output and "command: Pause()" in f.output, f.output[-2500:]
    assert "command: Resume()" in f.output, f.output[-2500:]
    r = f.report
    assert r is not None and f.samples is not None and r["reached_goal"], f.output[-2500:]
    assert r["collisions"] == 0
    traverse = f.samples[: r["traverse_samples"]]
    assert closest_approach_m(mission_path, traverse) >= \
        load_mission(mission_path).vehicle.clearance_m, r
    # The hold, away from the take-off and the landing (4 wall seconds: 16-20 of the
    # vehicle's): the real PX4 overshot its stopping point and crept 1-2 m back at up to
    # 0.45 m/s over 14 s, and once wandered within 1.5 m at 0.3-0.81 m/s for 12.4 s.
    held_s, after_m = _hold_and_after(tmp_path / "report" / "flight.csv", 50,
                                      r["traverse_samples"] - 50)
    assert held_s >= 8.0, (held_s, r)
    if mode == "offboard":  # resumed from rest (1.27 m when the reference did not ramp up)
        assert after_m <= 1.0, (after_m, r)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)],
                         ids=["SIGINT", "SIGTERM"])
def test_a_signal_mid_flight_leaves_the_real_px4_landed_where_it_was(
        tmp_path: Path, sig: signal.Signals, code: int) -> None:
    """Ctrl-C or a service manager stopping `fly` while the real PX4 follows the path in
    offboard: the vehicle brakes along the verified path and lands there, its column clear
    (else back over the start), the report of what was flown is written, exit 128 + the signal
    (issue 11, item 5; issue 19)."""
    f = fly_on_autopilot(MISSIONS / "env1.yaml", "px4", tmp_path, "--mode", "offboard",
                         interrupt=(sig, 4.0))
    assert f.returncode == code, f.output[-2500:] + "\nautopilot:\n" + f.console[-1500:]
    here = "interrupted: the column below is clear: landing here" in f.output
    assert f"sent {sig.name}" in f.output and (
        here or "interrupted: back over the start" in f.output), f.output[-2500:]
    assert "Traceback" not in f.output, f.output[-2500:]
    assert f.report is not None and f.samples is not None, f.output[-2500:]
    assert not f.report["reached_goal"] and f.report["collisions"] == 0
    # Landed where it was stopped: on the ground, within a few metres of where it was when the
    # landing began (the last sample more than 2 m up), and never near the goal.
    airborne = np.flatnonzero(f.samples[:, 2] > 2.0)
    assert len(airborne) and f.samples[-1, 2] < 1.0, f.samples[-5:]
    stopped = f.samples[airborne[-1]]
    assert np.linalg.norm(f.samples[-1, :2] - stopped[:2]) < 5.0, (stopped, f.samples[-1])
    assert f.report["flight"]["ending"] == "interrupted"
    assert closest_approach_m(MISSIONS / "env1.yaml", f.samples[:f.report["landing"][
        "first_sample"]] if here else f.samples) >= CLEARANCE_M - 0.5
    goal = np.asarray(load_mission(MISSIONS / "env1.yaml").goal[:2])
    assert np.linalg.norm(f.samples[-1, :2] - goal) > 50.0


CLEARANCE_M = load_mission(MISSIONS / "env2.yaml").vehicle.clearance_m


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_an_abort_over_env2s_ridge_returns_clear_of_it_on_the_real_autopilot(
        tmp_path: Path, autopilot: str) -> None:
    """Issue 19: the autopilot's own return flew through env2's ridge (181 samples inside
    matter on the real ArduPilot). An MQTT abort near the ridge now stops on the verified path,
    flies a verified return to the start and lands there; the track, judged against the map
    (the take-off and landing columns aside), keeps the clearance less 0.5 m."""
    mission_path = MISSIONS / "env2.yaml"
    f = fly_on_autopilot(mission_path, autopilot, tmp_path, "--mode", "offboard",
                         abort=8.0 if autopilot == "ardupilot" else 10.0)
    assert f.returncode == 5, f.output[-2500:] + "\nautopilot:\n" + f.console[-1500:]
    assert "command: Abort()" in f.output and "back over the start: landing" in f.output, \
        f.output[-2500:]
    r = f.report
    assert r is not None and f.samples is not None and not r["reached_goal"]
    assert r["flight"]["ending"] == "abort" and r["segments"][-1]["purpose"] == "return"
    flown = f.samples[:r["landing"]["first_sample"]]  # the landing is judged on its own
    assert closest_approach_m(mission_path, flown) >= CLEARANCE_M - 0.5, r
    assert r["landing"]["drift_m"] < 3.0, r["landing"]
    start = np.asarray(load_mission(mission_path).start[:2])
    assert np.linalg.norm(f.samples[-1, :2] - start) < 3.0 and f.samples[-1, 2] < 1.0


@pytest.mark.parametrize("env", ["env1", "env2"])
def test_the_return_altitude_is_set_before_take_off_and_restored_after(env: str) -> None:
    """Issue 19 item 2 on the flights above (no flight of its own): the preflight line says the
    autopilot's return parameters, and each one changed is restored after the flight."""
    f = flight(env, "offboard", "pymavlink")
    said = next((line for line in f.output.splitlines() if "return altitude" in line), None)
    assert said is not None and "clears matter" in said, f.output[-2500:]
    changed = [name for name, _ in re.findall(r"(RTL_\w+) [-\d.]+ -> ([-\d.]+)", said)]
    restored = next((line for line in f.output.splitlines()
                     if "autopilot parameters restored" in line), "")
    assert all(name in restored for name in changed), (said, restored)
