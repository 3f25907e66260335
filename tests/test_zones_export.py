"""Keep-out zones leaving the planner (issue 21): as exclusion fence items (both flavors, read
back from a fake autopilot), in a QGroundControl .plan's geoFence, and drawn by the map, plan
and flight figures (the flight's with the zones it ended with and its hand-overs). One small
picture map placed on Earth by its home; the coordinates are checked against the map's own
placing (geo.map_to_global), not against the exporter's."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import MISSIONS, run_main, write_png
from helpers.link_peer import connected, in_virtual_time
from matplotlib.figure import Figure
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.geo import map_to_global
from gcs_planner.link import ARDUPILOT, FENCE, PX4, download_mission, missions_equal
from gcs_planner.link import upload_mission as upload
from gcs_planner.mission import load_mission
from gcs_planner.plan.export import write_mission_files
from gcs_planner.plan.mission_items import mission_fence, zone_fence_items, zones_left_out_note
from gcs_planner.plan.pipeline import PlanResult, plan_path
from gcs_planner.plan.world import World, ground_z, load_world
from gcs_planner.plan.zones import CIRCLE_SIDES
from gcs_planner.report.metrics import FlightSamples, PlanSegment, segmented_flight_metrics
from gcs_planner.report.plots import draw_zones, map_figure
from gcs_planner.report.plots.flight import HANDOVER_GID, flight_figure, plot_flight
from gcs_planner.report.plots.plan import plan_figure

HOME = {"lat_deg": 47.3977, "lon_deg": 8.5456, "alt_m": 488.0}
SITE_B = np.array([[20.0, 60.0], [35.0, 60.0], [35.0, 72.0], [20.0, 72.0]])
"""The WGS84 zone's corners in map metres (the mission gives them in degrees)."""
VERTEX_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
VERTEX_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
CIRCLE_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
DEG_PER_CM = 1e-7  # a fence item holds degrees as 1e7 integers: about a centimetre


def _lat_lon(xy: np.ndarray) -> np.ndarray:
    """Map metres (N, 2) on Earth (N, 2) through the picture map's placing by its home."""
    from gcs_planner.mission.model import HomeSettings

    flat = np.column_stack([xy, np.zeros(len(xy))])
    lat, lon, _ = map_to_global(flat, HomeSettings(**HOME))
    return np.column_stack([lat, lon])


def _mission_text() -> str:
    site_b = ", ".join(f"[{lat:.9f}, {lon:.9f}]" for lat, lon in _lat_lon(SITE_B))
    return f"""name: zoned
map: {{image: map.png, resolution_m: 1.0, ceiling_m: 40}}
vehicle: {{clearance_m: 2.0}}
start: [10, 40, 10]
goal: [110, 40, 10]
home: {{lat_deg: {HOME['lat_deg']}, lon_deg: {HOME['lon_deg']}, alt_m: {HOME['alt_m']}}}
planner: {{max_iterations: 1500, time_budget_s: 0.3}}
ga: {{population: 16, generations: 15, local_search_iterations: 60}}
zones:
  - {{id: crane-3, polygon: [[50, 25], [70, 25], [70, 55], [50, 55]]}}
  - {{id: works, circle: {{center: [90, 15], radius_m: 6}}}}
  - {{id: site-b, polygon_wgs84: [{site_b}]}}
  - {{id: bridge, polygon: [[80, 60], [100, 60], [100, 75], [80, 75]], floor_m: 15}}
  - {{id: low, circle: {{center: [30, 12], radius_m: 5}}, ceiling_m: 20}}
"""


@pytest.fixture(scope="module")
def mission_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("zoned")
    write_png(folder / "map.png", np.full((80, 120), 255, np.uint8))  # open ground
    path = folder / "mission.yaml"
    path.write_text(_mission_text())
    return path


@pytest.fixture(scope="module")
def world(mission_file: Path) -> World:
    return load_world(load_mission(mission_file))


@pytest.fixture(scope="module")
def plan(world: World) -> PlanResult:
    mission = world.mission
    return plan_path(world, np.asarray(mission.start), np.asarray(mission.goal))


def _zones(world: World) -> dict:
    return {zone.id: zone for zone in world.zones}


# --- fence items ------------------------------------------------------------------------------


