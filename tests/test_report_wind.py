"""The report in wind (issue 22, item 4): the autopilot's wind estimate (ArduPilot's WIND once
EKF3 drag fusion is configured; none from PX4, none from ArduPilot without drag fusion, each
with its reason) beside the planned wind; the power model's energy on the airspeed (the
ground velocity less the estimate, else the planned wind) and the plan's own energy, each with
its source; the wind on the flight figure and in the `fly` summary line. Short flights over
an open 80 x 40 m map on the built-in SITL in process on virtual time, and the link's decoding
of WIND and WIND_COV against a peer that sends them."""

from __future__ import annotations

import asyncio
import csv
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli
from helpers.flight import SPEEDUP
from helpers.link_peer import connected, in_virtual_time
from helpers.plan_maps import mission_file
from helpers.virtual_flight import fly_virtual
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs_planner.core.energy import PowerModel
from gcs_planner.core.objective import path_energy_j
from gcs_planner.core.wind import CALM
from gcs_planner.flight import FlightOutcome
from gcs_planner.link import Telemetry, request_wind
from gcs_planner.mission import load_mission
from gcs_planner.plan.world import load_world
from gcs_planner.report.metrics import (
    FLIGHT_CSV_COLUMNS,
    FlightSamples,
    battery_or_model_energy_wh,
)
from gcs_planner.report.plots.flight import WIND_GID, flight_figure
from gcs_planner.report.wind import WindObservations, missing_estimate, wind_summary
from sitl_stub import SitlSettings

DRAG_FUSION = {"EK3_DRAG_BCOEF_X": 20.0, "EK3_DRAG_BCOEF_Y": 20.0, "EK3_DRAG_MCOEF": 0.2}
WIND_M_S, FROM_DEG = 8.0, 90.0  # from the east: a headwind all the way to the goal
START, GOAL = "[5, 20, 8]", "[72, 20, 8]"
CSV_BEFORE_WIND = ("t_s", "x", "y", "z", "vx", "vy", "vz", "yaw_deg", "mode", "cross_track_m",
                   "cmd_vx", "cmd_vy", "cmd_vz", "lat_deg", "lon_deg", "alt_amsl_m",
                   "time_unix_s")
"""flight.csv's columns before the wind's: readers index them, so they never move."""

Flown = tuple[FlightOutcome, list[str], Path]


@pytest.fixture(scope="module")
def fly_open_map(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Flown]:
    """fly(flavor, wind_m_s, params): the open map flown on virtual time in that wind (from
    FROM_DEG; 0: calm) with those autopilot parameters at boot, each case once per module."""
    flown: dict[tuple, Flown] = {}

    def fly(flavor: str, wind_m_s: float, params: dict[str, float] | None = None) -> Flown:
        key = (flavor, wind_m_s, tuple(sorted((params or {}).items())))
        if key not in flown:
            folder = tmp_path_factory.mktemp(f"{flavor}-{wind_m_s:g}")
            extra = f"link:\n  flavor: {flavor}\n"
            if wind_m_s:
                extra += f"wind:\n  speed_m_s: {wind_m_s}\n  from_deg: {FROM_DEG}\n"
            world = load_world(load_mission(mission_file(
                folder, np.zeros((40, 80), np.float32), START, GOAL, extra)))
            outcome, lines, _ = fly_virtual(world, sitl=SitlSettings(params=params or {}),
                                            report_dir=folder / "report")
            assert outcome.report.reached_goal and outcome.report.collisions == 0, lines[-5:]
            flown[key] = outcome, lines, folder / "report"
        return flown[key]

    return fly


def read_json(report: Path) -> dict:
    return json.loads((report / "report.json").read_text())


def read_csv(report: Path) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader((report / "flight.csv").open()))
    return rows[0], rows[1:]


def bearing_error_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_ardupilot_with_drag_fusion_reports_its_estimate_beside_the_planned_wind(
        fly_open_map) -> None:
    outcome, _, report = fly_open_map("ardupilot", WIND_M_S, DRAG_FUSION)
    wind = read_json(report)["wind"]
    assert wind["planned"] == {"speed_m_s": 8.0, "from_deg": 90.0, "profile": "uniform",
                               "mean_speed_flown_m_s": 8.0}
    estimated = wind["estimated"]
    assert estimated is not None and wind["estimate_missing"] is None, wind
    assert estimated["source"] == "WIND" and estimated["samples"] >= 20  # 1 Hz, 30+ s
    assert estimated["mean_speed_m_s"] == pytest.approx(WIND_M_S, abs=2.0)
    assert estimated["max_speed_m_s"] >= estimated["mean_speed_m_s"]
    assert bearing_error_deg(estimated["from_deg"], FROM_DEG) <= 10.0
    # Within the recorded flight, on its clock.
    t = outcome.samples.t_s
    assert t[0] <= estimated["first_s"] < estimated["last_s"] <= t[-1]
    # flight.csv: the estimate at each sample, in two columns after the others.
    header, rows = read_csv(report)
    assert tuple(header) == FLIGHT_CSV_COLUMNS == (*CSV_BEFORE_WIND, "wind_east_m_s",
                                                   "wind_north_m_s")
    known = np.array([[float(r[-2]), float(r[-1])] for r in rows if r[-2]])
    assert len(known) > 0.5 * len(rows)
    np.testing.assert_allclose(known.mean(axis=0), (-WIND_M_S, 0.0), atol=2.0)  # blows west


