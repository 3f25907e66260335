"""How a top view covers the map: blocks of cells when the map is big, limits and labels in
map-frame metres."""

from __future__ import annotations

from matplotlib.axes import Axes

from ...core.heightmap import HeightMap

MAX_DRAWN_CELLS = 1600
"""Cells per side a top view draws at most (a figure is ~1000 px wide): a bigger map is
drawn by the tallest cell of each block, so towers stay visible and memory stays small."""


def block_factor(height_map: HeightMap, max_side: int) -> int:
    """Cells per side of the blocks that draw the map in at most max_side of them a side."""
    return max(1, -(-max(height_map.rows, height_map.cols) // max_side))


def block_extent(height_map: HeightMap, shape: tuple[int, ...],
                 factor: int) -> tuple[float, float, float, float]:
    """imshow's extent (left, right, bottom, top) of `shape` blocks of factor cells, north up."""
    res, half = height_map.resolution_m, 0.5 * height_map.resolution_m
    # block_max's last blocks east and south are short; the extent covers them as whole
    # blocks, frame_map's limits cut the excess off.
    top = height_map.y_max + half
    return (-half, -half + shape[1] * factor * res, top - shape[0] * factor * res, top)


def frame_map(ax: Axes, height_map: HeightMap, x_label: str = "x east [m]",
              y_label: str = "y north [m]") -> None:
    """Limits at the map's outer cell edges, equal metres both ways, axis labels."""
    half = 0.5 * height_map.resolution_m
    ax.set_xlim(-half, height_map.x_max + half)
    ax.set_ylim(-half, height_map.y_max + half)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.set_aspect("equal")
