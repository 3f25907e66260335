"""Link loss mid-flight (issue 11 item 4): the stub drops everything on its links for a while
(`--link-outage START:SECONDS[:down]`, simulated seconds), the agent notices within
link.heartbeat_timeout_s (3 s of vehicle time), holds (no setpoint from a stale position),
waits, resynchronises and resumes, or says the vehicle failed safe and ends with exit 4.
The report records each outage.

Fast tier: the sequencer and the pymavlink backend against the stub on virtual time (see
test_flight_virtual). e2e: `gcs-planner fly --connect udpin://` and a stub process over UDP,
with both backends.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import MISSIONS, REPO
from helpers.virtual_flight import fly_virtual, until_status, world_and_plan

from gcs_planner.errors import FlightError, LinkError
from gcs_planner.flight.channel import LocalChannel
from gcs_planner.flight.vehicles import free_udp_port
from gcs_planner.mqtt import Abort
from sitl_stub import SitlSettings

OUTAGE_AT_S, OUTAGE_S = 40.0, 10.0
OUTAGE = ("--link-outage", f"{OUTAGE_AT_S:g}:{OUTAGE_S:g}")
OUTAGE_SITL = SitlSettings(link_outages=((OUTAGE_AT_S, OUTAGE_S, False),))


def check_outage(outage: dict, mode_after: str, action: str,
                 at_s: float = OUTAGE_AT_S) -> None:
    """Detected within 3 s of vehicle time of the cut, lasted as long as it, said what was
    done."""
    assert abs(outage["start_s"] - at_s) < 0.1, outage
    assert outage["start_s"] + outage["detected_after_s"] <= at_s + 3.0, outage
    assert abs(outage["duration_s"] - OUTAGE_S) < 0.5, outage
    assert outage["mode_after"] == mode_after and action in outage["action"], outage


def gap(t: np.ndarray) -> tuple[int, int]:
    """Indices of the samples either side of the outage."""
    before = int(np.flatnonzero(t < OUTAGE_AT_S + 0.5)[-1])
    return before, before + 1


def test_offboard_holds_through_an_outage_then_reenters_offboard_and_reaches_the_goal() -> None:
    """PX4 fails safe into a hold when the setpoints stop reaching it (COM_OF_LOSS_T 1 s,
    COM_OBL_RC_ACT hold); the agent takes it back into OFFBOARD and finishes the path."""
    outcome, lines, channel = fly_virtual(*world_and_plan("env3", "offboard"),
                                          sitl=OUTAGE_SITL)
    r = outcome.report
    assert r.reached_goal and r.collisions == 0, lines[-5:]
    assert r.goal_error_m <= 1.0 and r.max_cross_track_m <= 1.0, r
    (outage,) = r.link_outages
    check_outage(outage, "AUTO.LOITER", "offboard re-entered, following resumed")
    assert any(line.startswith("link lost in offboard") for line in lines)
    assert any(s["phase"] == "link_lost" and "link lost" in s["error"]
               for s in channel.statuses)
    assert channel.statuses[-1]["phase"] == "done"


def test_a_downlink_outage_sends_a_hold_not_the_last_command() -> None:
    """Only the vehicle's messages are lost: it still hears the agent, stays in OFFBOARD and
    must not fly on with the command of before the loss: a hold within STALE_POSITION_S
    (0.5 s) of the last position, well before the loss is declared (2-3 s), then braking."""
    world, plan = world_and_plan("env3", "offboard")
    outcome, lines, _ = fly_virtual(world, plan, sitl=SitlSettings(
        link_outages=((OUTAGE_AT_S, OUTAGE_S, True),)))
    r = outcome.report
    assert r.reached_goal and r.collisions == 0, lines[-5:]
    (outage,) = r.link_outages
    check_outage(outage, "OFFBOARD", "stayed in offboard: following resumed")
    before, after = gap(outcome.samples.t_s)
    moved = np.linalg.norm(outcome.samples.position[after] - outcome.samples.position[before])
    speed = np.linalg.norm(outcome.samples.velocity[before])
    braking_m = speed**2 / (2 * world.mission.vehicle.max_accel_m_s2)
    assert speed > 3.0 and moved < 1.0 * speed + braking_m, (speed, moved, braking_m)


def test_a_mission_flies_on_through_an_outage_and_is_monitored_to_its_end() -> None:
    outcome, lines, _ = fly_virtual(*world_and_plan("env3", "mission"), sitl=OUTAGE_SITL)
    r = outcome.report
    assert r.reached_goal and r.collisions == 0, lines[-5:]
    (outage,) = r.link_outages
    check_outage(outage, "AUTO.MISSION", "kept monitoring the mission")
    before, after = gap(outcome.samples.t_s)  # the vehicle flew on meanwhile
    moved = np.linalg.norm(outcome.samples.position[after] - outcome.samples.position[before])
    assert moved > 30.0, moved


def test_a_vehicle_that_failed_safe_into_a_landing_ends_the_flight_with_exit_4(
        tmp_path: Path) -> None:
    # At 50 s, not 40: there the failsafe landing ends on open ground (from 40 s it came down
    # by a building's edge, and the stub's land detector called it landed 9 m up).
    with pytest.raises(LinkError, match="failed safe into AUTO.LAND") as caught:
        fly_virtual(*world_and_plan("env3", "offboard"),
                    sitl=SitlSettings(link_outages=((50.0, OUTAGE_S, False),),
                                      offboard_loss="land"),
                    report_dir=tmp_path)
    assert caught.value.exit_code == 4
    report = json.loads((tmp_path / "report.json").read_text())
    assert not report["reached_goal"]
    (outage,) = report["link_outages"]
    check_outage(outage, "AUTO.LAND", "watched it land", at_s=50.0)
    rows = np.loadtxt(tmp_path / "flight.csv", delimiter=",", skiprows=1, usecols=(1, 2, 3))
    assert rows[-1, 2] < 1.0  # the report covers the failsafe landing


def test_a_gap_in_the_heartbeats_before_arming_is_waited_out() -> None:
    """Nothing is armed during preflight: a 6 s silence there (a busy sped-up PX4 went quiet
    for its 3 s timeout while it started) is waited out, and the flight goes on (to its fence
    upload, where an abort ends it on the ground)."""
    async def abort_at_the_fence(channel: LocalChannel) -> None:
        await until_status(channel, "fence")
        await channel.commands.put(Abort())

    lines: list[str] = []
    with pytest.raises(FlightError, match="no position samples"):  # nothing was flown
        fly_virtual(*world_and_plan("env1", "offboard"), during=abort_at_the_fence, lines=lines,
                    sitl=SitlSettings(link_outages=((0.5, 6.0, False),)))
    assert any(line.startswith("aborted before the take-off") for line in lines), lines[-5:]


@pytest.mark.e2e
@pytest.mark.parametrize("backend, mode", [("pymavlink", "offboard"), ("mavsdk", "offboard"),
                                           ("pymavlink", "mission")])
def test_fly_over_udp_rides_out_an_outage(tmp_path: Path, backend: str, mode: str) -> None:
    """The real user path, as with PX4 SITL: `gcs-planner fly --connect udpin://...`, and a
    stub process (speedup 10) sending to it that cuts its link. The stub starts once the
    plan is made, so its clock (the outage's) starts as the agent starts listening."""
    port = free_udp_port()
    fly = subprocess.Popen(
        [sys.executable, "-m", "gcs_planner", "fly", "--mission", str(MISSIONS / "env3.yaml"),
         "--connect", f"udpin://127.0.0.1:{port}", "--backend", backend, "--mode", mode,
         "--speedup", "10", "--report", str(tmp_path / "report")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    seen = []
    for line in fly.stdout:
        seen.append(line)
        if line.startswith("plan:"):
            break
    stub = subprocess.Popen(
        [sys.executable, "-m", "sitl_stub", "--mavlink", f"udpout://127.0.0.1:{port}",
         "--mission", str(MISSIONS / "env3.yaml"), "--speedup", "10", *OUTAGE],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO)
    try:
        out, _ = fly.communicate(timeout=240)
    finally:
        fly.kill()
        stub.terminate()
        stub.wait(timeout=10)
    text = " ".join(("".join(seen) + out).split())
    assert fly.returncode == 0, text[-3000:]
    assert "link lost" in text and "link back after" in text, text[-3000:]
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["reached_goal"] and report["collisions"] == 0
    (outage,) = report["link_outages"]
    assert abs(outage["start_s"] - OUTAGE_AT_S) < 1.0, outage
    # Detection: 3 s of vehicle time (the floor, 0.2 s of wall time, is 2 s at speedup 10).
    assert outage["start_s"] + outage["detected_after_s"] <= OUTAGE_AT_S + 3.5, outage
