"""Flying in wind on the real ArduPilot Copter SITL (issue 22, item 3): its SIM_WIND_* set
at boot to 8 m/s of steady wind with 2 m/s of turbulence (no height profile: SIM_WIND_T 1),
the same wind planned (`fly --wind`). Targets: offboard max cross-track <= 1.0 m and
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
    the south: the plan is timed at the ground speed the wind leaves, and flown so (measured
    2026-12-25: 1.013 x and 0.30 m; 1.047 x)."""
    mission_path = MISSIONS / f"{env}.yaml"
    f = fly_on_autopilot(mission_path, "ardupilot", tmp_path, "--mode", mode,
                         "--wind", f"{WIND_M_S:g},{from_deg:g}", timeout_s=600.0,
                         params={"SIM_WIND_SPD": WIND_M_S, "SIM_WIND_DIR": from_deg,
                                 "SIM_WIND_TURB": TURBULENCE_M_S, "SIM_WIND_T": 1})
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