def test_zones_that_reach_the_sky_are_exclusion_fences_at_their_place_on_earth(world) -> None:
    zones = _zones(world)
    items = zone_fence_items(world.zones, first_seq=4)
    commands = [item.command for item in items]
    assert commands == [VERTEX_EXCLUSION] * 4 + [CIRCLE_EXCLUSION] + [VERTEX_EXCLUSION] * 4
    assert [item.seq for item in items] == list(range(4, 13))
    assert all(item.mission_type == FENCE for item in items)
    crane, works, site_b = items[:4], items[4], items[5:]
    # param1 of a vertex: its polygon's vertex count; of a circle: its radius.
    assert [v.param1 for v in crane + site_b] == [4.0] * 8 and works.param1 == 6.0
    got = np.array([[v.lat_deg, v.lon_deg] for v in crane])
    np.testing.assert_allclose(got, _lat_lon(zones["crane-3"].polygon), atol=DEG_PER_CM)
    np.testing.assert_allclose(got, _lat_lon(np.array([[50, 25], [70, 25], [70, 55],
                                                       [50, 55]], float)), atol=DEG_PER_CM)
    np.testing.assert_allclose([works.lat_deg, works.lon_deg],
                               _lat_lon(np.array([[90.0, 15.0]]))[0], atol=DEG_PER_CM)
    # Given in degrees: uploaded where the mission put it (placed and back: a centimetre).
    np.testing.assert_allclose([[v.lat_deg, v.lon_deg] for v in site_b], _lat_lon(SITE_B),
                               atol=2 * DEG_PER_CM)
    lat = np.array([v.lat_deg for v in items])
    lon = np.array([v.lon_deg for v in items])
    assert (np.abs(lat - HOME["lat_deg"]) < 0.002).all()  # the 120 x 80 m map, not elsewhere
    assert (np.abs(lon - HOME["lon_deg"]) < 0.002).all()


def test_zones_with_a_floor_or_a_ceiling_are_left_out_of_the_fence_and_said(world) -> None:
    zones = _zones(world)
    assert zones["bridge"].floor_m == 15.0 and zones["low"].ceiling_m == 20.0  # map: 40 m
    assert not zones["bridge"].reaches_the_sky and not zones["low"].reaches_the_sky
    assert len(zone_fence_items([zones["bridge"], zones["low"]])) == 0
    note = zones_left_out_note(world.zones)
    assert note is not None and "zone bridge (" in note and "zone low (" in note
    assert "crane-3" not in note and "works" not in note and "site-b" not in note
    assert zones_left_out_note([zones["crane-3"], zones["works"]]) is None


@pytest.mark.parametrize("flavor", [PX4, ARDUPILOT])
def test_the_fence_with_zones_uploads_and_reads_back(world, flavor: str) -> None:
    hm = world.height_map
    fence = mission_fence(world.mission, hm.x_max, hm.y_max, world.zones)
    assert [i.command for i in fence[:4]] == [VERTEX_INCLUSION] * 4
    assert fence[4:] == zone_fence_items(world.zones, first_seq=4)
    assert [i.seq for i in fence] == list(range(len(fence)))

    async def scenario() -> None:
        conn, vehicle = await connected(flavor)
        async with conn, vehicle:
            await upload(conn, fence, mission_type=FENCE)
            back = await download_mission(conn, mission_type=FENCE)
            assert len(back) == 13 and missions_equal(fence, back, conn.flavor)

    in_virtual_time(scenario())


# --- QGroundControl .plan ---------------------------------------------------------------------


@pytest.mark.parametrize("flavor", [PX4, ARDUPILOT])
def test_the_qgc_plan_holds_the_zones_in_its_geofence(tmp_path, world, plan, flavor) -> None:
    write_mission_files(world, plan, flavor, qgc=tmp_path / "zoned.plan")
    fence = json.loads((tmp_path / "zoned.plan").read_text())["geoFence"]
    zones = _zones(world)
    assert fence["version"] == 2 and set(fence) == {"version", "circles", "polygons"}
    for shape in fence["polygons"] + fence["circles"]:
        assert shape["version"] == 1 and set(shape) == {"version", "inclusion",
                                                         "polygon" if "polygon" in shape
                                                         else "circle"}
    bounds, crane, site_b = fence["polygons"]
    assert bounds["inclusion"] is True and len(bounds["polygon"]) == 4
    assert crane["inclusion"] is False and site_b["inclusion"] is False
    np.testing.assert_allclose(crane["polygon"], _lat_lon(zones["crane-3"].polygon),
                               atol=DEG_PER_CM)
    np.testing.assert_allclose(site_b["polygon"], _lat_lon(SITE_B), atol=2 * DEG_PER_CM)
    (works,) = fence["circles"]
    assert works["inclusion"] is False and set(works["circle"]) == {"center", "radius"}
    assert works["circle"]["radius"] == 6.0
    np.testing.assert_allclose(works["circle"]["center"], _lat_lon(np.array([[90.0, 15.0]]))[0],
                               atol=DEG_PER_CM)


