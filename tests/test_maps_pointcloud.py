"""LAS / LAZ point clouds onto the planning grid (gcs_planner/maps/pointcloud.py): the real
Delft and Warsaw files and synthetic ones written here (noise, feet, broken headers, ...)."""

from __future__ import annotations

import struct
from pathlib import Path

import laspy
import numpy as np
import pytest
from helpers.real_maps import real_map
from pyproj import CRS, Transformer

from gcs_planner.maps import pointcloud
from gcs_planner.maps.grid import WGS84, Bounds, LocalGrid, SourceError, SourceOptions
from gcs_planner.maps.pointcloud import bin_points, read_point_cloud

RD_NEW = CRS.from_epsg(28992)
US_FT = 1200 / 3937


def write_las(path: Path, x: np.ndarray, y: np.ndarray, z: np.ndarray,
              classes: np.ndarray | None = None, crs: CRS | None = RD_NEW,
              point_format: int = 1, version: str = "1.2",
              withheld: np.ndarray | None = None, xy_scale: float = 0.001) -> Path:
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.scales = np.array([xy_scale, xy_scale, 0.001])
    header.offsets = np.array([np.floor(x.min()), np.floor(y.min()), 0.0] if len(x) else [0.0] * 3)
    if crs is not None:
        header.add_crs(crs)
    points = laspy.ScaleAwarePointRecord.zeros(len(x), header=header)
    points.x, points.y, points.z = x, y, z
    points.classification = np.full(len(x), 1) if classes is None else classes
    if withheld is not None:
        points.withheld = withheld
    laspy.LasData(header, points).write(path)
    return path


def delft_like(tmp_path: Path, name: str = "c.las", **kwargs: object) -> Path:
    """40 x 40 m of RD New at 4 points/m²: ground (class 2) at 1 m, a 15 m roof (class 6) over
    x 10-20, y 10-20 m, one class-7 point at 60 m and one class-18 at 90 m over the ground."""
    rng = np.random.default_rng(7)
    n = 6400
    x, y = 84_900 + rng.random(n) * 40, 447_500 + rng.random(n) * 40
    roof = (x - 84_900 >= 10) & (x - 84_900 < 20) & (y - 447_500 >= 10) & (y - 447_500 < 20)
    z = np.where(roof, 15.0, 1.0)
    classes = np.where(roof, 6, 2)
    z[:2], classes[:2] = (60.0, 90.0), (7, 18)
    x[:2], y[:2] = 84_930.2, 447_530.2
    return write_las(tmp_path / name, x, y, z, classes, **kwargs)  # type: ignore[arg-type]


def cell_of(grid: LocalGrid, crs: CRS, x: float, y: float) -> tuple[int, int]:
    gx, gy = grid.from_crs(crs).transform(x, y)
    col, row = ~grid.transform @ (float(gx), float(gy))
    return int(row), int(col)


def test_delft_needs_its_crs_and_then_reads() -> None:
    path = real_map("delft_ahn3_1.laz")
    with pytest.raises(SourceError, match=r"delft_ahn3_1.laz has no CRS record; give map.crs"):
        read_point_cloud(path, SourceOptions())
    survey = read_point_cloud(path, SourceOptions(crs=RD_NEW))
    grid = survey.grid
    # 191.7 x 228.5 m of RD New, whose north is 0.8 deg off true north here
    assert 190 <= grid.cols * grid.resolution_m <= 200
    assert 228 <= grid.rows * grid.resolution_m <= 236
    assert grid.resolution_m == 0.5  # 14 points/m²
    assert 19.0 <= np.nanmax(survey.surface_m) <= 20.0
    assert survey.counts["points"] == survey.counts["points_binned"] == 640_510
    assert survey.ground_m is not None and survey.counts["ground_points"] == 195_988
    ground = survey.ground_m
    assert -1.0 <= np.nanmin(ground) and np.nanmax(ground) <= 3.0
    both = ~np.isnan(ground)
    assert np.all(ground[both] <= survey.surface_m[both])
    assert 0.2 < np.isnan(ground).mean() < 0.8  # under the buildings: none
    lat, lon = grid.to_wgs84(np.array([100.0]), np.array([115.0]))
    assert lat[0] == pytest.approx(52.011, abs=0.002) and lon[0] == pytest.approx(4.366,
                                                                                 abs=0.002)
    assert any("point density" in n for n in survey.notes)


def test_warsaw_empty_wkt_is_no_crs() -> None:
    path = real_map("warsaw_small.las")
    with pytest.raises(SourceError, match=r"has an empty WKT CRS record; give map.crs: EPSG:N"):
        read_point_cloud(path, SourceOptions())
    survey = read_point_cloud(path, SourceOptions(crs=CRS.from_epsg(2180)))
    assert np.nanmin(survey.surface_m) == pytest.approx(84.7, abs=0.05)
    assert np.nanmax(survey.surface_m) == pytest.approx(104.55, abs=0.05)


