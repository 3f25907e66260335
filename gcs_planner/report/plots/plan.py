"""The plan over the map: RRT* tree, the candidates (the best route of each homotopy class,
with length, flight time and climb), the chosen and the smoothed path (thesis figures 3.11,
4.4 and 4.12), as a top view, a 3D view and an altitude profile."""

from __future__ import annotations

from typing import TypedDict

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from ...core.geometry import arc_length
from ...plan.pipeline import PlanResult
from ...plan.world import World, ground_z
from .map import draw_endpoints, draw_matter_3d, draw_top_view, draw_zones, endpoint_edge

CANDIDATE_COLORS = ("tab:orange", "tab:purple", "tab:cyan", "tab:olive", "tab:pink", "tab:brown")


class LineStyle(TypedDict, total=False):
    """Keyword arguments of Axes.plot that style a path."""

    color: str
    linestyle: str
    linewidth: float


RRT_STYLE: LineStyle = {"color": "tab:red", "linestyle": "--", "linewidth": 1.2}
FINAL_STYLE: LineStyle = {"color": "black", "linewidth": 2.2}
LEGEND_BESIDE_ASPECT = 1.4
"""A real place this many times taller than wide has its top view's legend beside the map:
the legend of a plan covers a third of a narrow map (a wider one has no room beside it)."""


def _tree_segments(result: PlanResult) -> np.ndarray:
    nodes, parents = result.rrt.nodes, result.rrt.parents
    child = np.flatnonzero(parents >= 0)
    return np.stack([nodes[parents[child]], nodes[child]], axis=1)  # (E, 2, 3)


def plan_figure(world: World, result: PlanResult, title: str = "") -> Figure:
    """Top view (tree, RRT* path, candidates, final, keep-out zones), 3D view and altitude
    profile; the map is drawn as it is before the zones, which are drawn on it."""
    figure = Figure(figsize=(16.0, 9.0), dpi=100, layout="constrained")
    grid = figure.add_gridspec(2, 2, height_ratios=(3, 1.3))
    top = figure.add_subplot(grid[0, 0])
    space = figure.add_subplot(grid[0, 1], projection="3d")
    profile = figure.add_subplot(grid[1, :])
    start, goal = result.waypoints[0], result.waypoints[-1]
    bare = world.bare_height_map

    colors, label = draw_top_view(top, bare, world.place)
    figure.colorbar(colors, ax=top, label=label, shrink=0.8)
    edges = _tree_segments(result)
    # An (E, 2, 2) array is a sequence of segments; matplotlib's stubs say Sequence only.
    top.add_collection(LineCollection(edges[:, :, :2],  # type: ignore[arg-type]
                                      colors="white", linewidths=0.3, alpha=0.5,
                                      label=f"RRT* tree ({len(edges)} edges)"))
    space.add_collection3d(_tree_3d(edges))
    lines = [(result.rrt_path, f"RRT* {result.rrt.length_m:.1f} m", RRT_STYLE)]
    for k, c in enumerate(result.candidates):
        mark = " (chosen)" if c.name == result.chosen else ""
        lines.append((c.path, f"{c.name}: {c.length_m:.1f} m, {c.duration_s:.1f} s, "
                              f"climb {c.climb_m:.1f} m{mark}",
                      LineStyle(color=CANDIDATE_COLORS[k % len(CANDIDATE_COLORS)],
                                linewidth=1.4)))
    lines.append((result.waypoints, f"smoothed {result.length_m:.1f} m", FINAL_STYLE))
    for path, label, style in lines:
        top.plot(path[:, 0], path[:, 1], label=label, **style)
    edge = endpoint_edge(world.place)
    draw_zones(top, world.zones, bare)
    draw_endpoints(top, start, goal, edge)  # also draws the legend
    hm = world.height_map
    if world.place is not None and hm.y_max > LEGEND_BESIDE_ASPECT * hm.x_max:
        # A tall place leaves its slot's left empty: the legend goes there, off the map.
        top.legend(loc="upper right", bbox_to_anchor=(-0.2, 1.0), fontsize="small",
                   framealpha=0.8)

    draw_matter_3d(space, bare, relief=world.place is not None)
    draw_zones(space, world.zones, bare, ground_z(world))
    for path, _, style in lines:
        space.plot(path[:, 0], path[:, 1], path[:, 2], zorder=8, **style)
    draw_endpoints(space, start, goal, edge)
    space.view_init(elev=35, azim=-120)

    s = arc_length(result.waypoints)
    ground = bare.height_at(result.waypoints[:, :2])
    inflated = world.free.height_at(result.waypoints[:, :2])
    floor = bare.floor_m
    profile.fill_between(s, floor, ground, color="0.6", step="mid", label="matter under the path")
    kept = "matter and zones" if world.zones else "matter"
    profile.plot(s, inflated, color="0.35", linewidth=0.8, linestyle=":",
                 label=f"{kept} + clearance {world.free.clearance_m:g} m")
    if world.free.ceiling_varies:
        profile.plot(s, world.free.top_at(result.waypoints[:, :2]), color="tab:red",
                     linewidth=0.8, linestyle=":", label="ceiling less the clearance")
    for (path, label, style), c in zip(lines[1:-1], result.candidates, strict=True):
        if c.name != result.chosen:  # the chosen one is the smoothed path below
            cs = arc_length(path)
            profile.plot(cs, path[:, 2], label=label.split(":")[0], alpha=0.8, **style)
    profile.plot(s, result.waypoints[:, 2], label="smoothed path", **FINAL_STYLE)
    speed = profile.twinx()
    speed.plot(result.timed.s_m, result.timed.speed_m_s, color="tab:blue", linewidth=1.0)
    speed.set_ylabel("speed profile [m/s]", color="tab:blue")
    profile.set_xlabel("distance along the path [m]")
    profile.set_ylabel("altitude [m]")
    profile.set_xlim(0.0, max(s[-1], *(arc_length(c.path)[-1] for c in result.candidates)))
    profile.set_ylim(floor, bare.ceiling_m)
    profile.legend(loc="upper left", fontsize="small")
    profile.set_title(
        f"objective {result.objective}: {result.length_m:.1f} m, "
        f"{result.timed.duration_s:.1f} s, min clearance "
        f"{result.min_clearance_m:.2f} m, planned in {result.timings_s['total']:.2f} s",
        fontsize="medium")
    if title:
        figure.suptitle(title)
    return figure


def _tree_3d(edges: np.ndarray):
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    return Line3DCollection(edges, colors="0.3", linewidths=0.2, alpha=0.35, zorder=2)