def test_the_power_model_takes_the_airspeed_and_the_plan_has_its_own_energy(
        fly_open_map) -> None:
    """Into 8 m/s of headwind the airspeed is the ground speed plus 8: the model's figure
    over the traverse is on it (the estimate's wind), not on the ground speed; the plan's is
    path_energy_j on the plan in the planned wind, more than in calm air."""
    outcome, _, report = fly_open_map("ardupilot", WIND_M_S, DRAG_FUSION)
    energy = read_json(report)["energy"]
    r = outcome.report
    assert energy["flight"] == {"wh": pytest.approx(r.energy_wh, abs=1e-4),
                                "source": r.energy_source}
    traverse = energy["traverse"]
    assert traverse["source"] == "model" and traverse["air"] == "WIND estimate"
    _, rows = read_csv(report)
    n = r.traverse_samples
    t = np.array([float(row[0]) for row in rows[:n]])
    ground = np.array([[float(v) for v in row[4:7]] for row in rows[:n]])
    estimate = np.array([[float(row[-2] or "nan"), float(row[-1] or "nan")] for row in rows[:n]])
    first = np.flatnonzero(~np.isnan(estimate[:, 0]))[0]
    estimate[:first] = estimate[first]  # held before the first estimate, as the report does
    air = ground.copy()
    air[:, :2] -= estimate
    model = PowerModel()
    assert traverse["wh"] == pytest.approx(model.energy_j(t, air) / 3600.0, rel=0.01)
    assert traverse["wh"] > 1.3 * model.energy_j(t, ground) / 3600.0
    plan = outcome.plan
    v = load_mission(Path(r.flight["mission_file"])).vehicle
    in_wind = path_energy_j(plan.waypoints, v.max_speed_m_s, v.max_climb_m_s, v.max_descent_m_s,
                            max_airspeed_m_s=v.max_airspeed_m_s, wind=plan.wind) / 3600.0
    calm = path_energy_j(plan.waypoints, v.max_speed_m_s, v.max_climb_m_s, v.max_descent_m_s,
                         max_airspeed_m_s=v.max_airspeed_m_s, wind=CALM) / 3600.0
    assert energy["plan"] == {"wh": pytest.approx(in_wind, abs=1e-4), "source": "model",
                              "air": "planned wind"}
    assert in_wind > 1.5 * calm


def test_ardupilot_without_drag_fusion_says_it_estimated_no_wind(fly_open_map) -> None:
    """Its WIND of speed 0 from -180 is no estimate, not a calm wind: the model flies in the
    planned wind."""
    outcome, _, report = fly_open_map("ardupilot", WIND_M_S)
    data = read_json(report)
    wind = data["wind"]
    assert wind["planned"]["speed_m_s"] == 8.0 and wind["estimated"] is None
    assert wind["estimate_missing"] == ("ArduPilot reported no estimate: EKF3 drag fusion is off "
                                        "(EK3_DRAG_BCOEF_X/Y)")
    assert data["energy"]["traverse"]["air"] == "planned wind"
    _, rows = read_csv(report)
    assert all(r[-2] == r[-1] == "" for r in rows)


def test_px4_sends_no_wind_cov(fly_open_map) -> None:
    _, _, report = fly_open_map("px4", WIND_M_S)
    wind = read_json(report)["wind"]
    assert wind["planned"]["from_deg"] == 90.0
    assert wind["estimated"] is None and wind["estimate_missing"] == "PX4 sends no WIND_COV"


def test_a_calm_flight_reports_no_planned_wind(fly_open_map) -> None:
    outcome, _, report = fly_open_map("ardupilot", 0.0)
    data = read_json(report)
    assert data["wind"]["planned"] is None and data["wind"]["estimated"] is None
    assert data["energy"]["traverse"]["air"] == data["energy"]["plan"]["air"] == "calm"
    assert wind_summary(data["wind"]) is None  # the fly line says nothing of the wind
    figure = flight_figure(outcome.samples, outcome.plan.waypoints, outcome.report)
    assert not [t for t in figure.findobj() if (t.get_gid() or "").startswith("wind")]


def test_the_flight_figure_draws_and_labels_the_planned_and_the_estimated_wind(
        fly_open_map) -> None:
    outcome, _, _ = fly_open_map("ardupilot", WIND_M_S, DRAG_FUSION)
    figure = flight_figure(outcome.samples, outcome.plan.waypoints, outcome.report)
    space = figure.axes[0]
    legend = space.get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert "wind 8.0 m/s from 90° (planned)" in labels
    estimated = outcome.report.wind["estimated"]
    assert (f"wind {estimated['mean_speed_m_s']:.1f} m/s from {estimated['from_deg']:.0f}° "
            "(WIND estimate)") in labels
    # Outside the drawing: the legend's box ends left of the 3D panel's.
    figure.canvas.draw()
    assert legend.get_window_extent().x1 <= space.get_window_extent().x0 + 1.0
    for kind in ("planned", "estimated"):
        (arrow,) = [a for a in figure.findobj() if a.get_gid() == WIND_GID.format(kind)]
        east, north = np.subtract(arrow.xy, arrow.xyann)
        assert east < 0 and abs(north) < math.tan(math.radians(10.0)) * -east  # blows west