def test_plan_command_writes_the_fence_the_zones_and_a_figure_of_them(tmp_path,
                                                                       mission_file) -> None:
    out, figure, qgc = tmp_path / "p.json", tmp_path / "p.png", tmp_path / "p.plan"
    result = run_main("plan", "--mission", str(mission_file), "--out", str(out), "--plot",
                      str(figure), "--qgc", str(qgc), "--flavor", "ardupilot")
    assert result.returncode == 0, result.stderr
    fence = json.loads(qgc.read_text())["geoFence"]
    assert [p["inclusion"] for p in fence["polygons"]] == [True, False, False]
    assert [c["inclusion"] for c in fence["circles"]] == [False]
    data = json.loads(out.read_text())
    assert [z["id"] for z in data["zones"]] == ["crane-3", "works", "site-b", "bridge", "low"]
    assert len(data["zones"][1]["polygon"]) == CIRCLE_SIDES
    image = cv2.imread(str(figure))
    assert image is not None and image.shape[:2] == (900, 1600)
    # The zones' crimson outlines and labels are on the top view.
    crimson = np.abs(image.astype(int) - np.array((60, 20, 220))).max(axis=2) <= 30
    assert crimson.sum() > 500, crimson.sum()


# --- figures ------------------------------------------------------------------------------------


def _zone_patches(ax) -> dict[str, object]:
    return {p.get_gid(): p for p in ax.patches if (p.get_gid() or "").startswith("zone ")}


def test_the_map_figure_draws_every_zone_outlined_labelled_and_a_floor_dashed(world) -> None:
    mission = world.mission
    figure = map_figure(world.bare_height_map, mission.start_m, mission.goal_m, "zoned",
                        zones=world.zones, ground=ground_z(world))
    top = figure.axes[0]
    (space,) = [ax for ax in figure.axes if hasattr(ax, "zaxis")]
    patches = _zone_patches(top)
    assert sorted(patches) == sorted(f"zone {z.id}" for z in world.zones)
    assert patches["zone bridge"].get_linestyle() == "--"
    assert patches["zone crane-3"].get_linestyle() == "-"
    assert patches["zone crane-3"].get_hatch()
    np.testing.assert_allclose(patches["zone works"].get_xy()[:-1],
                               _zones(world)["works"].polygon)
    labels = {t.get_text() for t in top.texts}
    assert {z.id for z in world.zones} <= labels
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    assert "keep-out zone" in legend and "keep-out zone with a floor (flown under)" in legend
    prisms = [c for c in space.collections if (c.get_gid() or "").startswith("zone ")]
    assert len(prisms) == len(world.zones)
    assert {z.id for z in world.zones} <= {t.get_text() for t in space.texts}


def test_draw_zones_on_a_3d_axes_needs_the_map_and_nothing_draws_nothing(world) -> None:
    figure = Figure()
    space = figure.add_subplot(projection="3d")
    with pytest.raises(ValueError, match="height map"):
        draw_zones(space, world.zones)
    assert draw_zones(figure.add_subplot(), ()) == []


def test_the_plan_figure_draws_the_zones_over_the_map_before_them(tmp_path, world,
                                                                  plan) -> None:
    figure = plan_figure(world, plan, title="zoned")
    top = figure.axes[0]
    assert len(_zone_patches(top)) == len(world.zones)
    # The map drawn is the bare one: the zones are not matter up to the ceiling in it.
    image = top.get_images()[0].get_array()
    assert float(np.max(image)) == pytest.approx(float(world.bare_height_map.heights.max()))
    path = tmp_path / "plan.svg"
    figure.savefig(path)
    assert path.stat().st_size > 10_000 and "crane-3" in path.read_text()


