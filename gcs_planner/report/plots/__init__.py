"""Figures with matplotlib (object API, no pyplot state; PNG through the Agg canvas).

Every figure that shows the world draws its background with `draw_top_view` (a picture map by
height with `draw_height_map`, a real place as its hillshaded relief with `draw_relief`) or
`draw_matter_3d`, marks start and goal with `draw_endpoints` and the keep-out zones with
`draw_zones`, so all plots share one colour scale and frame: map-frame metres, x east, y north.
"""

from .map import (
    HEIGHT_CMAP,
    draw_endpoints,
    draw_height_map,
    draw_matter_3d,
    draw_top_view,
    draw_zones,
    map_figure,
    save_figure,
)
from .relief import RELIEF_CMAP, draw_relief, shaded_relief

__all__ = [
    "HEIGHT_CMAP",
    "RELIEF_CMAP",
    "draw_endpoints",
    "draw_height_map",
    "draw_matter_3d",
    "draw_relief",
    "draw_top_view",
    "draw_zones",
    "map_figure",
    "save_figure",
    "shaded_relief",
]