def test_the_link_decodes_wind_and_wind_cov_as_the_air_velocity() -> None:
    """WIND.direction is where the wind comes FROM; WIND_COV's wind_x, wind_y the air's NED
    velocity (where it blows to); ArduPilot's speed 0 from -180 and WIND_COV's NaN are no
    estimate. A refused interval is said, never raised."""

    async def scenario() -> None:
        conn, vehicle = await connected("ardupilot")
        async with conn, vehicle:
            with Telemetry(conn) as telemetry:
                vehicle.send(M.MAVLink_global_position_int_message(
                    12500, 0, 0, 0, 0, 0, 0, 0, 0))
                await telemetry.next("global_position", timeout=3)
                for msg in (M.MAVLink_wind_message(-180.0, 0.0, 0.0),
                            M.MAVLink_wind_message(90.0, 8.0, 0.0),
                            M.MAVLink_wind_cov_message(0, 3.0, -4.0, 0.0, 0, 0, 0, 0, 0),
                            M.MAVLink_wind_cov_message(0, math.nan, math.nan, math.nan,
                                                       0, 0, 0, 0, 0)):
                    vehicle.send(msg)
                    await asyncio.sleep(0.05)
                assert telemetry.wind_without_estimate == 2
                (wind, wind_cov) = telemetry.wind_estimates
                assert (wind.message, wind.vehicle_time_s) == ("WIND", 12.5)
                assert (wind.east_m_s, wind.north_m_s) == pytest.approx((-8.0, 0.0), abs=1e-6)
                assert wind_cov.message == "WIND_COV"
                assert (wind_cov.east_m_s, wind_cov.north_m_s) == pytest.approx((-4.0, 3.0))
                assert telemetry.wind is wind_cov
            vehicle.command_script[M.MAV_CMD_SET_MESSAGE_INTERVAL].append((M.MAV_RESULT_DENIED,))
            assert await request_wind(conn) == "MAV_RESULT_DENIED"
            sent = [m for m in vehicle.received if m.get_type() == "COMMAND_LONG"]
            assert sent[-1].param1 == M.MAVLINK_MSG_ID_WIND  # ArduPilot's own message

    in_virtual_time(scenario())


def test_each_missing_estimate_has_its_reason() -> None:
    none = [(0.0, 0.0, 0.0)][:0]
    assert missing_estimate(WindObservations.of(
        "ardupilot", "WIND", none, without_estimate=5, drag_fusion=DRAG_FUSION)) == (
        "ArduPilot sent only WIND of speed 0 from -180 (no estimate, or exactly calm) though "
        "EKF3 drag fusion is configured (EK3_DRAG_BCOEF_X 20, EK3_DRAG_BCOEF_Y 20, "
        "EK3_DRAG_MCOEF 0.2)")
    assert "could not be read" in missing_estimate(WindObservations.of(
        "ardupilot", "WIND", none, without_estimate=5))
    assert missing_estimate(WindObservations.of("px4", "WIND_COV", none, refused="FAILED")) == \
        "PX4 refused WIND_COV (FAILED) and sent none"
    assert missing_estimate(WindObservations.of("px4", "WIND_COV", none, without_estimate=3)) \
        == "PX4 sent WIND_COV without an estimate (NaN)"
    assert missing_estimate(WindObservations.of("px4", "WIND_COV", [(1.0, 2.0, 0.0)])) is None


def test_the_power_model_fallback_flies_on_the_airspeed() -> None:
    t = np.linspace(0.0, 10.0, 11)
    ground = np.tile([2.0, 0.0, 0.0], (11, 1))
    samples = FlightSamples(t, np.zeros((11, 3)), ground, np.zeros(11), ["GUIDED"] * 11,
                            np.zeros(11))
    air = ground - [-8.0, 0.0, 0.0]  # into 8 m/s from the east: 10 m/s through the air
    wh, source = battery_or_model_energy_wh(-1.0, samples, air)
    assert source == "model"
    assert wh == pytest.approx(PowerModel().energy_j(t, air) / 3600.0)
    assert wh > PowerModel().energy_j(t, ground) / 3600.0


@pytest.mark.e2e
def test_the_fly_summary_line_mentions_the_wind(tmp_path: Path) -> None:
    mission = mission_file(tmp_path, np.zeros((40, 80), np.float32), START, GOAL,
                           "link:\n  flavor: px4\n")
    done = run_cli("fly", "--mission", mission, "--speedup", SPEEDUP, "--wind", "8,90")
    assert done.returncode == 0, done.stderr[-2000:]
    summary = done.stdout.strip().splitlines()[-1]
    assert summary.endswith(", wind 8.0 m/s from 90 planned, no estimate"), summary
