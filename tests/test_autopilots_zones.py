"""A keep-out zone dropped over MQTT across the path ahead, on the real autopilots (issue 21):
env1 on the real PX4 in offboard (replanned and taken over in motion), env2 on the real
ArduPilot and env1 on the real PX4 in mission mode (the new mission uploaded while flying and
made current). Judged from flight.csv, independently of the planner: goal reached, no sample
within the clearance of the zone, no stop at the hand-over: in offboard and on PX4's mission
the speed stays above half the speed before it; ArduPilot, which re-initialises its waypoint
controller when the mission changes under it, slowed from 8 to 2.5 m/s and flew on
(docs/zones.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import MISSIONS
from helpers.autopilots import SPEEDUP, fly_on_autopilot, placed_world, unavailable

from gcs_planner.mission.zones import ZoneSettings
from gcs_planner.plan.pipeline import plan_path
from gcs_planner.plan.world import place_zone, zone_distance

pytestmark = [pytest.mark.autopilots,
              pytest.mark.skipif(unavailable() is not None, reason=unavailable() or "")]

AUTOPILOT = {"env1": "px4", "env2": "ardupilot"}


@pytest.mark.parametrize("env, mode", [("env1", "offboard"), ("env2", "mission"),
                                       ("env1", "mission")])
def test_a_zone_across_the_path_is_flown_around_on_the_real_autopilot(
        tmp_path: Path, env: str, mode: str) -> None:
    mission_path = MISSIONS / f"{env}.yaml"
    world = placed_world(mission_path)
    mission = world.mission
    plan = plan_path(world, np.asarray(mission.start), np.asarray(mission.goal))
    # On the path 60 % of the way, dropped when the vehicle is about a quarter of the way.
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(plan.waypoints, axis=0),
                                                        axis=1))])
    x, y, _ = plan.waypoints[int(np.searchsorted(s, 0.6 * s[-1]))]
    settings = ZoneSettings(id="crane-3", circle={"center": [float(x), float(y)],
                                                  "radius_m": 12.0})
    payload = {"command": "zone", "id": "crane-3",
               "circle": {"center": [float(x), float(y)], "radius_m": 12.0}}
    after_s = 0.25 * plan.timed.duration_s / SPEEDUP[AUTOPILOT[env]]
    f = fly_on_autopilot(mission_path, AUTOPILOT[env], tmp_path, "--mode", mode,
                         commands=[(payload, after_s)])
    assert f.returncode == 0, f.output[-3000:] + "\nautopilot:\n" + f.console[-1500:]
    acks = [line for line in f.output.splitlines() if line.startswith("zone: ")]
    assert acks and "crosses the path" in acks[0] and "replanned" in acks[0], f.output[-3000:]
    r = f.report
    assert r is not None and f.samples is not None and r["reached_goal"], f.output[-3000:]
    assert r["collisions"] == 0
    traverse = f.samples[: r["traverse_samples"]]
    zone = place_zone(world, settings)
    assert zone_distance(world, zone, traverse).min() >= mission.vehicle.clearance_m, acks
    reasons = [segment["reason"] for segment in r["segments"]]
    assert reasons == ["start", "zone crane-3"], r["segments"]
    rows = np.loadtxt(tmp_path / "report" / "flight.csv", delimiter=",", skiprows=1,
                      usecols=(0, 4, 5, 6), ndmin=2)
    at = r["segments"][1]["first_sample"]
    t, speed = rows[:, 0], np.linalg.norm(rows[:, 1:4], axis=1)
    before = speed[(t >= t[at] - 6.0) & (t < t[at] - 2.0)].mean()
    around = speed[(t >= t[at] - 2.0) & (t <= t[at] + 5.0)]
    print(f"{env} {mode}: {acks[0]}; speed before {before:.2f} m/s, at the hand-over "
          f"{around.min():.2f}-{around.max():.2f} m/s; closest to the zone "
          f"{zone_distance(world, zone, traverse).min():.2f} m")
    if mode == "offboard" or AUTOPILOT[env] == "px4":
        assert around.min() > 0.5 * before, (around.min(), before, acks[0])
    else:  # ArduPilot re-initialises its waypoint controller on the new mission: it slows
        assert around.min() > 1.0, (around.min(), before, acks[0])  # (8 -> 2.5 m/s), no stop
