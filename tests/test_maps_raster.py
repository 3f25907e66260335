"""Surface and ground rasters onto the planning grid (gcs_planner/maps/raster.py): the real
Texas DEM in degrees and synthetic GeoTIFFs written here (RD New, US feet, no CRS, ...)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from helpers.real_maps import real_map
from pyproj import CRS, Transformer

from gcs_planner.maps import raster
from gcs_planner.maps.grid import WGS84, Bounds, LocalGrid, SourceError, SourceOptions
from gcs_planner.maps.raster import read_ground_raster, read_raster

RD_NEW = CRS.from_epsg(28992)
DELFT_RD = (84800.0, 447600.0)
"""North-west corner of the synthetic Delft rasters (RD New metres)."""


def write_tif(path: Path, values: np.ndarray, crs: str | None, transform: Affine,
              nodata: float | None = None, **profile: object) -> Path:
    bands = values if values.ndim == 3 else values[None]
    with rasterio.open(path, "w", driver="GTiff", width=bands.shape[2], height=bands.shape[1],
                       count=bands.shape[0], dtype=bands.dtype, crs=crs, transform=transform,
                       nodata=nodata, **profile) as ds:
        ds.write(bands)
    return path


def delft_block_tif(tmp_path: Path) -> Path:
    """100 x 100 m at 0.5 m in RD New: ground at 1 m, a 20 m block 20 x 10 m (cols 40-79,
    rows 60-79), NaN water (rows 0-9)."""
    values = np.ones((200, 200), np.float32)
    values[60:80, 40:80] = 20.0
    values[:10] = np.nan
    return write_tif(tmp_path / "delft.tif", values, "EPSG:28992",
                     Affine(0.5, 0, DELFT_RD[0], 0, -0.5, DELFT_RD[1]))


def cell_of(grid: LocalGrid, crs: CRS, x: float, y: float) -> tuple[int, int]:
    """(row, col) of the cell holding a point of `crs`, through the grid's own transform."""
    gx, gy = grid.from_crs(crs).transform(x, y)
    col, row = ~grid.transform @ (float(gx), float(gy))
    return int(row), int(col)


def test_texas_dem_in_degrees_becomes_a_metre_grid() -> None:
    survey = read_raster(real_map("pysheds_dem.tif"), SourceOptions())
    grid = survey.grid
    assert 80 <= grid.resolution_m <= 95  # 3 arc-seconds: 78 m east-west, 92 m north-south
    assert 28_000 <= grid.cols * grid.resolution_m <= 29_500
    assert 33_000 <= grid.rows * grid.resolution_m <= 34_000
    assert np.nanmin(survey.surface_m) == 147 and np.nanmax(survey.surface_m) == 298
    assert survey.surface_m.dtype == np.float32 and survey.ground_m is None
    assert np.isnan(survey.surface_m).mean() < 0.01  # only past the tilted east edge
    assert survey.source_crs.to_epsg() == 4326 and "assumed metres" in survey.vertical_datum
    lat, lon = grid.to_wgs84(np.array([0.0]), np.array([0.0]))
    assert lat[0] == pytest.approx(32.5229, abs=0.001) and lon[0] == pytest.approx(-97.4845,
                                                                                   abs=0.001)
    assert any("the source's cell size" in note for note in survey.notes)


def test_nodata_becomes_nan(tmp_path: Path) -> None:
    values = np.full((50, 50), 100, np.int16)
    values[10:20, 10:20] = -32768
    path = write_tif(tmp_path / "n.tif", values, "EPSG:32631",
                     Affine(2, 0, 500_000, 0, -2, 5_000_100), nodata=-32768)
    survey = read_raster(path, SourceOptions(resolution_m=2.0))
    row, col = cell_of(survey.grid, CRS.from_epsg(32631), 500_030, 5_000_070)
    assert np.isnan(survey.surface_m[row, col])
    assert np.nanmin(survey.surface_m) == np.nanmax(survey.surface_m) == 100
    assert survey.counts["cells_no_data"] >= 81  # the hole's 100 cells, less its rim


