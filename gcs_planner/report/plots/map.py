"""The height map drawn as a top view and as 3D matter (thesis figures 3.5 and 4.1)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict, TypeGuard

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Polygon
from matplotlib.patheffects import withStroke

from ...core.heightmap import HeightMap, block_max
from ...errors import GcsPlannerError
from .frame import MAX_DRAWN_CELLS, block_extent, block_factor, frame_map
from .relief import RELIEF_CMAP, draw_relief, relief_label, relief_norm

if TYPE_CHECKING:
    from mpl_toolkits.mplot3d import Axes3D

    from ...plan.place import Place
    from ...plan.zones import Zone

HEIGHT_CMAP = "viridis"


class MarkerStyle(TypedDict):
    """Keyword arguments of Axes.scatter that mark an endpoint."""

    color: str
    marker: str
    label: str


START_STYLE: MarkerStyle = {"color": "tab:green", "marker": "o", "label": "start"}
GOAL_STYLE: MarkerStyle = {"color": "tab:red", "marker": "*", "label": "goal"}


ZONE_COLOR = "crimson"
"""Keep-out zones: an outline, a light fill and a hatch of this colour (apart from viridis and
from the relief's greens and browns)."""
ZONE_FILL_ALPHA = 0.14
ZONE_HATCH = "///"
ZONE_LABEL = "keep-out zone"
ZONE_UNDER_LABEL = "keep-out zone with a floor (flown under)"
ZONE_GID = "zone {}"
"""The gid of a zone's patch (top view) or faces (3D): "zone crane-3"."""


def _is_3d(ax: Axes) -> TypeGuard[Axes3D]:
    return hasattr(ax, "zaxis")


def draw_height_map(ax: Axes, height_map: HeightMap, vmax: float | None = None) -> AxesImage:
    """Top view coloured by height, in map-frame metres; returns the image for a colour bar.

    Each cell is drawn as the square centred on its coordinates, so overlays in metres line up;
    over MAX_DRAWN_CELLS per side, each block of cells as one square of its tallest.
    """
    factor = block_factor(height_map, MAX_DRAWN_CELLS)
    drawn = height_map.heights if factor == 1 else block_max(height_map.heights, factor)
    image = ax.imshow(
        drawn, origin="upper", extent=block_extent(height_map, drawn.shape, factor),
        cmap=HEIGHT_CMAP, vmin=height_map.floor_m,
        vmax=vmax if vmax is not None else max(float(height_map.heights.max()),
                                               height_map.floor_m + 1.0),
        interpolation="nearest",
    )
    frame_map(ax, height_map)
    return image


def draw_top_view(ax: Axes, height_map: HeightMap,
                  place: Place | None = None) -> tuple[ScalarMappable, str]:
    """A picture map by height (draw_height_map), a real place as its relief (draw_relief);
    returns what the colour bar shows and its label."""
    if place is None:
        return draw_height_map(ax, height_map), "height of matter [m]"
    return draw_relief(ax, height_map, place), relief_label(place)


def draw_matter_3d(ax: Axes3D, height_map: HeightMap, max_cells: int = 140,
                   relief: bool = False) -> None:
    """The matter as a surface over the map, downsampled to at most max_cells per side;
    `relief`: hillshaded in the top view's relief colours (a real place), else by height."""
    factor = max(1, int(np.ceil(max(height_map.rows, height_map.cols) / max_cells)))
    coarse = block_max(height_map.heights[::-1], factor)  # [north, east] from y = 0; keeps towers
    step = factor * height_map.resolution_m
    x = np.arange(coarse.shape[1]) * step
    y = np.arange(coarse.shape[0]) * step
    xx, yy = np.meshgrid(np.minimum(x, height_map.x_max), np.minimum(y, height_map.y_max))
    # Painter's order by zorder, not depth: markers and paths drawn later stay visible.
    ax.computed_zorder = False
    surface_style = {"linewidth": 0, "antialiased": False, "rcount": coarse.shape[0],
                     "ccount": coarse.shape[1], "zorder": 1}
    if relief:  # the top view's colours; a hillshade would stripe the walls at this size
        ax.plot_surface(xx, yy, coarse, cmap=RELIEF_CMAP, norm=relief_norm(height_map),
                        **surface_style)
    else:
        vmin = height_map.floor_m  # the map's lowest ground (0 on image maps)
        vmax = max(float(height_map.heights.max()), vmin + 1.0)
        ax.plot_surface(xx, yy, coarse, cmap=HEIGHT_CMAP, vmin=vmin, vmax=vmax, **surface_style)
    ax.set_xlim(0, height_map.x_max)
    ax.set_ylim(0, height_map.y_max)
    ax.set_zlim(height_map.floor_m, height_map.ceiling_m)
    # True proportions would make a flat slab; keep z at least a third of the longest side.
    longest = max(height_map.x_max, height_map.y_max)
    ax.set_box_aspect((height_map.x_max, height_map.y_max,
                       max(height_map.ceiling_m - height_map.floor_m, longest / 3)))
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")


def endpoint_edge(place: Place | None) -> str:
    """White around the markers on viridis; black on a relief, whose green ground would
    swallow the start's green."""
    return "white" if place is None else "black"


def draw_endpoints(ax: Axes, start: Sequence[float] | None, goal: Sequence[float],
                   edge_color: str = "white") -> None:
    """Mark start (if known) and goal on a top view (with a legend) or a 3D axes; markers
    edged in edge_color (see endpoint_edge)."""
    for point, style in ((start, START_STYLE), (goal, GOAL_STYLE)):
        if point is None:
            continue
        x, y, z = (float(v) for v in point)
        if _is_3d(ax):
            ax.plot([x, x], [y, y], [0.0, z], color=style["color"], linewidth=2, zorder=10)
            ax.scatter([x], [y], [z], s=160, edgecolors=edge_color, depthshade=False, zorder=11,
                       **style)
        else:
            ax.scatter([x], [y], s=160, edgecolors=edge_color, zorder=5, color=style["color"],
                       marker=style["marker"], label=f"{style['label']} (z {z:g} m)")
    if not _is_3d(ax):
        ax.legend(loc="upper right", fontsize="small", framealpha=0.8)


def draw_zones(ax: Axes, zones: Sequence[Zone], height_map: HeightMap | None = None,
               ground: np.ndarray | None = None) -> list[Artist]:
    """The keep-out zones on a top view or a 3D axes: outline, light fill (and hatch on a top
    view), labelled with the id; a zone with a floor (flown under, plan.zones) drawn dashed.
    The first zone of each kind carries the legend's label (call before the legend is made).

    A top view labels each zone at a point of it on the map (height_map: the map's bounds). A
    3D axes draws a prism from the zone's floor to its ceiling (an unlimited zone: to the map's
    ceiling there) above the ground at a point of the zone: ground, the bare ground's z per cell
    (plan.zones.ground_z; None: z = 0); needs height_map. Returns the artists drawn."""
    drawn: list[Artist] = []
    labelled: set[str] = set()
    for zone in zones:
        under = zone.floor_m > 0.0
        kind = ZONE_UNDER_LABEL if under else ZONE_LABEL
        label = kind if kind not in labelled else None
        labelled.add(kind)
        if _is_3d(ax):
            if height_map is None:
                raise ValueError("draw_zones on a 3D axes needs the height map")
            drawn += _zone_prism(ax, zone, height_map, ground, label)
            continue
        patch = Polygon(zone.polygon, closed=True, facecolor=to_rgba(ZONE_COLOR, ZONE_FILL_ALPHA),
                        edgecolor=ZONE_COLOR, hatch=ZONE_HATCH, linewidth=1.6,
                        linestyle="--" if under else "-", zorder=4, label=label,
                        gid=ZONE_GID.format(zone.id))
        ax.add_patch(patch)
        x, y = _zone_label_point(zone, height_map)
        text = ax.text(x, y, zone.id, color=ZONE_COLOR, fontsize="small", fontweight="bold",
                       ha="center", va="center", zorder=6, clip_on=True,
                       path_effects=[withStroke(linewidth=2.5, foreground="white")])
        drawn += [patch, text]
    return drawn


def _zone_label_point(zone: Zone, height_map: HeightMap | None) -> tuple[float, float]:
    """A point inside the zone, and on the map where some of the zone is."""
    import shapely

    shape = zone.shape
    if height_map is not None:
        on_map = shape.intersection(shapely.box(0.0, 0.0, height_map.x_max, height_map.y_max))
        if not on_map.is_empty and on_map.area > 0.0:
            shape = on_map
    point = shape.representative_point()
    return float(point.x), float(point.y)


def _zone_prism(ax: Axes3D, zone: Zone, height_map: HeightMap, ground: np.ndarray | None,
                label: str | None) -> list[Artist]:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    x, y = _zone_label_point(zone, height_map)
    row, col = height_map.cell_of(np.array([x, y]))
    base = 0.0 if ground is None else float(ground[row, col])
    sky = (float(height_map.ceiling[row, col]) if height_map.ceiling is not None
           else height_map.ceiling_m)
    bottom = base + zone.floor_m
    top = sky if zone.ceiling_m is None else min(base + zone.ceiling_m, sky)
    ring = np.vstack([zone.polygon, zone.polygon[:1]])
    low = np.column_stack([ring, np.full(len(ring), bottom)])
    high = np.column_stack([ring, np.full(len(ring), top)])
    sides = [np.vstack([low[k], low[k + 1], high[k + 1], high[k]]) for k in range(len(ring) - 1)]
    faces = Poly3DCollection([*sides, high[:-1]], facecolors=to_rgba(ZONE_COLOR, 0.08),
                             edgecolors="none", zorder=4, gid=ZONE_GID.format(zone.id))
    ax.add_collection3d(faces)
    style = "--" if zone.floor_m > 0.0 else "-"
    drawn: list[Artist] = [faces]
    for k, outline in enumerate((low, high)):
        drawn += ax.plot(*outline.T, color=ZONE_COLOR, linewidth=1.2, linestyle=style,
                         zorder=4, label=label if k == 0 else None)
    # A few upright edges: every corner of a polygon of a few, four of a circle's many.
    corners = ring[:-1]
    step = max(1, len(corners) // 4) if len(corners) > 8 else 1
    for cx, cy in corners[::step]:
        drawn += ax.plot([cx, cx], [cy, cy], [bottom, top], color=ZONE_COLOR, linewidth=0.8,
                         linestyle=style, zorder=4)
    drawn.append(ax.text(x, y, top, zone.id, color=ZONE_COLOR, fontsize="small",
                         fontweight="bold", ha="center", va="bottom", zorder=12))
    return drawn


def map_figure(height_map: HeightMap, start: Sequence[float] | None, goal: Sequence[float],
               title: str = "", three_d: bool = True, place: Place | None = None,
               zones: Sequence[Zone] = (), ground: np.ndarray | None = None) -> Figure:
    """Top view with colour bar, and beside it the 3D matter, start and goal on both; a real
    place (`place`) as its relief; the keep-out zones on both (draw_zones: height_map is then
    the map before the zones, ground the bare ground's z per cell)."""
    figure = Figure(figsize=(15.0, 5.6) if three_d else (9.0, 6.0), dpi=100, layout="constrained")
    if three_d:
        top = figure.add_subplot(1, 2, 1)
        space = figure.add_subplot(1, 2, 2, projection="3d")
    else:
        top = figure.add_subplot(1, 1, 1)
    colors, label = draw_top_view(top, height_map, place)
    edge = endpoint_edge(place)
    draw_zones(top, zones, height_map)
    draw_endpoints(top, start, goal, edge)
    figure.colorbar(colors, ax=top, label=label, shrink=0.85)
    if three_d:
        draw_matter_3d(space, height_map, relief=place is not None)
        draw_zones(space, zones, height_map, ground)
        draw_endpoints(space, start, goal, edge)
        space.view_init(elev=35, azim=-120)
    if title:
        figure.suptitle(title)
    return figure


def save_figure(figure: Figure, path: str | Path) -> Path:
    """Write a figure (format from the suffix), creating folders; one-line error on failure."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path)
    except (OSError, ValueError) as exc:
        raise GcsPlannerError(f"cannot write figure {path}: {exc}") from None
    return path
