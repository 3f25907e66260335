"""The height map drawn as a top view and as 3D matter (thesis figures 3.5 and 4.1)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict, TypeGuard

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.image import AxesImage

from ...core.heightmap import HeightMap, block_max
from ...errors import GcsPlannerError

if TYPE_CHECKING:
    from mpl_toolkits.mplot3d import Axes3D

HEIGHT_CMAP = "viridis"


class MarkerStyle(TypedDict):
    """Keyword arguments of Axes.scatter that mark an endpoint."""

    color: str
    marker: str
    label: str


START_STYLE: MarkerStyle = {"color": "tab:green", "marker": "o", "label": "start"}
GOAL_STYLE: MarkerStyle = {"color": "tab:red", "marker": "*", "label": "goal"}


def _is_3d(ax: Axes) -> TypeGuard[Axes3D]:
    return hasattr(ax, "zaxis")


MAX_DRAWN_CELLS = 1600
"""Cells per side a top view draws at most (a figure is ~1000 px wide): a bigger map is
drawn by the tallest cell of each block, so towers stay visible and memory stays small."""


def draw_height_map(ax: Axes, height_map: HeightMap, vmax: float | None = None) -> AxesImage:
    """Top view coloured by height, in map-frame metres; returns the image for a colour bar.

    Each cell is drawn as the square centred on its coordinates, so overlays in metres line up;
    over MAX_DRAWN_CELLS per side, each block of cells as one square of its tallest.
    """
    res, half = height_map.resolution_m, 0.5 * height_map.resolution_m
    factor = max(1, -(-max(height_map.rows, height_map.cols) // MAX_DRAWN_CELLS))
    drawn = height_map.heights if factor == 1 else block_max(height_map.heights, factor)
    # block_max pads the last blocks east and south; the extent covers the padding, the
    # limits below cut it off.
    top = height_map.y_max + half
    extent = (-half, -half + drawn.shape[1] * factor * res,
              top - drawn.shape[0] * factor * res, top)
    image = ax.imshow(
        drawn, origin="upper", extent=extent, cmap=HEIGHT_CMAP,
        vmin=height_map.floor_m,
        vmax=vmax if vmax is not None else max(float(height_map.heights.max()),
                                               height_map.floor_m + 1.0),
        interpolation="nearest",
    )
    ax.set_xlim(-half, height_map.x_max + half)
    ax.set_ylim(-half, top)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_aspect("equal")
    return image


def draw_matter_3d(ax: Axes3D, height_map: HeightMap, max_cells: int = 140) -> None:
    """The matter as a surface over the map, downsampled to at most max_cells per side."""
    factor = max(1, int(np.ceil(max(height_map.rows, height_map.cols) / max_cells)))
    coarse = block_max(height_map.heights[::-1], factor)  # [north, east] from y = 0; keeps towers
    step = factor * height_map.resolution_m
    x = np.arange(coarse.shape[1]) * step
    y = np.arange(coarse.shape[0]) * step
    xx, yy = np.meshgrid(np.minimum(x, height_map.x_max), np.minimum(y, height_map.y_max))
    vmin = height_map.floor_m  # the map's lowest ground (0 on image maps)
    vmax = max(float(height_map.heights.max()), vmin + 1.0)
    # Painter's order by zorder, not depth: markers and paths drawn later stay visible.
    ax.computed_zorder = False
    ax.plot_surface(xx, yy, coarse, cmap=HEIGHT_CMAP, vmin=vmin, vmax=vmax, linewidth=0,
                    antialiased=False, rcount=coarse.shape[0], ccount=coarse.shape[1], zorder=1)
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


def draw_endpoints(ax: Axes, start: Sequence[float] | None, goal: Sequence[float]) -> None:
    """Mark start (if known) and goal on a top view (with a legend) or a 3D axes."""
    for point, style in ((start, START_STYLE), (goal, GOAL_STYLE)):
        if point is None:
            continue
        x, y, z = (float(v) for v in point)
        if _is_3d(ax):
            ax.plot([x, x], [y, y], [0.0, z], color=style["color"], linewidth=2, zorder=10)
            ax.scatter([x], [y], [z], s=160, edgecolors="white", depthshade=False, zorder=11,
                       **style)
        else:
            ax.scatter([x], [y], s=160, edgecolors="white", zorder=5, color=style["color"],
                       marker=style["marker"], label=f"{style['label']} (z {z:g} m)")
    if not _is_3d(ax):
        ax.legend(loc="upper right", fontsize="small", framealpha=0.8)


def map_figure(height_map: HeightMap, start: Sequence[float] | None, goal: Sequence[float],
               title: str = "", three_d: bool = True) -> Figure:
    """Top view with colour bar, and beside it the 3D matter, start and goal on both."""
    figure = Figure(figsize=(15.0, 5.6) if three_d else (9.0, 6.0), dpi=100, layout="constrained")
    if three_d:
        top = figure.add_subplot(1, 2, 1)
        space = figure.add_subplot(1, 2, 2, projection="3d")
    else:
        top = figure.add_subplot(1, 1, 1)
    image = draw_height_map(top, height_map)
    draw_endpoints(top, start, goal)
    figure.colorbar(image, ax=top, label="height of matter [m]", shrink=0.85)
    if three_d:
        draw_matter_3d(space, height_map)
        draw_endpoints(space, start, goal)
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
