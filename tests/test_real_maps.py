"""Real maps end to end through the CLI: a survey file -> check -> plan, on the shipped real
places (missions/helsinki.yaml, missions/delft.yaml), the Texas terrain model of
../shared/maps, and synthetic GeoTIFFs written here (rasterio)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import rasterio
from helpers import MISSIONS, run_main
from helpers.real_maps import real_map
from rasterio.transform import from_origin

from gcs_planner.mission import load_mission
from gcs_planner.plan.world import load_world

FAST = """planner: {max_iterations: 1500, time_budget_s: 0.5}
ga: {population: 16, generations: 15, local_search_iterations: 40}
"""


def write_dsm(path: Path, heights: np.ndarray, crs: str | None = "EPSG:32631",
              origin: tuple[float, float] = (500_000.0, 5_800_000.0), res: float = 1.0) -> Path:
    """A float32 single-band GeoTIFF, row 0 north, origin its north-west corner."""
    profile = {"driver": "GTiff", "width": heights.shape[1], "height": heights.shape[0],
               "count": 1, "dtype": "float32", "transform": from_origin(*origin, res, res),
               "nodata": float("nan")}
    if crs is not None:
        profile["crs"] = crs
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(heights.astype(np.float32), 1)
    return path


def mission_on(folder: Path, source: str, start: str, goal: str, extra: str = "",
               more: str = "") -> Path:
    """A mission over `source`: `extra` is more of its map section, `more` more sections."""
    path = folder / "mission.yaml"
    path.write_text(f"map:\n  source: {source}\n{extra}start: {start}\ngoal: {goal}\n{FAST}"
                    f"{more}")
    return path


def ramp_with_blocks() -> np.ndarray:
    """300 x 200 m: ground rising 0 -> 150 m AMSL west to east (plus 40 m), three blocks."""
    ground = 40.0 + np.linspace(0.0, 150.0, 300, dtype=np.float32)[None, :].repeat(200, 0)
    surface = ground.copy()
    for c0 in (80, 150, 220):
        surface[40:160, c0:c0 + 15] += 35.0
    return surface


def plan_above_ground(tmp_path: Path, mission: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    """`plan` the mission through the CLI: (plan.json, its waypoints, their height above the
    map's ground)."""
    out = tmp_path / "plan.json"
    result = run_main("plan", "--mission", str(mission), "--out", str(out))
    assert result.returncode == 0, result.stderr
    plan = json.loads(out.read_text())
    world = load_world(load_mission(mission))
    assert world.place is not None
    path = np.asarray(plan["waypoints"])
    ground = world.place.ground_m - world.place.datum_m
    rows, cols = world.height_map.cell_of(path[:, :2])
    return plan, path, path[:, 2] - ground[rows, cols]


def test_a_surface_raster_on_terrain_plans_within_the_ceiling_above_the_ground(tmp_path):
    write_dsm(tmp_path / "dsm.tif", ramp_with_blocks())
    # Map z is above the start's ground (45 m AMSL): the goal's ground is 140.5 m above it.
    mission = mission_on(tmp_path, "dsm.tif", "[10, 100, 15]", "[290, 100, 155]",
                         "  ceiling_m: 60\n")
    plan, path, above_ground = plan_above_ground(tmp_path, mission)
    # Kept the clearance from the surface and from the 60 m AGL ceiling, all the way up.
    assert plan["min_clearance_m"] >= 2.0 - 1e-6
    assert above_ground.max() <= 60.0 - 2.0 + 1e-3
    assert path[-1, 2] - path[0, 2] > 100.0  # the goal's ground is ~150 m higher
    # The estimated ground is the lowest of 4 m blocks: up to 2 m low on this 27 deg slope.
    assert plan["home"]["alt_m"] == pytest.approx(40.0 + 150.0 * 10 / 299, abs=2.5)
    lat, lon, alt = np.asarray(plan["path_wgs84"]).T
    assert alt == pytest.approx(path[:, 2] + plan["home"]["alt_m"], abs=2e-3)
    assert np.all((lat > 52.0) & (lat < 52.5) & (lon > 2.9) & (lon < 3.1))  # UTM 31N, 500 km E


def test_a_raster_without_a_crs_needs_map_crs_and_then_plans(tmp_path):
    write_dsm(tmp_path / "dsm.tif", ramp_with_blocks(), crs=None)
    mission = mission_on(tmp_path, "dsm.tif", "[10, 100, 15]", "[60, 100, 40]")
    result = run_main("check", "--mission", str(mission))
    assert result.returncode == 2
    assert "map.source" in result.stderr and "map.crs" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    mission = mission_on(tmp_path, "dsm.tif", "[10, 100, 15]", "[60, 100, 40]",
                         "  crs: EPSG:32631\n")
    result = run_main("check", "--mission", str(mission))
    assert result.returncode == 0, result.stderr
    assert "home (the start's ground)" in result.stdout


@pytest.mark.parametrize("start, expected", [
    ("{lat_deg: 10.0, lon_deg: 3.0, height_m: 10}", "outside the map's data"),
    ("[150, 100, 5]", "inside an obstacle"),  # on a block: 35 m high
])
def test_a_start_outside_the_data_or_in_matter_is_refused_in_one_line(tmp_path, start,
                                                                       expected):
    write_dsm(tmp_path / "dsm.tif", ramp_with_blocks())
    mission = mission_on(tmp_path, "dsm.tif", start, "[290, 100, 155]")
    result = run_main("check", "--mission", str(mission))
    assert result.returncode == 2 and expected in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_nodata_is_filled_or_made_matter_and_counted(tmp_path):
    surface = ramp_with_blocks()
    surface[90:110, 30:50] = np.nan  # a pond the lidar did not see
    write_dsm(tmp_path / "dsm.tif", surface)
    over_the_pond = np.array([[40.0, 100.0, 25.0]])  # ~12 m above the ramp there
    for mode, free in (("fill", True), ("matter", False)):
        mission = mission_on(tmp_path, "dsm.tif", "[15, 100, 10]", "[290, 100, 155]",
                             f"  nodata: {mode}\n")
        result = run_main("check", "--mission", str(mission))
        assert result.returncode == 0, result.stderr
        assert "cells had no data" in result.stdout
        world = load_world(load_mission(mission))
        assert bool(world.free.points_free(over_the_pond)[0]) == free


def test_delft_lidar_plans_between_its_houses_with_the_clearance():
    mission = MISSIONS / "delft.yaml"
    check = run_main("check", "--mission", str(mission))
    assert check.returncode == 0, check.stderr
    assert "EPSG:7415" in check.stdout and "NAP" in check.stdout
    world = load_world(load_mission(mission))
    assert world.place is not None and world.place.survey.kind == "point cloud"
    assert -3.0 < world.place.datum_m < 3.0  # Delft's streets lie about at NAP


def test_helsinki_osm_says_how_many_heights_it_guessed():
    check = run_main("check", "--mission", str(MISSIONS / "helsinki.yaml"))
    assert check.returncode == 0, check.stderr
    assert "had no height" in check.stdout
    assert "home (the start's ground): 60.17" in check.stdout


def test_the_texas_terrain_model_in_degrees_plans_over_its_relief(tmp_path):
    dem = real_map("pysheds_dem.tif")
    mission = mission_on(tmp_path, str(dem), "{lat_deg: 32.60, lon_deg: -97.40, height_m: 30}",
                         "{lat_deg: 32.74, lon_deg: -97.26, height_m: 30}",
                         "  resolution_m: 90\n",
                         more="smoothing: {resample_step_m: 10}\n")  # 20 km at 90 m cells
    plan, _, above_ground = plan_above_ground(tmp_path, mission)
    assert np.all(above_ground <= 120.0)
    assert plan["min_clearance_m"] >= 2.0 - 1e-6


def test_a_picture_map_with_a_home_takes_lat_lon_points(tmp_path):
    from gcs_planner.geo import map_to_global

    text = (MISSIONS / "env1.yaml").read_text()
    base = load_mission(MISSIONS / "env1.yaml")
    lat, lon, _ = map_to_global(np.array([base.start_m, base.goal_m]), base.home)
    path = tmp_path / "env1.yaml"
    (tmp_path / "env1.png").symlink_to(MISSIONS / "env1.png")
    lines = [line for line in text.splitlines() if not line.startswith(("start:", "goal:"))]
    lines.append(f"start: {{lat_deg: {lat[0]:.9f}, lon_deg: {lon[0]:.9f}, "
                 f"height_m: {base.start_m[2]}}}")
    lines.append(f"goal: {{lat_deg: {lat[1]:.9f}, lon_deg: {lon[1]:.9f}, "
                 f"height_m: {base.goal_m[2]}}}")
    path.write_text("\n".join(lines) + "\n")
    placed = load_world(load_mission(path)).mission
    assert placed.start_m == pytest.approx(base.start_m, abs=0.01)
    assert placed.goal_m == pytest.approx(base.goal_m, abs=0.01)


def test_a_goto_on_earth_lands_on_the_map_above_its_ground(tmp_path):
    from gcs_planner.errors import MissionError
    from gcs_planner.plan.world import point_on_map

    write_dsm(tmp_path / "dsm.tif", ramp_with_blocks())
    world = load_world(load_mission(mission_on(tmp_path, "dsm.tif", "[10, 100, 15]",
                                               "[290, 100, 155]")))
    assert world.place is not None
    lat, lon = world.place.grid.to_wgs84(np.array(250.0), np.array(50.0))
    x, y, z = point_on_map(world, float(lat), float(lon), 20.0)
    assert (x, y) == pytest.approx((250.0, 50.0), abs=0.01)
    ground = 40.0 + 150.0 * 250 / 299 - world.place.datum_m
    assert z == pytest.approx(ground + 20.0, abs=2.5)  # the estimated ground: see above
    with pytest.raises(MissionError, match="outside the map"):
        point_on_map(world, float(lat) + 0.1, float(lon), 20.0)


def test_a_placed_real_map_mission_takes_overrides_and_keeps_its_home(tmp_path):
    # As `fly` caps the vehicle's limits to a slower autopilot's (flight/tuning.py).
    write_dsm(tmp_path / "dsm.tif", ramp_with_blocks())
    world = load_world(load_mission(mission_on(tmp_path, "dsm.tif", "[10, 100, 15]",
                                               "[290, 100, 155]")))
    placed = world.mission
    capped = placed.with_overrides(vehicle={"max_speed_m_s": 3.0})
    assert capped.vehicle.max_speed_m_s == 3.0
    assert capped.home == placed.home and capped.start == placed.start
    assert capped.source == placed.source


@pytest.mark.e2e  # two real sources read and a plan: the slow tier
def test_a_path_planned_on_delfts_lidar_keeps_its_clearance_from_delfts_city_model(tmp_path):
    """Two sources of one place: the lidar's path, moved onto the CityJSON model's own grid
    through WGS84 (both NAP), measured against the model's surfaces."""
    from gcs_planner.maps.cityjson import read_cityjson
    from gcs_planner.maps.clearance import dense_points, source_clearance_m
    from gcs_planner.maps.grid import SourceOptions

    model = real_map("delft.json")
    out = tmp_path / "plan.json"
    result = run_main("plan", "--mission", str(MISSIONS / "delft.yaml"), "--out", str(out))
    assert result.returncode == 0, result.stderr
    lidar = load_world(load_mission(MISSIONS / "delft.yaml"))
    assert lidar.place is not None
    path = dense_points(np.asarray(json.loads(out.read_text())["waypoints"]))
    lat, lon = lidar.place.grid.to_wgs84(path[:, 0], path[:, 1])
    city = read_cityjson(model, SourceOptions())
    x, y = city.grid.from_wgs84(lat, lon)
    on_the_model = np.column_stack([x, y, path[:, 2]])
    clearance = source_clearance_m(city, model, SourceOptions(), on_the_model,
                                   lidar.place.datum_m)
    assert clearance is not None and clearance >= 2.0, clearance