def test_rd_new_block_and_water_land_where_they_are(tmp_path: Path) -> None:
    survey = read_raster(delft_block_tif(tmp_path), SourceOptions())
    grid, surface = survey.grid, survey.surface_m
    assert grid.resolution_m == 0.5
    # the block's centre (cols 40-79, rows 60-79 of the source) and a corner just inside it
    assert surface[cell_of(grid, RD_NEW, DELFT_RD[0] + 30.0, DELFT_RD[1] - 35.0)] == 20.0
    assert surface[cell_of(grid, RD_NEW, DELFT_RD[0] + 20.3, DELFT_RD[1] - 39.7)] == 20.0
    # one metre outside the block on each side: ground; the water: NaN
    for x, y in ((19.0, 35.0), (41.0, 35.0), (30.0, 29.0), (30.0, 41.0)):
        assert surface[cell_of(grid, RD_NEW, DELFT_RD[0] + x, DELFT_RD[1] - y)] == 1.0
    assert np.isnan(surface[cell_of(grid, RD_NEW, DELFT_RD[0] + 50.0, DELFT_RD[1] - 2.0)])
    block = np.count_nonzero(surface == 20.0) * grid.resolution_m ** 2
    assert 200 <= block <= 240  # 20 x 10 m, and a rim of a cell at most
    assert survey.source_crs.to_epsg() == 28992


def test_a_wall_thinner_than_a_cell_is_kept(tmp_path: Path) -> None:
    values = np.zeros((200, 200), np.float32)
    values[:, 101] = 12.0  # 0.5 m thick, running north-south
    path = write_tif(tmp_path / "wall.tif", values, "EPSG:28992",
                     Affine(0.5, 0, DELFT_RD[0], 0, -0.5, DELFT_RD[1]))
    surface = read_raster(path, SourceOptions(resolution_m=3.0)).surface_m
    interior = surface[2:-2, 2:-2]
    assert np.all(np.nanmax(interior, axis=1) == 12.0)  # every row of cells still meets it


def test_map_crs_overrides_the_file_and_fills_a_missing_one(tmp_path: Path) -> None:
    good = read_raster(delft_block_tif(tmp_path), SourceOptions())
    values = np.ones((200, 200), np.float32)
    transform = Affine(0.5, 0, DELFT_RD[0], 0, -0.5, DELFT_RD[1])
    wrong = write_tif(tmp_path / "wrong.tif", values, "EPSG:32631", transform)
    none = write_tif(tmp_path / "none.tif", values, None, transform)
    for path in (wrong, none):
        survey = read_raster(path, SourceOptions(crs=RD_NEW))
        assert survey.source_crs.to_epsg() == 28992
        assert survey.grid.origin_lat_deg == pytest.approx(good.grid.origin_lat_deg, abs=1e-7)
        assert survey.grid.origin_lon_deg == pytest.approx(good.grid.origin_lon_deg, abs=1e-7)
    notes = read_raster(wrong, SourceOptions(crs=RD_NEW)).notes
    assert any("map.crs EPSG:28992" in n and "EPSG:32631" in n for n in notes)
    with pytest.raises(SourceError, match=r"none.tif has no CRS; give map.crs: EPSG:N"):
        read_raster(none, SourceOptions())


def test_a_feet_crs_gives_metres(tmp_path: Path) -> None:
    us_ft = 1200 / 3937
    values = np.full((100, 100), 200 / us_ft, np.float32)  # 200 m, in US feet
    values[40:60, 40:60] = 230 / us_ft
    transform = Affine(3.0, 0, 3_100_000, 0, -3.0, 10_070_000)  # 3 ft pixels, Austin
    plain = write_tif(tmp_path / "ft.tif", values, "EPSG:2277", transform)
    survey = read_raster(plain, SourceOptions())
    assert survey.grid.resolution_m == pytest.approx(3 * us_ft, abs=0.001)
    assert survey.grid.cols * survey.grid.resolution_m == pytest.approx(300 * us_ft, rel=0.03)
    assert np.nanmin(survey.surface_m) == pytest.approx(200, abs=0.01)
    assert np.nanmax(survey.surface_m) == pytest.approx(230, abs=0.01)
    assert any("assumed in US survey foot" in n for n in survey.notes)
    # a compound CRS says its heights' unit: no assumption left
    compound = write_tif(tmp_path / "ftc.tif", values, "EPSG:2277+6360", transform)
    survey = read_raster(compound, SourceOptions())
    assert np.nanmax(survey.surface_m) == pytest.approx(230, abs=0.01)
    assert "NAVD88" in survey.vertical_datum
    assert not any("assumed" in n for n in survey.notes)