def test_highest_return_and_lowest_ground_per_cell_noise_dropped(tmp_path: Path) -> None:
    survey = read_point_cloud(delft_like(tmp_path), SourceOptions(resolution_m=1.0))
    grid, surface, ground = survey.grid, survey.surface_m, survey.ground_m
    assert ground is not None
    assert np.nanmax(surface) == pytest.approx(15.0)  # the 60 and 90 m noise is gone
    assert survey.counts["noise_points"] == 2
    assert any("2 noise points" in n for n in survey.notes)
    assert surface[cell_of(grid, RD_NEW, 84_915, 447_515)] == pytest.approx(15.0)
    assert np.isnan(ground[cell_of(grid, RD_NEW, 84_915, 447_515)])  # no class 2 under the roof
    assert ground[cell_of(grid, RD_NEW, 84_930, 447_530)] == pytest.approx(1.0)
    assert surface[cell_of(grid, RD_NEW, 84_930, 447_530)] == pytest.approx(1.0)


def test_the_kernel_bins_by_cell_centre() -> None:
    # 3 x 2 cells of 2 m: cell (row, col) centred at (2 col, 2 (rows - 1 - row))
    gx = np.array([0.0, 0.9, -0.9, 4.9, 1.1, 2.0, 7.0, 0.5, 0.2])
    gy = np.array([0.0, 0.9, -0.9, 2.9, 0.0, 2.0, 0.0, 0.5, 0.2])
    z = np.array([1.0, 3.0, 2.0, 9.0, 4.0, 5.0, 99.0, 50.0, 0.5])
    classes = np.array([2, 2, 1, 6, 2, 2, 2, 7, 2], dtype=np.uint8)
    withheld = np.zeros(9, dtype=np.bool_)
    surface = np.full(6, -np.inf, np.float32)
    ground = np.full(6, np.inf, np.float32)
    counts = np.zeros(5, np.int64)
    identity = np.array([[0, 0, 1, 1, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0],
                         [0, 0, 1, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0]], dtype=np.float64)
    bin_points(gx, gy, z, classes, withheld, identity, 2.0, 2, 3, surface, ground, counts)
    assert surface.reshape(2, 3)[1, 0] == 3.0 and ground.reshape(2, 3)[1, 0] == 0.5
    assert surface.reshape(2, 3)[0, 2] == 9.0 and ground.reshape(2, 3)[0, 2] == np.inf
    assert surface.reshape(2, 3)[1, 1] == 4.0 and surface.reshape(2, 3)[0, 1] == 5.0
    assert list(counts) == [7, 1, 0, 1, 5]  # binned, noise, withheld, outside, ground


def test_withheld_points_and_a_file_without_ground(tmp_path: Path) -> None:
    x, y = np.array([84_900.0, 84_901.0, 84_902.0]), np.array([447_500.0] * 3)
    path = write_las(tmp_path / "w.las", x, y, np.array([5.0, 70.0, 6.0]), np.array([1, 1, 6]),
                     withheld=np.array([0, 1, 0]))
    survey = read_point_cloud(path, SourceOptions(resolution_m=1.0))
    assert survey.ground_m is None and np.nanmax(survey.surface_m) == 6.0
    assert survey.counts["withheld_points"] == 1
    assert any("no ground points" in n for n in survey.notes)


@pytest.mark.parametrize("point_format,version", [(1, "1.2"), (6, "1.4")])
def test_us_feet_become_metres(tmp_path: Path, point_format: int, version: str) -> None:
    # Austin in Texas Central (US ft): a 300 x 300 ft square at 650 ft, a 100 ft mast
    rng = np.random.default_rng(3)
    x, y = 3_100_000 + rng.random(9000) * 300, 10_070_000 + rng.random(9000) * 300
    z = np.full(9000, 650.0)
    z[0], x[0], y[0] = 750.0, 3_100_150.0, 10_070_150.0
    path = write_las(tmp_path / "ft.laz", x, y, z, np.full(9000, 2), CRS.from_epsg(2277),
                     point_format, version)
    survey = read_point_cloud(path, SourceOptions())
    assert survey.grid.cols * survey.grid.resolution_m == pytest.approx(300 * US_FT, rel=0.03)
    assert np.nanmin(survey.surface_m) == pytest.approx(650 * US_FT, abs=0.01)
    assert np.nanmax(survey.surface_m) == pytest.approx(750 * US_FT, abs=0.01)
    assert survey.ground_m is not None
    assert np.nanmax(survey.ground_m) == pytest.approx(650 * US_FT, abs=0.01)  # the lowest
    assert any("US survey foot" in n for n in survey.notes)
    assert survey.source_crs.to_epsg() == 2277  # read from the file (GeoTIFF keys or WKT)


