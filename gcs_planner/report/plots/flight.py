"""Flight figures (thesis figures 4.13 a and b): flown vs planned in 3D, and the distance to
the path over time. One PNG with both panels; a flight replanned in the air (a zone, a
clear_zone, a goto) has each hand-over marked on both and the plans it replaced drawn faintly,
the keep-out zones it ended with are drawn in 3D, and the wind (planned, and the autopilot's
estimate) as arrows on a top view in the 3D panel's corner. Legends stand outside the panels."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ...core.heightmap import HeightMap
from ..metrics import FlightReport, FlightSamples, PlanSegment
from ..wind import wind_arrows
from .map import draw_endpoints, draw_matter_3d, draw_zones, save_figure

if TYPE_CHECKING:
    from mpl_toolkits.mplot3d import Axes3D

    from ...plan.zones import Zone

__all__ = ["WIND_GID", "flight_figure", "handover_text", "plot_flight"]

HANDOVER_COLOR = "gold"
HANDOVER_GID = "hand-over"
WIND_GID = "wind {}"
"""The gid of a wind arrow: "wind planned", "wind estimated"."""
WIND_COLORS = {"planned": "tab:cyan", "estimated": "tab:purple"}


def flight_figure(
    samples: FlightSamples,
    planned: np.ndarray,
    report: FlightReport,
    *,
    height_map: HeightMap | None = None,
    cross_track_limit_m: float | None = None,
    title: str = "",
    zones: Sequence[Zone] = (),
    segments: Sequence[PlanSegment] = (),
    ground: np.ndarray | None = None,
) -> Figure:
    """The flight figure:

    (a) planned path and flown track in 3D (over the matter when a map is given: the map
    before the zones), the keep-out zones (draw_zones; ground: the bare ground's z per cell),
    each hand-over to a new plan (segments after the first: a marker on the track at the
    segment's first sample, its reason and latency), the plans replaced drawn faintly, and
    the report's wind (planned, estimated) as arrows on a top view in the panel's corner,
    labelled in the legend;
    (b) cross-track error over time with its maximum and RMS (and a limit line, e.g. the
    1 m target), each hand-over a vertical line. Statistics cover the report's traverse, as
    the report's do; the landing after it is drawn apart and labelled excluded."""
    planned = np.asarray(planned, dtype=np.float64)
    flown = np.asarray(samples.position, dtype=np.float64)
    figure = Figure(figsize=(14.0, 5.6), dpi=100, layout="constrained")
    space = figure.add_subplot(1, 2, 1, projection="3d")
    error = figure.add_subplot(1, 2, 2)

    if height_map is not None:
        draw_matter_3d(space, height_map)
    else:
        space.set_xlabel("x east [m]")
        space.set_ylabel("y north [m]")
        space.set_zlabel("z up [m]")
    if zones:
        if height_map is None:
            raise ValueError("drawing zones needs the height map")
        draw_zones(space, zones, height_map, ground)
    for k, segment in enumerate(segments[:-1]):
        space.plot(*np.asarray(segment.planned, dtype=np.float64).T, color="tab:blue",
                   linewidth=1.0, linestyle=":", alpha=0.6, zorder=5,
                   label="replaced plans" if k == 0 else None)
    space.plot(*planned.T, color="tab:blue", linewidth=2.0, label="planned", zorder=5)
    if len(flown):
        space.plot(*flown.T, color="tab:orange", linewidth=1.4, linestyle="--", label="flown",
                   zorder=6)
    handovers = [(min(s.first_sample, len(flown) - 1), handover_text(s))
                 for s in segments[1:]] if len(flown) else []
    _mark_handovers_3d(space, flown, handovers)
    first = np.asarray(segments[0].planned, dtype=np.float64) if segments else planned
    draw_endpoints(space, first[0], planned[-1])
    _draw_wind(space, report)
    space.legend(loc="upper right", bbox_to_anchor=(0.0, 1.0), fontsize="small")
    space.set_title("a) flown vs planned")
    space.view_init(elev=30, azim=-120)

    t = np.asarray(samples.t_s, dtype=np.float64)
    t = t - t[0] if len(t) else t
    cross = np.asarray(samples.cross_track_m, dtype=np.float64)
    end = report.traverse_samples
    error.plot(t[:end], cross[:end], color="tab:orange", linewidth=1.2,
               label="distance to path (traverse)")
    if end < len(t):
        error.plot(t[end - 1:], cross[end - 1:], color="lightgrey", linewidth=1.0,
                   label="landing at the goal (excluded)")
    error.axhline(report.max_cross_track_m, color="tab:red", linestyle=":",
                  label=f"max {report.max_cross_track_m:.2f} m")
    error.axhline(report.rms_cross_track_m, color="tab:green", linestyle=":",
                  label=f"RMS {report.rms_cross_track_m:.2f} m")
    if cross_track_limit_m is not None:
        error.axhline(cross_track_limit_m, color="grey", linestyle="--", linewidth=0.8,
                      label=f"limit {cross_track_limit_m:g} m")
    _mark_handovers_in_time(error, t, handovers)
    error.set_xlabel("time [s]")
    error.set_ylabel("distance to closest path point [m]")
    error.set_ylim(bottom=0.0)
    error.grid(True, alpha=0.3)
    error.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    error.set_title("b) navigation error")
    if title:
        figure.suptitle(title)
    return figure


def plot_flight(path: str | Path, samples: FlightSamples, planned: np.ndarray,
                report: FlightReport, **options: Any) -> Path:
    """Write flight_figure(samples, planned, report, **options) to `path` (PNG by suffix) and
    return the path."""
    return save_figure(flight_figure(samples, planned, report, **options), path)


def _draw_wind(space: Axes3D, report: FlightReport) -> None:
    """Each wind of the report as an arrow blowing across a top view (east right, north up)
    in the corner of the 3D panel, its length by its speed, its label in the panel's
    legend: a horizontal arrow in 3D reads ambiguously."""
    arrows = wind_arrows(report.wind)
    if not arrows:
        return
    rose = space.inset_axes((0.8, 0.74, 0.2, 0.26))
    rose.set_xlim(-1.25, 1.25)
    rose.set_ylim(-1.25, 1.25)
    rose.set_aspect("equal")
    rose.set_xticks([])
    rose.set_yticks([])
    rose.set_title("wind (north up)", fontsize="x-small")
    strongest = max(math.hypot(a.east_m_s, a.north_m_s) for a in arrows) or 1.0
    for k, arrow in enumerate(arrows):
        d = np.array([arrow.east_m_s, arrow.north_m_s]) * (1.8 / strongest)
        across = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-9)
        tail = -0.5 * d + (k - 0.5 * (len(arrows) - 1)) * 0.3 * across  # alike winds side by side
        color = WIND_COLORS[arrow.kind]
        rose.annotate("", xy=tuple(tail + d), xytext=tuple(tail), gid=WIND_GID.format(arrow.kind),
                      arrowprops={"arrowstyle": "-|>", "color": color, "linewidth": 2.0,
                                  "mutation_scale": 12})
        space.plot([], [], [], color=color, linewidth=2.0, label=arrow.label)


def handover_text(segment: PlanSegment) -> str:
    """A hand-over's annotation: why the plan changed, and how long it took (ms) when known."""
    if segment.latency_s is None:
        return segment.reason
    return f"{segment.reason}, {segment.latency_s * 1000.0:.0f} ms"


def _mark_handovers_3d(space: Axes3D, flown: np.ndarray,
                       handovers: list[tuple[int, str]]) -> None:
    for k, (sample, text) in enumerate(handovers):
        x, y, z = (float(v) for v in flown[sample])
        space.scatter([x], [y], [z], s=90, marker="D", color=HANDOVER_COLOR, edgecolors="black",
                      depthshade=False, zorder=12, gid=HANDOVER_GID,
                      label="hand-over to a new plan" if k == 0 else None)
        space.text(x, y, z + 4.0, text, fontsize="small", zorder=13, ha="left", va="bottom",
                   bbox={"boxstyle": "round,pad=0.2", "facecolor": "white", "alpha": 0.8,
                         "edgecolor": HANDOVER_COLOR})


def _mark_handovers_in_time(error: Axes, t: np.ndarray,
                            handovers: list[tuple[int, str]]) -> None:
    for k, (sample, text) in enumerate(handovers):
        error.axvline(float(t[sample]), color="goldenrod", linewidth=1.0, linestyle="-.",
                      gid=HANDOVER_GID, label="hand-over" if k == 0 else None)
        error.annotate(text, xy=(float(t[sample]), 1.0), xycoords=("data", "axes fraction"),
                       xytext=(3, -3), textcoords="offset points", ha="left", va="top",
                       rotation=90, fontsize="x-small", color="0.25")