def test_a_compound_crs_in_metres_names_its_datum(tmp_path: Path) -> None:
    values = np.full((20, 20), 3.5, np.float32)
    path = write_tif(tmp_path / "nap.tif", values, "EPSG:7415",
                     Affine(1, 0, DELFT_RD[0], 0, -1, DELFT_RD[1]))
    survey = read_raster(path, SourceOptions())
    assert "NAP height" in survey.vertical_datum
    assert np.nanmax(survey.surface_m) == 3.5


def test_bounds_crop_in_wgs84_and_in_the_source_crs(tmp_path: Path) -> None:
    path = delft_block_tif(tmp_path)
    full = read_raster(path, SourceOptions())
    x0, y0 = DELFT_RD[0] + 20, DELFT_RD[1] - 60  # a 30 x 30 m crop holding the block
    rd = Bounds(x0, y0, x0 + 30, y0 + 30, wgs84=False)
    lon, lat = Transformer.from_crs(RD_NEW, WGS84, always_xy=True).transform(
        [x0, x0 + 30], [y0, y0 + 30])
    wgs = Bounds(lon[0], lat[0], lon[1], lat[1], wgs84=True)
    for bounds in (rd, wgs):
        survey = read_raster(path, SourceOptions(bounds=bounds))
        width, height = (n * survey.grid.resolution_m for n in (survey.grid.cols,
                                                               survey.grid.rows))
        assert 30 <= width <= 33 and 30 <= height <= 33
        assert survey.counts["source_pixels"] < full.counts["source_pixels"] / 8
        assert np.nanmax(survey.surface_m) == 20.0
    outside = Bounds(0, 0, 10, 10, wgs84=False)
    with pytest.raises(SourceError, match="outside the data"):
        read_raster(path, SourceOptions(bounds=outside))


