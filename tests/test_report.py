"""Flight report: metrics on flights whose answers are known in closed form, the writers'
files read back independently, the candidates table, and the flight figure."""

from __future__ import annotations

import csv
import json
import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from gcs_planner.core.heightmap import HeightMap
from gcs_planner.errors import GcsPlannerError
from gcs_planner.geo import global_to_map
from gcs_planner.mission.model import HomeSettings
from gcs_planner.report.metrics import (
    FLIGHT_CSV_COLUMNS,
    THESIS_TIMES_S,
    FlightSamples,
    candidates_table,
    energy_wh_from_battery,
    flight_metrics,
    read_flight_csv,
    write_report,
)
from gcs_planner.report.plots.flight import plot_flight

PLANNED = np.array([[0.0, 0.0, 10.0], [100.0, 0.0, 10.0]])
GOAL = PLANNED[-1]


def _weaving_flight(arrive_s: float = 20.0, hover_s: float = 5.0, amplitude_m: float = 0.5):
    """Along the planned line at constant speed, weaving sideways (4 whole periods), then a
    hover at the goal: max cross-track = amplitude, RMS = amplitude / sqrt(2)."""
    t = np.linspace(0.0, arrive_s + hover_s, 2501)
    progress = np.minimum(t / arrive_s, 1.0)
    weave = amplitude_m * np.sin(2 * np.pi * 4 * progress)
    flown = np.column_stack([100.0 * progress, weave, np.full_like(t, 10.0)])
    return t, flown


def test_metrics_of_a_weaving_flight() -> None:
    t, flown = _weaving_flight()
    report = flight_metrics(t, flown, PLANNED, goal=GOAL, goal_tolerance_m=1.0, collisions=0,
                            energy_wh=3.5, planned_duration_s=19.0)
    assert report.reached_goal
    # First sample within 1 m of the goal: x >= 99, i.e. t >= 19.8 s.
    assert report.traverse_time_s == pytest.approx(19.8, abs=0.02)
    assert report.max_cross_track_m == pytest.approx(0.5, abs=1e-3)
    assert report.rms_cross_track_m == pytest.approx(0.5 / math.sqrt(2), abs=5e-3)
    assert report.planned_length_m == pytest.approx(100.0)
    assert 99.0 < report.flown_length_m < 100.0 * 1.05  # weaving adds a little
    assert report.energy_wh == 3.5 and report.collisions == 0
    assert report.time_ratio == pytest.approx(report.traverse_time_s / 19.0)
    assert report.mean_speed_m_s == pytest.approx(report.flown_length_m / report.traverse_time_s)
    assert report.samples == len(t)


def test_metrics_of_a_flight_that_stops_short() -> None:
    t = np.linspace(0.0, 10.0, 101)
    flown = np.column_stack([5.0 * t, np.zeros_like(t), np.full_like(t, 12.0)])  # 2 m high
    report = flight_metrics(t, flown, PLANNED, goal=GOAL, goal_tolerance_m=1.0, collisions=2)
    assert not report.reached_goal and report.collisions == 2
    assert report.traverse_time_s == pytest.approx(10.0)
    assert report.goal_error_m == pytest.approx(math.hypot(50.0, 2.0))
    assert report.max_cross_track_m == pytest.approx(2.0)
    assert report.energy_wh is None and report.time_ratio is None
    with pytest.raises(ValueError):
        flight_metrics(t[:0], flown[:0], PLANNED, goal=GOAL, goal_tolerance_m=1.0)


def test_energy_from_battery_samples() -> None:
    t = np.linspace(0.0, 360.0, 37)
    assert energy_wh_from_battery(t, np.full(37, 16.0), np.full(37, 10.0)) == pytest.approx(16.0)
    ramp = energy_wh_from_battery(t, np.full(37, 10.0), np.linspace(0.0, 20.0, 37))
    assert ramp == pytest.approx(10.0)  # mean 10 A * 10 V * 0.1 h
    report = flight_metrics(*_weaving_flight(), PLANNED, goal=GOAL, goal_tolerance_m=1.0,
                            battery=(t, np.full(37, 16.0), np.full(37, 10.0)))
    assert report.energy_wh == pytest.approx(16.0)


def _samples(t: np.ndarray, flown: np.ndarray) -> FlightSamples:
    velocity = np.gradient(flown, t, axis=0)
    yaw = np.arctan2(velocity[:, 1], velocity[:, 0])
    mode = ["OFFBOARD"] * (len(t) - 10) + ["HOLD"] * 10
    cross = np.abs(flown[:, 1])
    command = velocity * 1.1
    command[-10:] = np.nan  # held: no setpoint from those positions
    return FlightSamples(t, flown, velocity, yaw, mode, cross, command, 1.8e9 + t / 4)


