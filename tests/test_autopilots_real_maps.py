"""The real maps on the real autopilots (issue 20, item 9): Helsinki (OpenStreetMap) on PX4 SITL
and Delft (lidar) on ArduPilot Copter SITL, both modes, each booted at the real place: the
start's lat/lon at its ground's AMSL, the map's z = 0 (helpers.autopilots.boot_home).

The autopilots simulate no buildings and no terrain (flat ground at the boot altitude), so
the clearance is judged against the map: the flown track's least distance to the map's matter
(the ground included), outside the vertical take-off and landing legs. Targets as for the
picture maps (tests/test_autopilots.py, issue 9).
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import pytest
from helpers import MISSIONS
from helpers.autopilots import AutopilotFlight, closest_approach, fly_on_autopilot, unavailable

from gcs_planner.mission import load_mission

pytestmark = [pytest.mark.autopilots,
              pytest.mark.skipif(unavailable() is not None, reason=unavailable() or "")]

AUTOPILOT = {"helsinki": "px4", "delft": "ardupilot"}
FLIGHTS = [(name, mode) for name in AUTOPILOT for mode in ("offboard", "mission")]
SHORT_OF_TARGETS = {
    ("delft", "mission"):
        "ArduPilot flies each mission leg as its own S-curve from rest to rest (WPNAV_JERK 1 "
        "m/s^3), overlapped only at the corners: Delft's mission skims treetops and roof edges "
        "at the bare clearance, where its legs are 1 m apart (11 of 17), each flown in 1.5-2.7 s "
        "at 0.4-0.6 m/s; the plan, timed on the smooth path, expects 3-5 m/s there. Measured "
        "2026-12-24: 67.4 s of a planned 33.5 s (2.01 x), max cross-track 0.27 m."}
"""(mission, mode) -> why the flight misses the time target: expected to fail until fixed (a pass
is reported as XPASS, not hidden). Only the time target: goal and clearance are tested apart."""


@functools.cache
def flight(name: str, mode: str) -> AutopilotFlight:
    """Each flight once per session (the tests below read the same one)."""
    out = Path(tempfile.mkdtemp(prefix=f"{name}-{mode}-"))
    return fly_on_autopilot(MISSIONS / f"{name}.yaml", AUTOPILOT[name], out, "--mode", mode)


@pytest.mark.parametrize("name, mode", FLIGHTS)
def test_reaches_the_goal_at_the_real_place(name: str, mode: str) -> None:
    f = flight(name, mode)
    assert f.returncode == 0, f.output[-2500:] + "\nautopilot:\n" + f.console[-1500:]
    assert f.report is not None and f.report["reached_goal"] and f.report["collisions"] == 0


@pytest.mark.parametrize("name, mode", FLIGHTS)
def test_keeps_the_clearance_against_the_map(name: str, mode: str) -> None:
    f = flight(name, mode)
    assert f.report is not None and f.samples is not None, f.output[-2500:]
    mission_path = MISSIONS / f"{name}.yaml"
    # The traverse: the landing from the goal is the vertical leg.
    closest, where = closest_approach(mission_path, f.samples[: f.report["traverse_samples"]])
    assert closest >= load_mission(mission_path).vehicle.clearance_m, (closest, where, f.report)


@pytest.mark.parametrize("name, mode", [
    pytest.param(*f, marks=pytest.mark.xfail(reason=SHORT_OF_TARGETS[f]))
    if f in SHORT_OF_TARGETS else f for f in FLIGHTS])
def test_keeps_the_cross_track_and_time_targets(name: str, mode: str) -> None:
    f = flight(name, mode)
    assert f.report is not None, f.output[-2500:]
    r = f.report
    if mode == "offboard":
        assert r["max_cross_track_m"] <= 1.0, r
        assert r["time_ratio"] <= 1.15, r
    else:
        assert r["time_ratio"] <= 1.25, r
    assert 0.95 * r["planned_length_m"] <= r["flown_length_m"] <= 1.1 * r["planned_length_m"], r
    assert r["energy_wh"] is not None and r["energy_wh"] > 0, r