def test_size_limits_refuse_before_reading(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # 3.6 G pixels of 1 cm: a sparse file of a few kB, never read
    path = tmp_path / "huge.tif"
    with rasterio.open(path, "w", driver="GTiff", width=60_000, height=60_000, count=1,
                       dtype="float32", crs="EPSG:28992", tiled=True, sparse_ok=True,
                       transform=Affine(0.01, 0, DELFT_RD[0], 0, -0.01, DELFT_RD[1])):
        pass
    with pytest.raises(SourceError, match=r"60000 x 60000 pixels, over the limit of 200 M"):
        read_raster(path, SourceOptions(resolution_m=1.0))
    with pytest.raises(SourceError, match=r"over the limit of 0.01 M; crop it"):
        read_raster(path, SourceOptions(resolution_m=1.0, max_cells=10_000))
    monkeypatch.setattr(raster, "MAX_WINDOW_PIXELS", 1000)
    with pytest.raises(SourceError, match="over the limit"):
        read_raster(delft_block_tif(tmp_path), SourceOptions())


@pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")
def test_what_is_not_a_height_raster_is_refused_in_one_line(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    text = tmp_path / "notes.tif"
    text.write_text("not a raster\n")
    transform = Affine(1, 0, DELFT_RD[0], 0, -1, DELFT_RD[1])
    rgb = write_tif(tmp_path / "rgb.tif", np.zeros((3, 10, 10), np.uint8), "EPSG:28992",
                    transform, photometric="RGB")
    plain = write_tif(tmp_path / "plain.tif", np.zeros((10, 10), np.float32), None,
                      Affine.identity())
    truncated = tmp_path / "cut.tif"
    whole = delft_block_tif(tmp_path).read_bytes()
    truncated.write_bytes(whole[: len(whole) // 2])
    cases = {text: "is not a raster GDAL can read", rgb: r"has 3 bands \(red, green, blue\)",
             plain: "no georeferencing", tmp_path / "absent.tif": "no such file",
             truncated: "(cannot be read|not a raster)"}
    for path, message in cases.items():
        with pytest.raises(SourceError, match=message) as caught:
            read_raster(path, SourceOptions(crs=RD_NEW))
        assert "\n" not in str(caught.value)
    assert capfd.readouterr().err == ""  # no GDAL noise


def test_an_alpha_band_is_a_mask_not_a_second_band(tmp_path: Path) -> None:
    values = np.stack([np.full((10, 10), 5, np.uint8), np.full((10, 10), 255, np.uint8)])
    values[1, :5] = 0  # transparent north half
    path = write_tif(tmp_path / "ga.tif", values, "EPSG:28992",
                     Affine(1, 0, DELFT_RD[0], 0, -1, DELFT_RD[1]), photometric="MINISBLACK",
                     alpha="YES")
    surface = read_raster(path, SourceOptions(resolution_m=1.0)).surface_m
    assert np.nanmax(surface) == 5 and np.isnan(surface[1]).all() and surface[-2, 2] == 5


def test_an_undeclared_nodata_value_is_no_height(tmp_path: Path) -> None:
    values = np.full((20, 20), 12.0, np.float32)
    values[:5] = -9999.0
    path = write_tif(tmp_path / "u.tif", values, "EPSG:28992",
                     Affine(1, 0, DELFT_RD[0], 0, -1, DELFT_RD[1]))
    survey = read_raster(path, SourceOptions(resolution_m=1.0))
    assert np.nanmin(survey.surface_m) == 12.0 and np.isnan(survey.surface_m[1]).all()
    assert survey.counts["implausible_pixels"] == 100
    assert any("undeclared nodata" in n for n in survey.notes)


def test_a_south_up_raster_is_read_the_right_way_round(tmp_path: Path) -> None:
    values = np.zeros((20, 20), np.float32)
    values[0] = 7.0  # row 0 is the south edge here
    path = write_tif(tmp_path / "s.tif", values, "EPSG:28992",
                     Affine(1, 0, DELFT_RD[0], 0, 1, DELFT_RD[1] - 20))
    surface = read_raster(path, SourceOptions(resolution_m=1.0)).surface_m
    assert np.nanmax(surface[-1]) == 7.0 and np.nanmax(surface[:-3]) == 0.0


def test_ground_raster_in_another_crs_onto_the_grid(tmp_path: Path) -> None:
    grid = read_raster(delft_block_tif(tmp_path), SourceOptions()).grid
    utm = CRS.from_epsg(32631)
    (x0, x1), (y0, y1) = Transformer.from_crs(RD_NEW, utm, always_xy=True).transform(
        [DELFT_RD[0] - 20, DELFT_RD[0] + 120], [DELFT_RD[1] - 120, DELFT_RD[1] + 20])
    cols, rows = int((x1 - x0) / 2), int((y1 - y0) / 2)
    slope = np.linspace(0.0, 1.0, cols, dtype=np.float32)[None].repeat(rows, axis=0)
    dtm = write_tif(tmp_path / "dtm.tif", slope, "EPSG:32631",
                    Affine(2, 0, min(x0, x1), 0, -2, max(y0, y1)))
    ground = read_ground_raster(dtm, grid, SourceOptions())
    assert ground.shape == grid.shape and ground.dtype == np.float32
    assert not np.isnan(ground).any()
    assert np.all(np.diff(ground.mean(axis=0)) >= 0)  # rising east
    # the lowest of a cell: never above the slope's value at the cell's centre
    assert np.all(ground <= 1.0)


def test_ground_raster_that_cannot_serve_is_refused(tmp_path: Path) -> None:
    grid = read_raster(delft_block_tif(tmp_path), SourceOptions()).grid
    small = write_tif(tmp_path / "small.tif", np.zeros((10, 10), np.float32), "EPSG:28992",
                      Affine(1, 0, DELFT_RD[0], 0, -1, DELFT_RD[1]))
    with pytest.raises(SourceError, match="small.tif .* does not cover the map's area"):
        read_ground_raster(small, grid, SourceOptions())
    bare = write_tif(tmp_path / "bare.tif", np.zeros((120, 120), np.float32), None,
                     Affine(1, 0, DELFT_RD[0] - 10, 0, -1, DELFT_RD[1] + 10))
    with pytest.raises(SourceError, match="bare.tif has no CRS; give map.crs"):
        read_ground_raster(bare, grid, SourceOptions())
    assert read_ground_raster(bare, grid, SourceOptions(crs=RD_NEW)).shape == grid.shape
