"""A real place's top view: its surface hillshaded and coloured by height, building footprints
outlined, axes in metres of its local grid, a scale bar and a north arrow.

The live view's background (`web.maps.height_map_image`) is the same `shaded_relief`, so the
browser shows the place as `gcs-planner map` and `plan --plot` draw it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Final

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import LightSource, ListedColormap, Normalize
from matplotlib.patheffects import withStroke
from matplotlib.text import Annotation
from matplotlib.transforms import ScaledTranslation

from ...core.heightmap import HeightMap, block_max
from .frame import MAX_DRAWN_CELLS, block_extent, block_factor, frame_map

if TYPE_CHECKING:
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    from ...plan.place import Place

LIGHT_GREY = np.array([0.92, 0.92, 0.88, 1.0])
RELIEF_CMAP = ListedColormap(
    0.8 * colormaps["terrain"](np.linspace(0.25, 1.0, 256)) + 0.2 * LIGHT_GREY, name="terrain_land")
"""matplotlib's terrain without its sea blues (the lowest ground green, then yellow, brown, and
white at the tallest matter), a fifth of the way to a light grey: its full green glares."""
LIGHT = LightSource(azdeg=315, altdeg=45)
"""The cartographer's light, from the north-west 45 deg up: shadows fall south-east."""
BLEND_MODE: Final = "soft"
"""Soft light keeps the height colours readable where the hillshade is darkest (overlay and
hsv wash them out or blacken them by walls)."""
FOOTPRINT_STYLE = {"colors": "0.1", "linewidths": 0.45, "alpha": 0.8}
SCALE_BAR_GID = "scale bar"
NORTH_ARROW_GID = "north arrow"
FOOTPRINTS_GID = "footprints"


def relief_norm(height_map: HeightMap) -> Normalize:
    """Colours in map z from the lowest ground (the map's floor) to the tallest matter."""
    low = float(height_map.floor_m)
    return Normalize(low, max(float(height_map.heights.max()), low + 1.0))


def relief_colors(heights: np.ndarray, step_m: float, norm: Normalize) -> np.ndarray:
    """RGB (rows, cols, 3) in 0..1 of heights (row 0 north, cells step_m apart), hillshaded by
    LIGHT and coloured by RELIEF_CMAP."""
    # Unknown cells (none on a placed real map) shade as the lowest ground, not as holes.
    lowest = norm.vmin if norm.vmin is not None else 0.0
    surface = np.nan_to_num(heights.astype(np.float64), nan=lowest)
    rgba = LIGHT.shade(surface, cmap=RELIEF_CMAP, norm=norm, blend_mode=BLEND_MODE,
                       vert_exag=1.0, dx=step_m, dy=step_m)
    return np.ascontiguousarray(rgba[..., :3])


def shaded_relief(height_map: HeightMap, max_side: int = MAX_DRAWN_CELLS) -> tuple[np.ndarray, int]:
    """The map's surface as an RGB array in 0..1 (row 0 north) of at most max_side blocks a
    side, each its tallest cell's; and the block's side in cells (1: every cell)."""
    factor = block_factor(height_map, max_side)
    drawn = height_map.heights if factor == 1 else block_max(height_map.heights, factor)
    step = factor * height_map.resolution_m
    return relief_colors(drawn, step, relief_norm(height_map)), factor


def relief_label(place: Place) -> str:
    """The colour bar's label: map z is height above the ground under the start."""
    return f"height above the start's ground [m] (0 = {place.datum_m:.1f} m AMSL)"


