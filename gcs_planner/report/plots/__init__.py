"""Figures with matplotlib (object API, no pyplot state; PNG through the Agg canvas).

Every figure that shows the world draws its background with `draw_height_map` (top view)
or `draw_matter_3d`, and marks start and goal with `draw_endpoints`, so all plots share one
colour scale and frame: map-frame metres, x east, y north.
"""

from .map import (
    HEIGHT_CMAP,
    draw_endpoints,
    draw_height_map,
    draw_matter_3d,
    map_figure,
    save_figure,
)

__all__ = [
    "HEIGHT_CMAP",
    "draw_endpoints",
    "draw_height_map",
    "draw_matter_3d",
    "map_figure",
    "save_figure",
]
