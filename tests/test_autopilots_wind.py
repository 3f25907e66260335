"""Flying in wind on the real ArduPilot Copter SITL (issue 22, item 3): its SIM_WIND_* set
at boot to 8 m/s with 2 m/s of turbulence, in its own height profile (SIM_WIND_T 0, as it
ships: sqrt(height / 60 m) below 60 m, so calm at the ground, where its land detector needs
it: with SIM_WIND_T 1 every flight touched down and never disarmed), the same wind planned
(the mission's `wind:`, profile sqrt). Targets: offboard max cross-track <= 1.0 m and
traverse <= 1.15 x its plan, mission mode <= 1.25 x, the clearance kept."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import MISSIONS
from helpers.autopilots import closest_approach_m, fly_on_autopilot, unavailable

from gcs_planner.mission import load_mission

pytestmark = [pytest.mark.autopilots,
              pytest.mark.skipif(unavailable() is not None, reason=unavailable() or "")]

WIND_M_S, TURBULENCE_M_S = 8.0, 2.0


@pytest.mark.parametrize("env, mode, from_deg", [("env2", "offboard", 90.0),
                                                  ("env4", "mission", 180.0)])
def test_a_planned_wind_is_flown_within_the_targets(tmp_path: Path, env: str, mode: str,
                                                    from_deg: float) -> None:
    """env2 offboard into a headwind (from the east), env4 in mission mode with the wind from
    the south: the plan is timed at the ground speed the wind leaves at each height, and
    flown so."""
    shipped = MISSIONS / f"{env}.yaml"
    mission_path = tmp_path / f"{env}-wind.yaml"
    mission_path.write_text(
        shipped.read_text().replace("image: ", f"image: {MISSIONS}/")
        + f"wind: {{speed_m_s: {WIND_M_S:g}, from_deg: {from_deg:g}, profile: sqrt}}\n")
    f = fly_on_autopilot(mission_path, "ardupilot", tmp_path, "--mode", mode,
                         timeout_s=600.0,
                         params={"SIM_WIND_SPD": WIND_M_S, "SIM_WIND_DIR": from_deg,
                                 "SIM_WIND_TURB": TURBULENCE_M_S, "SIM_WIND_T": 0})
    assert f.returncode == 0, f.output[-2500:] + "\nautopilot:\n" + f.console[-1500:]
    r = f.report
    assert r is not None and f.samples is not None and r["reached_goal"], f.output[-2500:]
    traverse = f.samples[: r["traverse_samples"]]
    assert closest_approach_m(mission_path, traverse) >= \
        load_mission(mission_path).vehicle.clearance_m, r
    if mode == "offboard":
        assert r["max_cross_track_m"] <= 1.0, r
        assert r["time_ratio"] <= 1.15, r
    else:
        assert r["time_ratio"] <= 1.25, r
