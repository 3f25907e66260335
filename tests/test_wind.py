"""Wind in the plan (issue 22): the ground speed the airspeed limit leaves, the costs and the
time law built on it, the height profile a lower route wins with, the refusal of a wind the
vehicle cannot hold, and the built-in SITL flying the mission's wind."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from helpers import run_cli
from helpers.plan_maps import blocks, mission_file, world_of

from gcs_planner.core.objective import cost_model, profile_energy_j
from gcs_planner.core.timing import time_parameterize
from gcs_planner.core.wind import CALM, Wind, max_ground_speed, wind_from_bearing
from gcs_planner.errors import MissionError
from gcs_planner.flight import FlyOptions
from gcs_planner.flight.vehicles import sitl_settings
from gcs_planner.link.clock import VehicleClock
from gcs_planner.plan.pipeline import plan_path

EAST_WIND = Wind(*wind_from_bearing(8.0, 270.0))  # from the west: blows towards the east


def test_the_ground_speed_is_what_the_airspeed_limit_leaves() -> None:
    directions = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    wind = np.tile(EAST_WIND.at(0.0), (3, 1))
    # Downwind capped by the ground-speed limit, upwind 10 - 8, across sqrt(10^2 - 8^2).
    assert max_ground_speed(directions, wind, 10.0, 12.0) == pytest.approx([12.0, 2.0, 6.0])
    assert max_ground_speed(directions, wind, 7.5, 12.0)[1] == 0.0  # blown back
    assert wind_from_bearing(5.0, 90.0) == pytest.approx((-5.0, 0.0))
    assert Wind(*wind_from_bearing(5.0, 30.0)).from_deg == pytest.approx(30.0)


@pytest.mark.parametrize("objective", ["time", "energy"])
def test_a_wind_that_does_not_change_with_height_keeps_the_triangle_inequality(
        objective: str) -> None:
    """The any-angle searches rely on it: no detour is cheaper than the straight segment."""
    model = cost_model(objective, 8.0, 3.0, 2.0, max_airspeed_m_s=10.0, wind=EAST_WIND)
    rng = np.random.default_rng(1)
    a, b, c = (rng.uniform(0, 100, (2000, 3)) for _ in range(3))
    direct = model.costs(a, c)
    assert (direct <= model.costs(a, b) + model.costs(b, c) + 1e-9).all()


@pytest.mark.parametrize("objective", ["time", "energy"])
def test_the_guidance_heuristic_bounds_every_height_and_direction(objective: str) -> None:
    """The wind's gauge (wind_facets) is at most the cost of any horizontal displacement at
    any height of a sqrt profile: the heuristic's floor stays admissible."""
    wind = Wind(*wind_from_bearing(8.0, 40.0), profile="sqrt", reference_height_m=60.0,
                ground_z_m=10.0)
    model = cost_model(objective, 8.0, 3.0, 2.0, max_airspeed_m_s=10.0, wind=wind)
    facets = model.wind_facets
    assert len(facets) >= 8
    rng = np.random.default_rng(2)
    angle = rng.uniform(0, 2 * np.pi, 5000)
    distance = rng.uniform(1, 200, 5000)
    d = np.stack([np.cos(angle) * distance, np.sin(angle) * distance, np.zeros(5000)], axis=1)
    a = np.zeros((5000, 3))
    a[:, 2] = rng.uniform(10, 100, 5000)
    gauge = ((facets[:, None, :2] * d[None, :, :2]).sum(axis=2) / facets[:, 2, None]).max(0)
    cost = model.costs(a, a + d)
    assert (gauge <= cost).all()
    assert (gauge / distance >= 0.8 * (cost / distance).min()).all()  # not a trivial bound
    assert 0 < model.least_cost_per_m() <= (cost / distance).min()