def test_a_compound_wkt_says_the_heights_unit(tmp_path: Path) -> None:
    x, y = np.array([3_100_000.0, 3_100_010.0]), np.array([10_070_000.0, 10_070_010.0])
    crs = CRS.from_user_input("EPSG:2277+6360")
    path = write_las(tmp_path / "c.las", x, y, np.array([100.0, 200.0]), crs=crs,
                     point_format=6, version="1.4")
    survey = read_point_cloud(path, SourceOptions(resolution_m=1.0))
    assert np.nanmax(survey.surface_m) == pytest.approx(200 * US_FT, abs=0.001)
    assert "NAVD88" in survey.vertical_datum
    assert not any("assumed" in n for n in survey.notes)


def test_geographic_coordinates_and_bounds(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    lon, lat = 4.36 + rng.random(4000) * 0.001, 52.01 + rng.random(4000) * 0.0005
    path = write_las(tmp_path / "geo.las", lon, lat, np.full(4000, 3.0), crs=WGS84,
                     xy_scale=1e-7)
    path_data = laspy.read(path)
    lon, lat = np.asarray(path_data.x), np.asarray(path_data.y)
    survey = read_point_cloud(path, SourceOptions(resolution_m=1.0))
    assert survey.grid.cols == pytest.approx(0.001 * 111_320 * np.cos(np.radians(52.01)), abs=2)
    gx, gy = survey.grid.from_wgs84(lat, lon)
    col, row = np.floor(gx + 0.5).astype(int), survey.grid.rows - 1 - np.floor(gy + 0.5).astype(int)
    assert np.all(survey.surface_m[row, col] == 3.0)  # every point where PROJ puts it
    crop = Bounds(4.3602, 52.0101, 4.3605, 52.0103, wgs84=True)
    cropped = read_point_cloud(path, SourceOptions(bounds=crop, resolution_m=1.0))
    assert cropped.grid.cols < survey.grid.cols / 2
    assert 0 < cropped.counts["points_binned"] < 4000


def test_bounds_in_the_source_crs_and_outside(tmp_path: Path) -> None:
    path = delft_like(tmp_path)
    crop = read_point_cloud(path, SourceOptions(bounds=Bounds(84_905, 447_505, 84_925, 447_525,
                                                              wgs84=False)))
    assert 20 <= crop.grid.cols * crop.grid.resolution_m <= 22
    assert np.nanmax(crop.surface_m) == pytest.approx(15.0)
    assert not any("stale header" in n for n in crop.notes)
    with pytest.raises(SourceError, match="outside the data"):
        read_point_cloud(path, SourceOptions(bounds=Bounds(0, 0, 1, 1, wgs84=False)))


def test_broken_files_are_refused_before_reading(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    whole = delft_like(tmp_path).read_bytes()
    truncated = tmp_path / "cut.las"
    truncated.write_bytes(whole[:-1000])
    with pytest.raises(SourceError, match=r"cut.las is truncated: its header promises 6,400 "):
        read_point_cloud(truncated, SourceOptions())
    empty = write_las(tmp_path / "empty.las", np.zeros(0), np.zeros(0), np.zeros(0))
    # laspy writes an empty file's bounds from nothing; the count is what must refuse it
    with pytest.raises(SourceError, match="empty.las holds no points"):
        read_point_cloud(empty, SourceOptions())
    huge = tmp_path / "huge.las"
    raw = bytearray(whole)
    raw[107:111] = struct.pack("<I", 4_000_000_000)  # LAS 1.2 legacy point count
    huge.write_bytes(bytes(raw))
    with pytest.raises(SourceError, match=r"promises 4,000,000,000 points, over the limit"):
        read_point_cloud(huge, SourceOptions())
    reads = []
    monkeypatch.setattr(laspy.LasReader, "chunk_iterator", lambda *a: reads.append(a) or [])
    for path in (truncated, empty, huge):
        with pytest.raises(SourceError):
            read_point_cloud(path, SourceOptions())
    assert reads == []  # refused from the header alone


def test_a_truncated_laz_and_what_is_not_las(tmp_path: Path) -> None:
    whole = delft_like(tmp_path, "c.laz").read_bytes()
    for keep in (len(whole) // 2, len(whole) - 20):
        cut = tmp_path / f"cut{keep}.laz"
        cut.write_bytes(whole[:keep])
        with pytest.raises(SourceError, match="truncated|corrupt|cannot be read") as caught:
            read_point_cloud(cut, SourceOptions())
        assert "\n" not in str(caught.value)
    text = tmp_path / "points.las"
    text.write_text("x,y,z\n1,2,3\n")
    with pytest.raises(SourceError, match="points.las is not a LAS/LAZ file laspy can read"):
        read_point_cloud(text, SourceOptions())
    with pytest.raises(SourceError, match="no such file"):
        read_point_cloud(tmp_path / "absent.laz", SourceOptions())


def test_a_crs_from_geotiff_keys_and_map_crs_over_it(tmp_path: Path) -> None:
    path = delft_like(tmp_path)  # LAS 1.2: laspy writes GeoTIFF keys
    survey = read_point_cloud(path, SourceOptions())
    assert survey.source_crs.to_epsg() == 28992
    utm = CRS.from_epsg(32631)
    wrong = read_point_cloud(path, SourceOptions(crs=utm))
    assert wrong.source_crs.to_epsg() == 32631
    assert any("map.crs EPSG:32631" in n and "EPSG:28992" in n for n in wrong.notes)


def test_the_cubic_agrees_with_proj_and_a_huge_area_falls_back_to_proj(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    # 3 x 3 deg: beyond a cubic's millimetre; every point still lands where PROJ puts it
    rng = np.random.default_rng(9)
    lon, lat = -100 + rng.random(3000) * 3, 40 + rng.random(3000) * 3
    path = write_las(tmp_path / "wide.las", lon, lat, rng.random(3000) * 100, crs=WGS84,
                     xy_scale=1e-7)
    survey = read_point_cloud(path, SourceOptions(resolution_m=500.0))
    data = laspy.read(path)
    gx, gy = survey.grid.from_wgs84(np.asarray(data.y), np.asarray(data.x))
    res = survey.grid.resolution_m
    col = np.floor(gx / res + 0.5).astype(int)
    row = survey.grid.rows - 1 - np.floor(gy / res + 0.5).astype(int)
    assert np.all(survey.surface_m[row, col] >= np.asarray(data.z) - 1e-3)
    assert survey.counts["points_binned"] == 3000
    assert pointcloud._fit_cubic(survey.grid, WGS84) is None
    # and RD New over a tile: the cubic is used, to well under a millimetre
    grid = LocalGrid(52.01, 4.36, 1.0, 2000, 2000)
    cubic = pointcloud._fit_cubic(grid, RD_NEW)
    assert cubic is not None
    x = 84_000 + rng.random(1000) * 2000
    y = 447_000 + rng.random(1000) * 2000
    ex, ey = Transformer.from_crs(RD_NEW, grid.crs, always_xy=True).transform(x, y)
    terms = cubic.terms(x, y)
    assert np.max(np.hypot(terms @ cubic.coef_x - ex, terms @ cubic.coef_y - ey)) < 1e-4


def test_geotiff_keys_in_feet_over_a_metre_crs_and_a_vertical_key(tmp_path: Path) -> None:
    # UTM 31N (metres) with ProjLinearUnits = foot and NAP heights in feet: x, y, z in feet
    keys = laspy.vlrs.known.GeoKeyDirectoryVlr()
    keys.geo_keys_header.key_directory_version = 1
    keys.geo_keys_header.key_revision = 1
    keys.geo_keys = []
    for key_id, value in ((1024, 1), (3072, 32631), (3076, 9002), (4096, 5709), (4099, 9002)):
        entry = laspy.vlrs.known.GeoKeyEntryStruct()
        entry.id, entry.tiff_tag_location, entry.count, entry.value_offset = key_id, 0, 1, value
        keys.geo_keys.append(entry)
    keys.geo_keys_header.number_of_keys = len(keys.geo_keys)
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([1_640_000.0, 16_404_000.0, 0.0])
    header.vlrs.append(keys)
    points = laspy.ScaleAwarePointRecord.zeros(4, header=header)
    east, north = np.array([0.0, 30.0, 0.0, 30.0]), np.array([0.0, 0.0, 30.0, 30.0])
    points.x = (500_000 + east) / 0.3048
    points.y = (5_000_000 + north) / 0.3048
    points.z = np.array([100.0, 100.0, 100.0, 200.0])
    path = tmp_path / "keys.las"
    laspy.LasData(header, points).write(path)
    survey = read_point_cloud(path, SourceOptions(resolution_m=1.0))
    assert survey.source_crs.to_epsg() == 32631 and "NAP height" in survey.vertical_datum
    assert 30 <= survey.grid.cols <= 32  # 30 m, not 98 "m" of feet
    assert np.nanmax(survey.surface_m) == pytest.approx(200 * 0.3048, abs=0.001)
    # the data's south-west corner: the south-west cell's corner, half a cell from its centre
    corner = survey.grid.from_crs(CRS.from_epsg(32631)).transform(500_000, 5_000_000)
    assert corner == pytest.approx((-0.5, -0.5), abs=0.01)
    assert any("GeoTIFF linear-unit key" in n for n in survey.notes)
