"""Figures of a real place (issue 20, item 6): `gcs-planner map`, `plan --plot` and the live
view draw its surface as a hillshaded relief with footprints, start and goal, axes in metres
of its local grid, a scale bar and a north arrow; picture maps keep their viridis look.

The figures are inspected as matplotlib artists (not pixels) on the shipped real places,
missions/delft.yaml (lidar) and missions/helsinki.yaml (OpenStreetMap)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import MISSIONS, run_main
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.text import Annotation
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from gcs_planner.mission import load_mission
from gcs_planner.plan.world import World, load_world
from gcs_planner.report.plots import map_figure
from gcs_planner.report.plots.relief import (
    FOOTPRINTS_GID,
    NORTH_ARROW_GID,
    SCALE_BAR_GID,
    scale_length_m,
)
from gcs_planner.web import height_map_image


@pytest.fixture(scope="module")
def helsinki() -> World:
    return load_world(load_mission(MISSIONS / "helsinki.yaml"))


@pytest.fixture(scope="module")
def delft() -> World:
    return load_world(load_mission(MISSIONS / "delft.yaml"))


def _figure_of(world: World, three_d: bool = False) -> Figure:
    mission = world.mission
    return map_figure(world.height_map, mission.start_m, mission.goal_m, mission.name, three_d,
                      place=world.place)


def _scale_bars(ax: Axes) -> list[AnchoredSizeBar]:
    return [a for a in ax.artists
            if isinstance(a, AnchoredSizeBar) and a.get_gid() == SCALE_BAR_GID]


def _north_arrows(ax: Axes) -> list[Annotation]:
    return [t for t in ax.texts if isinstance(t, Annotation) and t.get_gid() == NORTH_ARROW_GID]


def _footprints(ax: Axes) -> list[LineCollection]:
    return [c for c in ax.collections
            if isinstance(c, LineCollection) and c.get_gid() == FOOTPRINTS_GID]


@pytest.mark.e2e  # the whole command with its 3D view: the slow tier
@pytest.mark.parametrize("name, extra", [("delft", ["--no-3d"]), ("helsinki", [])])
def test_map_of_a_real_place_writes_a_png(tmp_path, name, extra):
    out = tmp_path / f"{name}.png"
    result = run_main("map", "--mission", str(MISSIONS / f"{name}.yaml"), "--out", str(out),
                      *extra)
    assert result.returncode == 0, result.stderr
    image = cv2.imread(str(out), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[0] > 500 and image.shape[1] > 800
    assert image.std() > 10  # something is drawn, not a blank page


def test_helsinki_is_drawn_with_its_footprints_a_scale_bar_and_a_north_arrow(helsinki):
    figure = _figure_of(helsinki, three_d=True)
    top = figure.axes[0]
    place = helsinki.place
    assert place is not None and place.survey.footprints
    (outlines,) = _footprints(top)
    # One line per ring at least: every footprint has its outline (holes add more).
    assert len(outlines.get_segments()) >= len(place.survey.footprints)
    (bar,) = _scale_bars(top)
    assert bar.txt_label.get_text() == "200 m"  # a fifth of the 1013 m width, rounded down
    (arrow,) = _north_arrows(top)
    assert arrow.get_text() == "N" and arrow.arrow_patch is not None
    assert "local grid, origin 60.16416° N, 24.93519° E" in top.get_xlabel()
    assert "y north" in top.get_ylabel()
    (colorbar,) = [ax for ax in figure.axes if "height above the start's ground" in ax.get_ylabel()]
    assert "10.0 m AMSL" in colorbar.get_ylabel()  # the start's ground, helsinki's home.alt_m
    # Start and goal are marked where the mission puts them, in grid metres.
    marked = np.vstack([c.get_offsets() for c in top.collections if c.get_label() in
                        {"start (z 10 m)", "goal (z 10 m)"}])
    np.testing.assert_allclose(marked, [helsinki.mission.start_m[:2], helsinki.mission.goal_m[:2]])


def test_a_lidar_place_has_a_scale_bar_and_north_arrow_but_no_footprints(delft):
    top = _figure_of(delft).axes[0]
    assert not _footprints(top)
    assert len(_scale_bars(top)) == 1 and len(_north_arrows(top)) == 1
    image = top.get_images()[0].get_array()
    assert image.ndim == 3 and image.shape[2] == 3  # the relief, RGB, not heights to colour


def test_a_picture_map_keeps_its_viridis_heights_without_scale_bar():
    world = load_world(load_mission(MISSIONS / "env1.yaml"))
    top = _figure_of(world).axes[0]
    assert world.place is None
    (image,) = top.get_images()
    assert image.get_array().ndim == 2 and image.get_cmap().name == "viridis"
    assert not _scale_bars(top) and not _north_arrows(top) and not _footprints(top)
    assert top.get_xlabel() == "x east [m]"


def test_plan_plot_of_a_real_place_draws_the_same_top_view(helsinki):
    from gcs_planner.plan.pipeline import plan_path
    from gcs_planner.report.plots.plan import plan_figure

    mission = helsinki.mission.with_overrides(
        planner={"max_iterations": 1500, "time_budget_s": 0.5},
        ga={"population": 16, "generations": 15, "local_search_iterations": 40})
    world = World(mission, helsinki.height_map, helsinki.free, helsinki.place)
    result = plan_path(world, np.asarray(mission.start), np.asarray(mission.goal), seed=0)
    top = plan_figure(world, result).axes[0]
    assert len(_footprints(top)) == 1
    assert len(_scale_bars(top)) == 1 and len(_north_arrows(top)) == 1
    assert "local grid, origin" in top.get_xlabel()


def _decoded(png: bytes) -> np.ndarray:
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR),
                        cv2.COLOR_BGR2RGB)


def test_the_live_view_of_a_real_place_is_its_relief_in_colour(helsinki):
    hm = helsinki.height_map
    real = height_map_image(hm, helsinki.place)
    assert real.extent_m == (-0.5, hm.x_max + 0.5, -0.5, hm.y_max + 0.5)
    rgb = _decoded(real.png)
    assert rgb.shape == (hm.rows, hm.cols, 3)
    # Not grey: the channels differ; not viridis: the picture map's image of the same heights.
    assert np.abs(rgb[..., 0].astype(int) - rgb[..., 2]).mean() > 20
    picture = _decoded(height_map_image(hm).png)
    assert np.abs(rgb.astype(int) - picture).mean() > 30
    # The flat ground is the relief's lowest colour, a green; the tallest tower is near white.
    row, col = np.unravel_index(int(np.argmax(hm.heights)), hm.heights.shape)
    ground = rgb[hm.heights == hm.heights.min()]
    assert (ground[:, 1] > ground[:, 0]).all() and (ground[:, 1] > ground[:, 2]).all()
    assert rgb[row, col].min() > 200


def test_scale_bars_are_round_lengths_of_at_most_a_fifth():
    assert [scale_length_m(span) for span in (195.0, 1013.0, 99.0, 10.0, 5000.0)] == \
        [20.0, 200.0, 10.0, 2.0, 1000.0]