def test_the_time_law_flies_into_a_headwind_at_what_is_left() -> None:
    line = np.array([[0.0, 0.0, 10.0], [400.0, 0.0, 10.0]])
    calm = time_parameterize(line, 8.0, 3.0, 2.0, 3.0)
    assert calm.duration_s == time_parameterize(line, 8.0, 3.0, 2.0, 3.0, wind=CALM).duration_s
    upwind = time_parameterize(line[::-1], 8.0, 3.0, 2.0, 3.0, max_airspeed_m_s=10.0,
                               wind=EAST_WIND)
    downwind = time_parameterize(line, 8.0, 3.0, 2.0, 3.0, max_airspeed_m_s=10.0,
                                 wind=EAST_WIND)
    assert upwind.speed_m_s.max() == pytest.approx(2.0)
    assert upwind.duration_s == pytest.approx(400.0 / 2.0, rel=0.01)
    assert downwind.duration_s == pytest.approx(calm.duration_s)  # the ground-speed limit


def test_a_lower_route_wins_against_a_headwind_that_grows_with_height() -> None:
    """Blocks between start and goal, a headwind stronger higher up (ArduPilot's sqrt
    profile): the time and energy objectives fly lower than the length one, and each beats
    it on its own criterion (its timed profile's duration, the power model's energy over
    it), in the same wind."""
    heights = blocks(7)  # up to 30 m: over them the headwind leaves 1-2 m/s, at 8 m 5.4
    wind = {"speed_m_s": 9.0, "from_deg": 90.0, "profile": "sqrt", "reference_height_m": 30.0}
    plans = {}
    for objective in ("length", "time", "energy"):
        world = world_of(heights, (3.0, 45.0, 8.0), (136.0, 45.0, 8.0), wind=wind,
                         planner={"objective": objective})
        m = world.mission
        plans[objective] = plan_path(world, np.array(m.start), np.array(m.goal), seed=1)
    air = {"max_airspeed_m_s": 10.0, "wind": plans["length"].wind}
    assert plans["length"].wind.profile == "sqrt" and not plans["length"].wind.calm

    def energy(plan) -> float:
        return profile_energy_j(plan.timed.points, plan.timed.t_s, wind=air["wind"])

    def seconds(plan) -> float:
        return plan.timed.duration_s

    def mean_height(plan) -> float:
        return float(plans[plan].waypoints[:, 2].mean())

    assert seconds(plans["time"]) < seconds(plans["length"])
    assert energy(plans["energy"]) < energy(plans["length"])
    assert mean_height("time") < mean_height("length")
    assert mean_height("energy") < mean_height("length")


def test_a_wind_over_what_the_vehicle_holds_is_refused_in_one_line(tmp_path) -> None:
    mission = mission_file(tmp_path, blocks(7), "[3, 45, 8]", "[136, 45, 8]")
    for command in ("plan", "check"):
        done = run_cli(command, "--mission", mission, "--wind", "9.5,90")
        assert done.returncode == 2, done.stderr
        line = done.stderr.strip()
        assert "\n" not in line and "Traceback" not in line
        assert "wind 9.5 m/s from 90 degrees at the start" in line
        assert "vehicle.max_airspeed_m_s 10" in line, line
    done = run_cli("plan", "--mission", mission, "--wind", "8")
    assert done.returncode == 2 and "SPEED,FROM_DEG" in done.stderr
    done = run_cli("check", "--mission", mission, "--wind", "8.5,90")
    assert done.returncode == 0 and "wind 8.5 m/s from 90 degrees (uniform)" in done.stdout


def test_the_refusal_names_the_height_where_a_growing_wind_is_too_strong() -> None:
    """Calm enough at the start and the goal, too strong over the blocks' tops."""
    wind = {"speed_m_s": 11.0, "from_deg": 90.0, "profile": "sqrt", "reference_height_m": 30.0}
    world = world_of(np.full((40, 60), 0.0, np.float32), (3.0, 20.0, 5.0), (56.0, 20.0, 5.0),
                     wind=wind)
    m = world.mission
    plan_path(world, np.array(m.start), np.array(m.goal))  # low: 4.5 m/s
    with pytest.raises(MissionError, match=r"wind 11\.0 m/s from 90 degrees at the goal "
                                           r"\(36 m above the take-off\)"):
        plan_path(world, np.array(m.start), np.array([56.0, 20.0, 36.0]))


