"""The clearance against the source itself (gcs_planner/maps/clearance.py), not the resampled
grid: a synthetic GeoTIFF (rasterio), LAS (laspy) and vector survey measured exactly, and
Delft's lidar planned through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import laspy
import numpy as np
import pytest
import rasterio
from affine import Affine
from helpers import MISSIONS, run_main
from pyproj import CRS
from shapely.geometry import LineString, box

from gcs_planner.core.heightmap import HeightMap
from gcs_planner.maps import read_source
from gcs_planner.maps.clearance import dense_points, source_clearance_m
from gcs_planner.maps.grid import WGS84, LocalGrid, SourceOptions, Survey

UTM31 = CRS.from_epsg(32631)
WEST, NORTH = 500_000.0, 5_800_000.0
"""North-west corner of the synthetic UTM sources (zone 31's central meridian)."""
GROUND_AMSL = 10.0


def write_block_tif(path: Path, transform: Affine | None = None, crs: object = UTM31) -> Path:
    """100 x 100 m at 1 m: ground at 10 m AMSL, a block 20 m tall (x 40-60, y 40-60 m from the
    north-west corner, top 30 m AMSL)."""
    values = np.full((100, 100), GROUND_AMSL, np.float32)
    values[40:60, 40:60] = GROUND_AMSL + 20.0
    if transform is None:
        transform = Affine(1.0, 0.0, WEST, 0.0, -1.0, NORTH)
    elif transform.e > 0:  # south-up: row 0 is the southern edge
        values = values[::-1]
    with rasterio.open(path, "w", driver="GTiff", width=100, height=100, count=1,
                       dtype="float32", crs=crs, transform=transform) as ds:
        ds.write(values, 1)
    return path


def on_grid(survey: Survey, x: float, y: float, z_amsl: float, datum_m: float) -> np.ndarray:
    """A point of the source's CRS as a map-frame point (1, 3)."""
    gx, gy = survey.grid.from_crs(survey.source_crs).transform(x, y)
    return np.array([[float(gx), float(gy), z_amsl - datum_m]])


@pytest.mark.parametrize("resolution_m", [1.0, 5.0])
def test_a_raster_block_is_measured_at_the_source_resolution(tmp_path, resolution_m):
    tif = write_block_tif(tmp_path / "dsm.tif")
    options = SourceOptions(resolution_m=resolution_m)
    survey = read_source(tif, options)
    datum = GROUND_AMSL
    beside = on_grid(survey, WEST + 63.0, NORTH - 50.0, GROUND_AMSL + 10.0, datum)
    above = on_grid(survey, WEST + 50.0, NORTH - 50.0, GROUND_AMSL + 22.0, datum)
    # 3 m of UTM at its central meridian are 3.0012 m (scale 0.9996): within 0.05 m.
    assert source_clearance_m(survey, tif, options, beside, datum) == pytest.approx(3.0, abs=0.05)
    assert source_clearance_m(survey, tif, options, above, datum) == pytest.approx(2.0, abs=1e-3)
    # The grid resamples by the maximum: at 5 m cells it puts the block's wall nearer.
    grid_map = HeightMap(survey.surface_m - np.float32(datum), resolution_m, 100.0)
    assert grid_map.distance(beside)[0] <= 3.0 + 0.05
    if resolution_m == 5.0:
        assert grid_map.distance(beside)[0] < 2.5


def test_a_south_up_raster_measures_as_the_north_up_one(tmp_path):
    north_up = write_block_tif(tmp_path / "north.tif")
    south_up = write_block_tif(tmp_path / "south.tif",
                               Affine(1.0, 0.0, WEST, 0.0, 1.0, NORTH - 100.0))
    options = SourceOptions()
    survey = read_source(north_up, options)
    path = np.vstack([on_grid(survey, WEST + 30.0 + k, NORTH - 35.0, 25.0, 0.0)
                      for k in range(40)])  # along the block's north face, 5 m off
    measured = [source_clearance_m(read_source(f, options), f, options, path, 0.0)
                for f in (north_up, south_up)]
    assert measured[0] == pytest.approx(5.0, abs=0.05)
    assert measured[1] == pytest.approx(measured[0], abs=1e-6)


def test_a_raster_in_degrees_is_not_measured(tmp_path):
    tif = write_block_tif(tmp_path / "deg.tif", Affine(1e-5, 0.0, 3.0, 0.0, -1e-5, 52.0),
                          crs="EPSG:4326")
    options = SourceOptions(resolution_m=1.0)
    survey = read_source(tif, options)
    point = np.array([[50.0, 50.0, 30.0]])
    assert source_clearance_m(survey, tif, options, point, 0.0) is None


def write_las(path: Path, x: np.ndarray, y: np.ndarray, z: np.ndarray,
              classes: np.ndarray) -> Path:
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([WEST, NORTH, 0.0])
    header.add_crs(UTM31)
    points = laspy.ScaleAwarePointRecord.zeros(len(x), header=header)
    points.x, points.y, points.z = x, y, z
    points.classification = classes
    laspy.LasData(header, points).write(path)
    return path


def test_a_single_tall_lidar_point_is_a_column_measured_exactly(tmp_path):
    # Ground points (class 2, 0 m) every metre of 40 x 40 m, off the whole metres; one tall
    # point (30 m) at (20, 20) m; a noise point (class 7) beside it, which is not matter.
    east, north = np.meshgrid(np.arange(40) + 0.5, np.arange(40) + 0.5)
    x = np.concatenate([east.ravel(), [20.0, 21.0]]) + WEST
    y = np.concatenate([north.ravel(), [20.0, 20.0]]) + NORTH
    z = np.concatenate([np.zeros(east.size), [30.0, 40.0]])
    classes = np.concatenate([np.full(east.size, 2), [1, 7]])
    las = write_las(tmp_path / "points.las", x, y, z, classes)
    options = SourceOptions(resolution_m=1.0)
    survey = read_source(las, options)
    tall = on_grid(survey, WEST + 20.0, NORTH + 20.0, 0.0, 0.0)[0, :2]
    cases = [((3.0, 0.0, 15.0), 3.0),  # beside it, below its top: horizontal
             ((0.0, 0.0, 32.0), 2.0),  # above it (the noise point's 1 m away is dropped)
             ((3.0, -4.0, 34.0), np.sqrt(3.0**2 + 4.0**2 + 4.0**2))]  # off its top
    for offset, expected in cases:
        point = np.array([[tall[0] + offset[0], tall[1] + offset[1], offset[2]]])
        measured = source_clearance_m(survey, las, options, point, 0.0)
        assert measured == pytest.approx(expected, abs=1e-6), offset
    # Far above everything: the cap.
    high = np.array([[tall[0], tall[1], 80.0]])
    assert source_clearance_m(survey, las, options, high, 0.0, cap_m=20.0) == 20.0


def vector_survey(ground_m: np.ndarray | None) -> Survey:
    """50 x 50 m: a square building (x, y 10-30 m) with its top at 25 m AMSL and a wall
    (a line at x = 40 m, y 0-20 m) with its top at 8 m AMSL; the ground at 5 m AMSL."""
    grid = LocalGrid(52.0, 4.0, 1.0, 51, 51)
    return Survey(grid=grid, surface_m=np.full(grid.shape, 5.0, np.float32), ground_m=ground_m,
                  kind="OpenStreetMap", source_crs=WGS84, vertical_datum="flat",
                  footprints=[(box(10.0, 10.0, 30.0, 30.0), 25.0),
                              (LineString([(40.0, 0.0), (40.0, 20.0)]), 8.0)])


@pytest.mark.parametrize("ground", ["flat", "cells"])
def test_vector_footprints_are_prisms_measured_exactly(ground):
    grid_ground = np.full((51, 51), 5.0, np.float32) if ground == "cells" else None
    survey = vector_survey(grid_ground)
    options = SourceOptions(ground_alt_m=5.0)
    datum = 5.0  # map z 0 is the ground

    def measure(x: float, y: float, z: float) -> float | None:
        return source_clearance_m(survey, Path("unused"), options, np.array([[x, y, z]]), datum)

    assert measure(20.0, 20.0, 10.0) == 0.0  # inside, below the top
    assert measure(33.0, 20.0, 10.0) == pytest.approx(3.0, abs=1e-9)  # beside the wall
    assert measure(20.0, 20.0, 22.0) == pytest.approx(2.0, abs=1e-9)  # over the roof
    assert measure(34.0, 34.0, 23.0) == pytest.approx(np.sqrt(16 + 16 + 9), abs=1e-9)  # corner
    assert measure(42.0, 10.0, 4.0) == pytest.approx(np.hypot(2.0, 1.0), abs=1e-9)  # the wall
    assert measure(48.0, 48.0, 2.5) == pytest.approx(2.5, abs=1e-6)  # the ground
    path = np.array([[5.0, 40.0, 10.0], [45.0, 40.0, 10.0]])  # 10 m north of the roof's edge
    assert source_clearance_m(survey, Path("unused"), options, dense_points(path),
                              datum) == pytest.approx(10.0, abs=1e-9)


@pytest.mark.e2e  # a whole plan or flight: the slow tier
def test_delft_lidar_plan_keeps_the_clearance_from_the_points_themselves(tmp_path):
    out = tmp_path / "plan.json"
    result = run_main("plan", "--mission", str(MISSIONS / "delft.yaml"), "--out", str(out))
    assert result.returncode == 0, result.stderr
    plan = json.loads(out.read_text())
    grid, source = plan["min_clearance_m"], plan["source_clearance_m"]
    assert f"min clearance {grid:.2f} m (source {source:.2f} m)" in result.stdout
    assert grid >= 2.0 - 1e-6
    assert source >= 2.0 - 0.3
    # Each point lies in a grid cell as high as its highest point: never nearer than the grid.
    assert source >= grid - 1e-3


@pytest.mark.e2e  # a whole plan or flight: the slow tier
def test_a_flight_over_a_raster_reports_both_clearances_of_its_track(tmp_path):
    from helpers.virtual_flight import fly_virtual

    from gcs_planner.mission import load_mission
    from gcs_planner.plan.world import load_world

    write_block_tif(tmp_path / "dsm.tif")
    mission = tmp_path / "block.yaml"
    mission.write_text("name: block\nmap: {source: dsm.tif, ceiling_m: 40}\n"
                       "vehicle: {clearance_m: 2.0}\nstart: [10, 50, 8]\ngoal: [90, 50, 8]\n"
                       "planner: {max_iterations: 1500, time_budget_s: 0.5}\n"
                       "ga: {population: 16, generations: 15, local_search_iterations: 40}\n")
    world = load_world(load_mission(mission))
    outcome, _, _ = fly_virtual(world, report_dir=tmp_path / "report")
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert outcome.report.reached_goal
    grid, source = report["min_clearance_m"], report["source_clearance_m"]
    assert grid >= 2.0 - 0.5  # the autopilot flies within decimetres of the plan
    # The grid's cells straddle the pixels and take their maximum: the wall is ~1 m nearer.
    assert source >= grid + 0.5


@pytest.mark.e2e  # a whole plan or flight: the slow tier
def test_a_flight_over_a_picture_map_reports_the_grid_clearance_only():
    from helpers.virtual_flight import flown, world_and_plan

    report = flown("env3", "offboard")[0].report
    clearance = world_and_plan("env3", "offboard")[0].free.clearance_m
    assert report.min_clearance_m is not None and report.min_clearance_m >= clearance - 0.5
    assert report.source_clearance_m is None
