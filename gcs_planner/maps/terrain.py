"""What a survey leaves unknown, made known: cells without data, and the bare ground under
a surface that has none. Pure numpy / OpenCV / SciPy on the grid's arrays."""

from __future__ import annotations

import math
from typing import Literal

import cv2
import numpy as np
from scipy import ndimage

__all__ = ["GROUND_WINDOW_M", "estimate_ground", "fill_ground", "fill_nodata"]

GROUND_WINDOW_M = 80.0
"""Width of the opening that takes the ground from a surface: anything narrower (a building,
a tree, a block of houses) is removed; wider, it counts as ground. Too narrow only lowers the
ground under big buildings, which lowers the AGL ceiling there: the safe side."""
FILL_SEARCH_CELLS = 200.0
"""How far fillnodata looks for data around a hole; a bigger hole's middle takes the nearest."""
_GROUND_CELL_M = 4.0
"""The opening runs on blocks of about this size (their lowest cell): the ground varies slowly
and a 16 M-cell grid opens in well under a second."""


def fill_nodata(surface: np.ndarray, mode: Literal["fill", "matter"],
                matter_top_m: float) -> tuple[np.ndarray, int]:
    """(surface without NaN, cells that were NaN). fill: GDAL's fillnodata (inverse-distance
    weighting of the cells with data around each hole, up to FILL_SEARCH_CELLS away: a canal
    becomes a surface spanning its banks, a hole in a roof the roof), the nearest cell with
    data beyond; matter: NaN cells become matter up to matter_top_m."""
    missing = np.isnan(surface)
    count = int(missing.sum())
    if count == 0:
        return surface, 0
    if count == surface.size:
        raise ValueError("no cell of the map has data")
    if mode == "matter":
        out = surface.copy()
        out[missing] = np.float32(matter_top_m)
        return out, count
    from rasterio.fill import fillnodata

    out = fillnodata(np.nan_to_num(surface, nan=0.0), mask=~missing,
                     max_search_distance=FILL_SEARCH_CELLS).astype(np.float32, copy=False)
    left = missing & ~np.isfinite(out)
    if left.any():  # else no full-size copy (each costs ~0.2 s of fresh pages at 16 M cells)
        out[left] = np.float32(np.nan)
        out, _ = fill_ground(out)
    return out, count


def fill_ground(ground: np.ndarray) -> tuple[np.ndarray, int]:
    """Ground with NaN cells (under buildings, where no ground point fell) filled from the
    nearest ground cell; (filled, cells filled)."""
    missing = np.isnan(ground)
    count = int(missing.sum())
    if count == 0 or count == ground.size:
        return ground, count
    nearest = ndimage.distance_transform_edt(missing, return_distances=False,
                                             return_indices=True)
    out = ground.copy()
    out[missing] = ground[nearest[0][missing], nearest[1][missing]]
    return out, count


def estimate_ground(surface: np.ndarray, resolution_m: float) -> np.ndarray:
    """The bare ground under a surface with no ground of its own: a grey opening (erosion then
    dilation) of the surface by a GROUND_WINDOW_M square, on blocks of their lowest cell; never
    above the surface."""
    block = max(1, int(round(_GROUND_CELL_M / resolution_m)))
    rows, cols = surface.shape
    coarse = surface
    if block > 1:
        pad_r, pad_c = (-rows) % block, (-cols) % block
        padded = np.pad(surface, ((0, pad_r), (0, pad_c)), mode="edge")
        coarse = padded.reshape(padded.shape[0] // block, block, padded.shape[1] // block,
                                block).min(axis=(1, 3))
    size = max(3, 2 * math.ceil(GROUND_WINDOW_M / (2 * resolution_m * block)) + 1)
    kernel = np.ones((size, size), np.uint8)
    opened = cv2.dilate(cv2.erode(coarse, kernel, borderType=cv2.BORDER_REPLICATE), kernel,
                        borderType=cv2.BORDER_REPLICATE)
    if block > 1:
        opened = np.repeat(np.repeat(opened, block, axis=0), block, axis=1)[:rows, :cols]
    # In place (cv2 and np.repeat made it): one full-size array fewer to page in.
    ground: np.ndarray = np.ascontiguousarray(np.minimum(opened, surface, out=opened),
                                              dtype=np.float32)
    return ground