def test_the_built_in_sitl_flies_the_mission_wind(tmp_path) -> None:
    mission = world_of(np.zeros((20, 20), np.float32), (3, 3, 5), (15, 15, 5),
                       wind={"speed_m_s": 6.0, "from_deg": 200.0, "profile": "sqrt",
                             "reference_height_m": 40.0},
                       link={"flavor": "ardupilot"}).mission
    settings = sitl_settings(mission, FlyOptions(), VehicleClock(1.0))
    assert settings.wind == (6.0, 200.0, 0.0)
    assert settings.params["SIM_WIND_T"] == 0.0 and settings.params["SIM_WIND_T_ALT"] == 40.0
    uniform = mission.with_overrides(wind={"profile": "uniform"}, link={"flavor": "px4"})
    settings = sitl_settings(uniform, FlyOptions(), VehicleClock(1.0))
    assert settings.wind == (6.0, 200.0, 0.0) and "SIM_WIND_T" not in settings.params
    assert math.isclose(uniform.wind.speed_m_s, 6.0)


DRAG_FUSION = {"EK3_DRAG_BCOEF_X": 20.0, "EK3_DRAG_BCOEF_Y": 20.0, "EK3_DRAG_MCOEF": 0.2}


def _fly_in_autopilot_wind(folder, flavor: str, params: dict[str, float]):
    """An open map flown with `wind: autopilot` on virtual time, 6 m/s blowing from the east
    (a headwind to the goal) in the stub, no height profile."""
    from helpers.virtual_flight import fly_virtual

    from gcs_planner.mission import load_mission
    from gcs_planner.plan.world import load_world
    from sitl_stub import SitlSettings

    extra = f"link:\n  flavor: {flavor}\nwind: autopilot\n"
    world = load_world(load_mission(mission_file(folder, np.zeros((40, 80), np.float32),
                                                 "[5, 20, 8]", "[72, 20, 8]", extra)))
    return fly_virtual(world, sitl=SitlSettings(wind=(6.0, 90.0, 0.0), params=params))


def test_wind_autopilot_plans_again_in_the_estimate_and_flies_to_its_time(tmp_path) -> None:
    """ArduPilot with EKF3 drag fusion reports the wind hovering over the start: the flight is
    planned again in it (a headwind: about 4 m/s over the ground, not 8) and flown in that
    plan's time; the calm plan would have been flown in 2.3 x its own."""
    outcome, lines, _ = _fly_in_autopilot_wind(tmp_path, "ardupilot",
                                               {**DRAG_FUSION, "SIM_WIND_T": 1.0})
    said = next(line for line in lines if "planning in it" in line)
    found = re.search(r"wind: autopilot: ([\d.]+) m/s from ([\d.]+) degrees", said)
    assert found is not None, said
    speed, bearing = float(found[1]), float(found[2])
    assert abs(speed - 6.0) < 0.5 and abs(bearing - 90.0) < 5.0, said
    r = outcome.report
    assert r.reached_goal and r.collisions == 0
    assert not outcome.plan.wind.calm and outcome.plan.timed.speed_m_s.max() < 4.5
    assert r.time_ratio <= 1.15 and r.max_cross_track_m <= 1.0, r


def test_wind_autopilot_without_an_estimate_flies_the_calm_plan_and_says_so(tmp_path) -> None:
    outcome, lines, _ = _fly_in_autopilot_wind(tmp_path, "px4", {})
    assert any("no settled estimate in 30 s" in line and "calm air" in line for line in lines)
    assert outcome.report.reached_goal and outcome.plan.wind.calm


def test_wind_autopilot_is_refused_in_mission_mode(tmp_path) -> None:
    mission = mission_file(tmp_path, blocks(7), "[3, 45, 8]", "[136, 45, 8]",
                           "wind: autopilot\nlink:\n  mode: mission\n")
    done = run_cli("check", "--mission", mission)
    assert done.returncode == 2 and "wind: autopilot needs link.mode offboard" in done.stderr
