"""The planning grid of a real place (gcs_planner/maps/grid.py): its datum and its cover."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import CRS, Transformer

from gcs_planner.maps.grid import WGS84, LocalGrid, grid_covering


def test_the_grid_joins_another_datum_through_wgs84() -> None:
    # RD New's Amersfoort datum sits about 100 m from WGS84: a "ballpark" join would keep it
    rd = CRS.from_epsg(28992)
    grid = LocalGrid(52.0114, 4.3661, 1.0, 10, 10)
    direct = grid.from_crs(rd).transform(84_900.0, 447_500.0)
    lon, lat = Transformer.from_crs(rd, WGS84, always_xy=True).transform(84_900.0, 447_500.0)
    via_wgs84 = grid.from_wgs84(np.array([lat]), np.array([lon]))
    assert np.hypot(direct[0] - via_wgs84[0][0], direct[1] - via_wgs84[1][0]) < 0.01


@pytest.mark.parametrize("box,resolution_m", [
    ((-100.0, 40.0, -97.0, 43.0), 500.0),  # 250 x 330 km: the convergence turns north 2 deg
    ((-97.485, 32.5225, -97.17917, 32.82167), 85.0),  # the Texas DEM
    ((5.0, 60.0, 5.02, 60.01), 0.5),  # a small tile far north
])
def test_the_grid_covers_its_window_without_a_spare_row(box: tuple[float, float, float, float],
                                                        resolution_m: float) -> None:
    grid = grid_covering(WGS84, box, resolution_m, max_cells=10**9)
    t = np.linspace(0, 1, 201)
    lon = np.concatenate([box[0] + (box[2] - box[0]) * t] * 2 + [np.full(201, box[0]),
                                                                 np.full(201, box[2])])
    lat = np.concatenate([np.full(201, box[1]), np.full(201, box[3])]
                         + [box[1] + (box[3] - box[1]) * t] * 2)
    x, y = grid.from_wgs84(lat, lon)
    res = resolution_m
    assert x.min() >= -res / 2 and y.min() >= -res / 2  # every edge point on a cell
    assert x.max() < (grid.cols - 0.5) * res and y.max() < (grid.rows - 0.5) * res
    assert x.max() >= (grid.cols - 1.5) * res and y.max() >= (grid.rows - 1.5) * res
    assert x.min() < res / 2 and y.min() < res / 2  # and the first row and column are used