def test_write_report_files_read_back(tmp_path) -> None:
    t, flown = _weaving_flight()
    report = flight_metrics(t, flown, PLANNED, goal=GOAL, goal_tolerance_m=1.0)
    samples = _samples(t, flown)
    home = HomeSettings(lat_deg=52.0, lon_deg=4.36, alt_m=1.5)
    out = write_report(tmp_path / "out" / "fly", report, samples, home)

    data = json.loads((out / "report.json").read_text())
    for key in ("reached_goal", "collisions", "traverse_time_s", "flown_length_m",
                "planned_length_m", "max_cross_track_m", "rms_cross_track_m", "energy_wh"):
        assert key in data
    assert data["reached_goal"] is True and data["energy_wh"] is None
    assert data["traverse_time_s"] == pytest.approx(report.traverse_time_s, abs=1e-4)
    assert data["max_cross_track_m"] == pytest.approx(report.max_cross_track_m, abs=1e-4)

    with open(out / "flight.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert tuple(rows[0]) == FLIGHT_CSV_COLUMNS and len(rows) == len(t) + 1
    assert rows[-1][FLIGHT_CSV_COLUMNS.index("mode")] == "HOLD"
    back = read_flight_csv(out / "flight.csv")
    np.testing.assert_allclose(back.t_s, t, atol=5e-4)
    np.testing.assert_allclose(back.position, flown, atol=5e-4)
    np.testing.assert_allclose(back.velocity, samples.velocity, atol=5e-4)
    np.testing.assert_allclose(np.cos(back.yaw_rad - samples.yaw_rad), 1.0, atol=1e-6)
    np.testing.assert_allclose(back.cross_track_m, samples.cross_track_m, atol=5e-4)
    assert list(back.mode) == list(samples.mode)
    assert rows[-1][FLIGHT_CSV_COLUMNS.index("cmd_vx")] == ""
    np.testing.assert_allclose(back.command, samples.command, atol=5e-4)  # NaN where none
    on_earth = np.array([[float(r[FLIGHT_CSV_COLUMNS.index(c)]) for c in
                          ("lat_deg", "lon_deg", "alt_amsl_m")] for r in rows[1:]])
    np.testing.assert_allclose(global_to_map(*on_earth.T, home) + [0, 0, -home.alt_m], flown,
                               atol=2e-3)  # 1e-8 degrees is about a millimetre
    assert back.time_unix_s is not None
    np.testing.assert_allclose(back.time_unix_s, samples.time_unix_s, atol=5e-4)
    # A flight.csv of before the wind columns, and of before time_unix_s, still reads (the
    # columns dropped from every row).
    (tmp_path / "calm.csv").write_text("\n".join(",".join(r[:-2]) for r in rows) + "\n")
    calm = read_flight_csv(tmp_path / "calm.csv")
    assert calm.time_unix_s is not None and np.allclose(calm.position, back.position)
    (tmp_path / "old.csv").write_text("\n".join(",".join(r[:-3]) for r in rows) + "\n")
    old = read_flight_csv(tmp_path / "old.csv")
    assert old.time_unix_s is None and np.allclose(old.position, back.position)


def test_writers_fail_with_one_line_errors(tmp_path) -> None:
    t, flown = _weaving_flight()
    report = flight_metrics(t, flown, PLANNED, goal=GOAL, goal_tolerance_m=1.0)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(GcsPlannerError, match="cannot write report"):
        write_report(blocker / "out", report, _samples(t, flown), HomeSettings())
    with pytest.raises(GcsPlannerError, match="not a flight.csv"):
        read_flight_csv(blocker)
    with pytest.raises(ValueError):
        FlightSamples(t, flown, flown, t, ["x"], t)  # one mode for many rows


def test_candidates_table() -> None:
    t, flown = _weaving_flight()
    done = flight_metrics(t, flown, PLANNED, goal=GOAL, goal_tolerance_m=1.0)
    short = flight_metrics(t[:500], flown[:500], PLANNED, goal=GOAL, goal_tolerance_m=1.0)
    route = SimpleNamespace(name="route1", origin="guidance", length_m=512.34, climb_m=61.0,
                            duration_s=75.25)
    other = SimpleNamespace(name="route2", origin="evolution", length_m=530.0, climb_m=0.0,
                            duration_s=80.0)
    rows = [("env4", route, done), ("env4", other, short)]
    text = candidates_table(rows, reference=THESIS_TIMES_S)
    lines = text.splitlines()
    assert lines[0].split() == ["environment", "candidate", "origin", "length_m", "climb_m",
                                "planned_s", "flown_s"]
    assert lines[2].split() == ["env4", "route1", "guidance", "512.3", "61.0", "75.2",
                                f"{done.traverse_time_s:.1f}"]
    assert lines[3].split()[-1] == f"{short.traverse_time_s:.1f}*"
    assert "* goal not reached" in text
    assert "thesis, env4 (mutation / evolution / reproduction): 77 / 68 / 66 s" in text


@pytest.mark.parametrize("with_map", [False, True])
def test_flight_figure_is_written(tmp_path, with_map: bool) -> None:
    t, flown = _weaving_flight()
    heights = np.zeros((60, 120), dtype=np.float32)
    heights[20:40, 40:60] = 25.0
    height_map = HeightMap(heights, 1.0, 40.0) if with_map else None
    report = flight_metrics(t, flown, PLANNED, goal=GOAL, goal_tolerance_m=1.0)
    path = plot_flight(tmp_path / "plots" / "flight.png", _samples(t, flown), PLANNED, report,
                       height_map=height_map, cross_track_limit_m=1.0, title="test flight")
    image = cv2.imread(str(path))
    assert image is not None and image.shape[:2] == (560, 1400)
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # something was drawn


def test_report_marks_the_traverse_the_flight_figure_draws() -> None:
    """The traverse ends at the first sample within tolerance of the goal: the report says
    how many samples that is, so the figure's statistics cover the same ones."""
    t, flown = _weaving_flight(arrive_s=20.0, hover_s=5.0)
    report = flight_metrics(t, flown, PLANNED, goal=GOAL, goal_tolerance_m=1.0)
    end = report.traverse_samples
    assert 0 < end < len(t)
    assert np.linalg.norm(flown[end - 1] - GOAL) <= 1.0 < np.linalg.norm(flown[end - 2] - GOAL)
    assert report.traverse_time_s == pytest.approx(t[end - 1] - t[0])


def test_power_model_energy_hover_climb_and_cruise() -> None:
    from gcs_planner.core.energy import PowerModel

    model = PowerModel(hover_w=100.0, drag_w_s2_m2=2.0, climb_w_s_m=50.0)
    t = np.linspace(0.0, 10.0, 101)
    still = np.zeros((101, 3))
    assert model.energy_j(t, still) == pytest.approx(1000.0)
    climbing = np.tile([0.0, 0.0, 2.0], (101, 1))
    assert model.energy_j(t, climbing) == pytest.approx(2000.0)
    assert model.energy_j(t, -climbing) == pytest.approx(1000.0)  # descending: hover only
    cruising = np.tile([3.0, 4.0, 0.0], (101, 1))
    assert model.energy_j(t, cruising) == pytest.approx(1000.0 + 10 * 2.0 * 25.0)


def test_implausible_battery_energy_falls_back_to_the_power_model() -> None:
    from gcs_planner.core.energy import PowerModel
    from gcs_planner.report.metrics import battery_or_model_energy_wh

    t, flown = _weaving_flight()
    samples = _samples(t, flown)
    assert battery_or_model_energy_wh(7200.0, samples) == (2.0, "battery")
    model_wh = PowerModel().energy_j(samples.t_s, samples.velocity) / 3600.0
    for reported_j in (-1980.0, 0.0, float("nan")):  # PX4 SIH: -0.55 Wh
        energy_wh, source = battery_or_model_energy_wh(reported_j, samples)
        assert source == "model" and energy_wh == pytest.approx(model_wh) and energy_wh > 0


def test_a_flight_of_two_plans_is_judged_segment_by_segment():
    """A goto at x = 10 of a plan along y = 0 to (20, 0, 5), then a plan north to (10, 10, 5):
    each segment is measured against its own plan, the flight as their sum."""
    from gcs_planner.report.metrics import PlanSegment, segmented_flight_metrics

    east = np.array([[0.0, 0.0, 5.0], [20.0, 0.0, 5.0]])
    north = np.array([[10.0, 0.0, 5.0], [10.0, 10.0, 5.0]])
    leg1 = np.column_stack([np.linspace(0, 10, 11), np.full(11, 0.3), np.full(11, 5.0)])
    leg2 = np.column_stack([np.full(10, 10.2), np.linspace(1, 10, 10), np.full(10, 5.0)])
    flown = np.vstack([leg1, leg2])
    t = np.arange(len(flown), dtype=float)
    segments = [PlanSegment(0, east, (20.0, 0.0, 5.0), 20.0, np.array([0.0, 20.0])),
                PlanSegment(len(leg1), north, (10.0, 10.0, 5.0), 10.0)]
    report, cross = segmented_flight_metrics(t, flown, segments, goal_tolerance_m=0.5)
    first, second = report.segments
    assert first["interrupted"] and not first["reached_goal"] and second["reached_goal"]
    assert first["planned_length_m"] == pytest.approx(10.0)  # up to where it was left
    assert first["planned_duration_s"] == pytest.approx(10.0)
    assert second["planned_length_m"] == pytest.approx(10.0)
    assert report.planned_length_m == pytest.approx(20.0)
    assert report.traverse_time_s == pytest.approx(t[-1] - 1.0)  # the sum: less the step between
    assert first["max_cross_track_m"] == pytest.approx(0.3)
    assert report.max_cross_track_m == pytest.approx(0.3)  # not 10 m, as against the last plan
    assert np.allclose(cross[len(leg1):], 0.2) and np.allclose(cross[:len(leg1)], 0.3)
    assert report.reached_goal and report.time_ratio == pytest.approx((t[-1] - 1.0) / 20.0)