def draw_relief(ax: Axes, height_map: HeightMap, place: Place) -> ScalarMappable:
    """The real place's top view on `ax`; returns what its colour bar shows."""
    rgb, factor = shaded_relief(height_map)
    # Antialiased: a hillshade downsampled to the axes' pixels by nearest cells is speckled.
    ax.imshow(rgb, origin="upper", extent=block_extent(height_map, rgb.shape, factor),
              interpolation="antialiased")
    grid = place.grid
    frame_map(ax, height_map,
              x_label=f"x east [m] (local grid, origin {_degrees(grid.origin_lat_deg, 'N', 'S')}, "
                      f"{_degrees(grid.origin_lon_deg, 'E', 'W')})",
              y_label="y north [m] (true north)")
    draw_footprints(ax, place.survey.footprints)
    res = height_map.resolution_m
    draw_scale_bar(ax, height_map.x_max + res, height_map.y_max + res)
    draw_north_arrow(ax)
    return ScalarMappable(norm=relief_norm(height_map), cmap=RELIEF_CMAP)


def draw_footprints(ax: Axes, footprints: object | None) -> LineCollection | None:
    """Outline a vector source's footprints ((geometry, top_m) pairs in grid metres); None when
    the source has none (rasters, point clouds)."""
    import shapely

    if not footprints:
        return None
    pairs: Sequence[tuple[object, float]] = footprints  # type: ignore[assignment]
    geometries = np.array([geometry for geometry, _ in pairs], dtype=object)
    # Areas only (a city model's lines and points outline nothing); a polygon's boundary is
    # its rings, so outlines and courtyards are one line each.
    parts = shapely.get_parts(geometries)
    areas = parts[shapely.get_dimensions(parts) == 2]
    lines = shapely.get_parts(shapely.boundary(areas))
    coordinates, owner = shapely.get_coordinates(lines, return_index=True)
    if not len(coordinates):
        return None
    cuts = np.flatnonzero(np.diff(owner)) + 1
    outlines = np.split(coordinates, cuts)
    collection = LineCollection(outlines, zorder=3, gid=FOOTPRINTS_GID,
                                label=f"footprints ({len(pairs)})", **FOOTPRINT_STYLE)
    ax.add_collection(collection)
    return collection


def scale_length_m(span_m: float) -> float:
    """A round length (1, 2 or 5 times a power of ten) of at most a fifth of span_m."""
    most = span_m / 5.0
    power = 10.0 ** math.floor(math.log10(most))
    return next(m * power for m in (5.0, 2.0, 1.0) if m * power <= most)


def draw_scale_bar(ax: Axes, width_m: float, height_m: float) -> AnchoredSizeBar:
    """A bar of a round length of at most a fifth of the map's width_m, lower left."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    length = scale_length_m(width_m)
    # A hundredth of the map's height is a few points whatever its shape; a short bar thinner.
    bar = AnchoredSizeBar(ax.transData, length, f"{length:g} m", loc="lower left", pad=0.35,
                          borderpad=0.6, sep=3, frameon=True,
                          size_vertical=min(height_m / 100.0, length / 10.0),
                          color="black")
    bar.patch.set(alpha=0.75, edgecolor="none")
    bar.set_gid(SCALE_BAR_GID)
    ax.add_artist(bar)
    return bar


def draw_north_arrow(ax: Axes) -> Annotation:
    """An arrow "N" at the lower right (the legend takes the upper right): the grid's y is true
    north (a local transverse Mercator at its origin, unlike UTM's grid north), so it points
    straight up."""
    foot = (0.94, 0.035)  # the letter's foot in axes fraction; the head 40 pt above it
    figure = ax.get_figure()
    assert figure is not None, "an axes being drawn on is in a figure"
    head = ax.transAxes + ScaledTranslation(0.0, 40.0 / 72.0, figure.dpi_scale_trans)
    return ax.annotate(
        "N", xy=foot, xycoords=head, xytext=foot, textcoords="axes fraction", ha="center",
        va="bottom", fontsize="large", fontweight="bold", gid=NORTH_ARROW_GID,
        path_effects=[withStroke(linewidth=3, foreground="white")],
        arrowprops={"facecolor": "black", "edgecolor": "white", "width": 4, "headwidth": 12,
                    "headlength": 11, "shrink": 0.0})


def _degrees(value: float, positive: str, negative: str) -> str:
    return f"{abs(value):.5f}° {positive if value >= 0 else negative}"
