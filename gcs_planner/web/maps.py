"""The height map as the live view's background: a top-view PNG, north up, drawn as
`gcs-planner map` draws it (a picture map by height, a real place as its hillshaded relief)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..core.heightmap import HeightMap, block_max
from .state import MapImage

if TYPE_CHECKING:
    from ..plan.place import Place

MAX_IMAGE_SIDE_PX = 2000
"""Larger maps are drawn at the tallest cell of each block: a browser needs no more pixels, and
a tower one cell wide stays visible."""


def height_map_image(height_map: HeightMap, place: Place | None = None) -> MapImage:
    """Viridis by height (the map's floor, 0 m on image maps, to the tallest matter, as
    `gcs-planner map` draws it), north up; a real place (`place`, World.place) as the figures'
    hillshaded relief."""
    if place is not None:
        # Imported here: the relief is matplotlib's, which a picture map's view never needs.
        from ..report.plots.relief import shaded_relief

        rgb, factor = shaded_relief(height_map, MAX_IMAGE_SIDE_PX)
        bgr = cv2.cvtColor(np.round(rgb * 255.0).astype(np.uint8), cv2.COLOR_RGB2BGR)
    else:
        factor = max(1, -(-max(height_map.rows, height_map.cols) // MAX_IMAGE_SIDE_PX))
        heights = block_max(height_map.heights, factor) if factor > 1 else height_map.heights
        floor = height_map.floor_m
        span = max(float(height_map.heights.max()) - floor, 1.0)
        grey = np.clip((np.nan_to_num(heights, nan=floor) - floor) / span * 255.0, 0,
                       255).astype(np.uint8)
        bgr = cv2.applyColorMap(grey, cv2.COLORMAP_VIRIDIS)
    ok, png = cv2.imencode(".png", bgr)
    if not ok:
        raise ValueError("could not encode the height map as PNG")
    # Each cell is the square centred on its coordinates; a block covers factor cells.
    half = 0.5 * height_map.resolution_m
    block_m = factor * height_map.resolution_m
    rows, cols = bgr.shape[:2]
    return MapImage(png.tobytes(), (-half, -half + cols * block_m, -half, -half + rows * block_m))
