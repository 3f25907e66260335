"""Flight figures (thesis figures 4.13 a and b): flown vs planned in 3D, and the distance to
the path over time. One PNG with both panels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ...core.heightmap import HeightMap
from ..metrics import FlightReport, FlightSamples
from .map import draw_endpoints, draw_matter_3d, save_figure

__all__ = ["plot_flight"]


def plot_flight(
    path: str | Path,
    samples: FlightSamples,
    planned: np.ndarray,
    report: FlightReport,
    *,
    height_map: HeightMap | None = None,
    cross_track_limit_m: float | None = None,
    title: str = "",
) -> Path:
    """Write the flight figure to `path` (PNG by suffix) and return the path.

    (a) planned path and flown track in 3D (over the matter when a map is given);
    (b) cross-track error over time with its maximum and RMS (and a limit line, e.g. the
    1 m target). Statistics cover the report's traverse, as the report's do; the landing
    after it is drawn apart and labelled excluded."""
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
    space.plot(*planned.T, color="tab:blue", linewidth=2.0, label="planned", zorder=5)
    if len(flown):
        space.plot(*flown.T, color="tab:orange", linewidth=1.4, linestyle="--", label="flown",
                   zorder=6)
    draw_endpoints(space, planned[0], planned[-1])
    space.legend(loc="upper left", fontsize="small")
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
    error.set_xlabel("time [s]")
    error.set_ylabel("distance to closest path point [m]")
    error.set_ylim(bottom=0.0)
    error.grid(True, alpha=0.3)
    error.legend(loc="upper right", fontsize="small")
    error.set_title("b) navigation error")
    if title:
        figure.suptitle(title)
    return save_figure(figure, path)
