"""The height map as the live view's background: a top-view PNG coloured by height."""

from __future__ import annotations

import cv2
import numpy as np

from ..core.heightmap import HeightMap, block_max
from .state import MapImage

MAX_IMAGE_SIDE_PX = 2000
"""Larger maps are drawn at the tallest cell of each block: a browser needs no more pixels, and
a tower one cell wide stays visible."""


def height_map_image(height_map: HeightMap) -> MapImage:
    """Viridis by height (the map's floor, 0 m on image maps, to the tallest matter, as
    `gcs-planner map` draws it), north up."""
    factor = max(1, -(-max(height_map.rows, height_map.cols) // MAX_IMAGE_SIDE_PX))
    heights = block_max(height_map.heights, factor) if factor > 1 else height_map.heights
    floor = height_map.floor_m
    span = max(float(height_map.heights.max()) - floor, 1.0)
    grey = np.clip((np.nan_to_num(heights, nan=floor) - floor) / span * 255.0, 0,
                   255).astype(np.uint8)
    ok, png = cv2.imencode(".png", cv2.applyColorMap(grey, cv2.COLORMAP_VIRIDIS))
    if not ok:
        raise ValueError("could not encode the height map as PNG")
    # Each cell is the square centred on its coordinates; a block covers factor cells.
    half = 0.5 * height_map.resolution_m
    block_m = factor * height_map.resolution_m
    rows, cols = heights.shape
    return MapImage(png.tobytes(), (-half, -half + cols * block_m, -half, -half + rows * block_m))