def _replanned_flight(world: World):
    """Along y = 40 m to the crane zone, then around it to the north: two plans, a hand-over
    at sample 200 (t 20 s) 96 ms after the zone arrived."""
    first = np.array([[10.0, 40.0, 10.0], [110.0, 40.0, 10.0]])
    second = np.array([[30.0, 40.0, 10.0], [45.0, 62.0, 10.0], [75.0, 62.0, 10.0],
                       [110.0, 40.0, 10.0]])
    t = np.linspace(0.0, 60.0, 601)
    flown = np.vstack([np.column_stack([np.linspace(10, 30, 200), np.full(200, 40.0),
                                        np.full(200, 10.0)]),
                       _along(second, 401)])
    segments = [PlanSegment(0, first, first[-1], 30.0),
                PlanSegment(200, second, second[-1], 40.0, reason="zone crane-3", at_s=20.0,
                            latency_s=0.0955, extra_m=8.0)]
    report, cross = segmented_flight_metrics(t, flown, segments, goal_tolerance_m=1.0)
    samples = FlightSamples(t_s=t, position=flown, velocity=np.zeros_like(flown),
                            yaw_rad=np.zeros(len(t)), mode=["OFFBOARD"] * len(t),
                            cross_track_m=cross)
    return samples, second, report, segments


def _along(path: np.ndarray, count: int) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    at = np.linspace(0.0, s[-1], count)
    return np.column_stack([np.interp(at, s, path[:, k]) for k in range(3)])


def test_the_flight_figure_marks_the_hand_over_and_draws_the_zones(tmp_path, world) -> None:
    samples, planned, report, segments = _replanned_flight(world)
    options = {"height_map": world.bare_height_map, "zones": world.zones,
               "segments": segments, "ground": ground_z(world), "title": "zoned"}
    figure = flight_figure(samples, planned, report, **options)
    space, error = figure.axes
    assert len([c for c in space.collections
                if (c.get_gid() or "").startswith("zone ")]) == len(world.zones)
    (marker,) = [c for c in space.collections if c.get_gid() == HANDOVER_GID]
    np.testing.assert_allclose(marker._offsets3d[0], [samples.position[200, 0]])  # on the track
    assert "zone crane-3, 96 ms" in {t.get_text() for t in space.texts}
    (line,) = [ln for ln in error.lines if ln.get_gid() == HANDOVER_GID]
    assert line.get_xdata()[0] == pytest.approx(20.0)
    assert "zone crane-3, 96 ms" in {t.get_text() for t in error.texts}
    path = plot_flight(tmp_path / "flight.png", samples, planned, report, **options)
    image = cv2.imread(str(path))
    assert image is not None and image.shape[:2] == (560, 1400)


def test_a_fly_report_draws_the_zones_the_flight_ended_with(tmp_path, monkeypatch) -> None:
    """A zone pushed in flight is not in the mission: the figure gets it from the flight."""
    from helpers.virtual_flight import fly_virtual, until_status, world_and_plan

    from gcs_planner.mission.zones import ZoneSettings
    from gcs_planner.mqtt import Zone
    from gcs_planner.report.plots import flight as flight_plots

    env3, plan = world_and_plan("env3", "offboard")
    x, y, _ = plan.waypoints[int(0.6 * (len(plan.waypoints) - 1))]
    drawn: list[dict] = []

    def plot(*args, **options):
        drawn.append(options)
        return plot_flight(*args, **options)

    monkeypatch.setattr(flight_plots, "plot_flight", plot)

    async def drop_zone(channel) -> None:
        await until_status(channel, "fly", 0.3)
        await channel.commands.put(Zone(ZoneSettings(id="crane-3", circle={
            "center": [x, y], "radius_m": 15.0})))

    outcome, _, channel = fly_virtual(env3, plan, during=drop_zone, report_dir=tmp_path)
    assert channel.acks[-1]["accepted"], channel.acks
    (options,) = drawn
    assert [z.id for z in options["zones"]] == ["crane-3"] and env3.zones == ()
    assert [s.reason for s in options["segments"]] == ["start", "zone crane-3"]
    assert options["height_map"] is env3.bare_height_map  # the map before the zone
    assert (tmp_path / "flight.png").stat().st_size > 20_000
    assert outcome.report.segments[1]["reason"] == "zone crane-3"


def test_the_shipped_mission_with_zones_goes_around_them() -> None:
    from gcs_planner.plan.world import zone_distance

    world = load_world(load_mission(MISSIONS / "env3_zones.yaml"))
    assert [(z.id, z.reaches_the_sky) for z in world.zones] == [("crane-3", True),
                                                                ("works", True)]
    bare = load_world(load_mission(MISSIONS / "env3.yaml"))
    # Each zone lies across env3's own path, yet leaves the start and the goal free.
    from helpers.virtual_flight import plan_of

    crossing = plan_of("env3").waypoints
    for zone in world.zones:
        assert zone_distance(bare, zone, crossing).min() == 0.0, zone.id
