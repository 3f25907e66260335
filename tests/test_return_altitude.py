"""The autopilot's own return (issue 19 item 2): the return altitude that makes a straight
return home from every point of the path clear all matter (plan/return_altitude.py), the
parameters chosen for it (tuning.return_settings), the stub's RTL climbing to it as the real
autopilots do, and a GCS-loss RTL from over env2's ridge on virtual time that keeps the
clearance, with the parameters restored after the flight."""

from __future__ import annotations

import asyncio
import dataclasses
from typing import Any

import numpy as np
import pytest
from helpers.plan_maps import blocks, wall_with_gap, world_of
from helpers.virtual_flight import world_and_plan

import sitl_stub
from gcs_planner.core.heightmap import HeightMap
from gcs_planner.errors import FlightError, LinkError
from gcs_planner.flight import FlyOptions, fly
from gcs_planner.flight.channel import LocalChannel
from gcs_planner.flight.tuning import return_settings
from gcs_planner.link.clock import run_virtual
from gcs_planner.plan.return_altitude import line_max_heights, return_altitude
from sitl_stub import SitlSettings
from sitl_stub.flavors import RTL, ArduPilot, Px4

RIDGE_M = 30.0


def ridge_world(ceiling_m: float = 60.0) -> Any:
    """A 30 m ridge 3 cells thick across the map at x = 40..42 m; open ground elsewhere."""
    h = np.zeros((41, 80), np.float32)
    h[:, 40:43] = RIDGE_M
    return world_of(h, (5, 20, 3), (75, 20, 3), ceiling_m=ceiling_m)


def test_a_ridge_behind_a_low_point_forces_the_climb_over_it() -> None:
    world = ridge_world()
    # Up over the ridge (35 m) and down to 5 m beyond it: from beyond, home is behind it.
    path = np.array([[5, 20, 3], [30, 20, 35], [50, 20, 35], [75, 20, 5]], float)
    r = return_altitude(world.free, path, path[0, :2])
    assert r.fits and r.needed_m == pytest.approx(RIDGE_M + 2.0)  # matter + the clearance
    assert r.matter_m == pytest.approx(RIDGE_M) and 36.0 <= r.matter_xy[0] <= 46.0
    assert r.point[0] > 42.0 and r.point[2] <= r.needed_m  # a point beyond it, below it
    # Each point at or above the return altitude, then straight home at it: clear, exactly.
    k = np.linspace(0, 1, 400)[:, None]
    dense = np.concatenate([a + (b - a) * k for a, b in zip(path[:-1], path[1:], strict=True)])
    for p in dense[::7]:
        z = max(p[2], r.needed_m + 1e-3)
        line = np.array([[p[0], p[1], z], [path[0, 0], path[0, 1], z]])
        assert world.free.path_free(line), p


def test_points_high_enough_return_at_their_own_altitude_and_need_nothing() -> None:
    world = ridge_world()
    path = np.array([[5, 20, 3], [30, 20, 35], [50, 20, 35], [75, 20, 34]], float)
    r = return_altitude(world.free, path, path[0, :2])
    assert r.needed_m == 0.0 and r.fits


def test_a_ceiling_too_low_for_the_return_is_refused_with_the_point_and_the_matter() -> None:
    world = ridge_world(ceiling_m=34.0)  # flyable up to 32 m: the ridge needs above 32
    # (the ridge spans the map: no path over it fits either; judge one under it anyway)
    path = np.array([[5, 20, 3], [75, 20, 5]], float)
    r = return_altitude(world.free, path, path[0, :2])
    assert not r.fits
    text = r.refusal(34.0)
    assert "would cross the 30 m matter" in text and "ceiling of 34 m" in text, text
    assert "leaves no room" in text and f"{100 * r.fraction:.0f} % of the path" in text


def test_the_line_walk_sees_every_cell_even_thin_walls_and_corners() -> None:
    h = np.zeros((30, 30), np.float32)
    h[10, 10] = 50.0  # one tall cell on the diagonal
    bare = HeightMap(h, 1.0, 40.0).inflate(0.0)
    heights, cells = line_max_heights(bare, np.array([[0.0, 29.0]]), np.array([29.0, 0.0]))
    # y north: row 10 is y = 19; the diagonal (0, 29) -> (29, 0) passes (10, 19)
    assert heights[0] == 50.0 and tuple(cells[0]) == (19, 10)
    # Against dense sampling on random buildings: never lower than what a sample sees.
    world = world_of(blocks(3), (2, 2, 3), (130, 80, 3))
    rng = np.random.default_rng(0)
    starts = rng.uniform([0, 0], [139, 89], size=(200, 2))
    home = np.array([3.0, 4.0])
    walked, _ = line_max_heights(world.free, starts, home)
    t = np.linspace(0, 1, 2000)[:, None]
    for s, w in zip(starts, walked, strict=True):
        sampled = world.free.height_at(s + (home - s) * t).max()
        assert w >= sampled - 1e-6


def test_a_gap_in_a_wall_does_not_help_a_straight_return() -> None:
    world = world_of(wall_with_gap(9), (5, 20, 3), (60, 20, 3))
    path = np.array([[5, 20, 3], [34, 20, 3], [60, 5, 3]], float)  # through the gap, then south
    r = return_altitude(world.free, path, path[0, :2])
    assert not r.fits  # the straight line home from (60, 5) crosses the 100 m wall


def test_env2_needs_a_return_over_its_ridge() -> None:
    world, plan = world_and_plan("env2", "offboard")
    r = return_altitude(world.free, plan.waypoints, plan.waypoints[0, :2])
    assert r.fits and 50.0 < r.matter_m <= 60.0 and r.needed_m == pytest.approx(r.matter_m + 2)
    assert 300.0 < r.matter_xy[0] < 370.0  # the ridge
    lowered = HeightMap(world.height_map.heights, 1.0, 50.0)
    refused = return_altitude(lowered.inflate(2.0), plan.waypoints, plan.waypoints[0, :2])
    assert not refused.fits and "ridge" not in refused.refusal(50.0)  # it names a height
    assert "ceiling of 50 m" in refused.refusal(50.0)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_return_settings_raise_keep_or_lower_the_return_altitude(flavor: str) -> None:
    name, scale = ("RTL_RETURN_ALT", 1.0) if flavor == "px4" else ("RTL_ALT", 100.0)
    shape = ({"RTL_CONE_ANG": 45.0, "RTL_TYPE": 0.0, "RTL_DESCEND_ALT": 30.0} if flavor == "px4"
             else {"RTL_CONE_SLOPE": 3.0, "RTL_CLIMB_MIN": 0.0})
    raised = return_settings(flavor, 46.43, 118.0, 50.0, {name: 15.0 * scale, **shape})
    assert raised.values[name] == pytest.approx(46.5 * scale) and raised.altitude_m == 46.5
    assert raised.values.get("RTL_CONE_ANG", raised.values.get("RTL_CONE_SLOPE")) == 0.0
    kept = return_settings(flavor, 46.43, 118.0, 50.0, {name: 60.0 * scale, **shape})
    assert name not in kept.values and kept.altitude_m == 60.0 and "kept" in kept.reasons[name]
    lowered = return_settings(flavor, 46.43, 55.0, 50.0, {name: 60.0 * scale, **shape})
    assert lowered.values[name] == pytest.approx(55.0 * scale)
    if flavor == "px4":  # the descent altitude never above the return
        assert return_settings(flavor, 20.0, 118.0, 30.0, {name: 10.0, **shape}
                               ).values["RTL_DESCEND_ALT"] == pytest.approx(20.1)
    else:  # a minimum climb that would take the path's top above the ceiling: off
        climbing = return_settings(flavor, 20.0, 55.0, 50.0,
                                   {name: 3000.0, **shape, "RTL_CLIMB_MIN": 1000.0})
        assert climbing.values["RTL_CLIMB_MIN"] == 0.0


def test_the_stub_climbs_to_the_return_altitude_as_the_autopilots_compute_it() -> None:
    class Params(dict):  # a ParamStore's reads
        pass

    px4 = Params(RTL_RETURN_ALT=60.0, RTL_CONE_ANG=45.0, RTL_MIN_DIST=10.0, NAV_ACC_RAD=2.0)
    assert Px4().return_altitude_m(px4, 300.0, 20.0) == 60.0  # far: climbs to it
    assert Px4().return_altitude_m(px4, 300.0, 70.0) == 70.0  # higher: keeps its own
    assert Px4().return_altitude_m(px4, 8.0, 2.0) == pytest.approx(8.0)  # the cone near home
    assert Px4().return_altitude_m(Params(px4, RTL_CONE_ANG=0.0), 8.0, 2.0) == 60.0
    ap = Params(RTL_ALT=1500.0, RTL_CLIMB_MIN=0.0, RTL_CONE_SLOPE=3.0, FENCE_ENABLE=0.0,
                FENCE_TYPE=5.0, FENCE_ALT_MAX=100.0, FENCE_MARGIN=2.0)
    assert ArduPilot().return_altitude_m(ap, 300.0, 5.0) == 15.0
    assert ArduPilot().return_altitude_m(ap, 2.0, 1.0) == pytest.approx(6.0)  # the cone: 3 x 2
    assert ArduPilot().return_altitude_m(Params(ap, RTL_CONE_SLOPE=0.0), 2.0, 1.0) == 15.0
    assert ArduPilot().return_altitude_m(Params(ap, RTL_CLIMB_MIN=500.0), 300.0, 14.0) == 19.0
    fenced = Params(ap, RTL_ALT=20000.0, FENCE_ENABLE=1.0)
    assert ArduPilot().return_altitude_m(fenced, 300.0, 5.0) == 98.0  # under the fence


# --- on virtual time: the link cut over env2's ridge, the autopilot's GCS-loss RTL --------

CUT_S = 110.0
"""Longer than the return and the landing, not as long as the agent waits (120 s)."""


def fly_cut(world: Any, plan: Any, monkeypatch: pytest.MonkeyPatch,
            flavor: str, cut_at_s: float) -> tuple[list[str], Any, np.ndarray]:
    """Fly with the link cut at `cut_at_s` for CUT_S and the GCS-loss failsafe set to RTL: the
    lines said, the stub (its parameters after the flight) and the vehicle's own track (t, x,
    y, z, returning) sampled in the stub every 0.2 s (the agent sees none of the return: the
    link is down)."""
    made: list[Any] = []

    class Kept(sitl_stub.Sitl):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(sitl_stub, "Sitl", Kept)
    world = dataclasses.replace(world, mission=world.mission.with_overrides(
        link={"flavor": flavor}))
    lines: list[str] = []
    track: list[tuple[float, ...]] = []
    options = FlyOptions(plan=plan, in_process=True, sitl=SitlSettings(
        gcs_loss="rtl", link_outages=((cut_at_s, CUT_S, False),)))

    async def main() -> None:
        async def sample() -> None:
            while True:
                if made:
                    core = made[0].autopilot.core
                    track.append((core.t, *core.here(), core.behaviour == RTL))
                await asyncio.sleep(0.2)

        sampler = asyncio.create_task(sample())
        try:
            await fly(world, options, lines.append, channel=LocalChannel())
        finally:
            sampler.cancel()

    with pytest.raises(LinkError, match="RTL"):
        run_virtual(main)
    return lines, made[0], np.array(track)


@pytest.mark.parametrize("flavor, cut_at_s", [("ardupilot", 64.0), ("px4", 66.0)])
def test_a_gcs_loss_rtl_from_beyond_env2s_ridge_climbs_over_it_and_keeps_the_clearance(
        monkeypatch: pytest.MonkeyPatch, flavor: str, cut_at_s: float) -> None:
    """The cut (stub seconds) is timed so that the failsafe (ArduPilot FS_GCS_TIMEOUT 5 s, PX4
    COM_DL_LOSS_T 10 s later) begins the return just east of the ridge, below its top."""
    world, plan = world_and_plan("env2", "offboard")
    lines, sitl, rows = fly_cut(world, plan, monkeypatch, flavor, cut_at_s)
    said = next(line for line in lines if line.startswith("return altitude"))
    # ArduPilot ships 15 m: raised. PX4 ships 60 m, above the 55.4 m needed: kept (its cone off).
    name, cone = ("RTL_ALT", "RTL_CONE_SLOPE") if flavor == "ardupilot" else \
        ("RTL_RETURN_ALT", "RTL_CONE_ANG")
    assert "clears matter" in said and f"{cone} " in said, said
    assert (f"{name} 1500 -> 5" if flavor == "ardupilot" else f"{name} 60 (kept") in said, said
    track, returning = rows[:, 1:4], rows[:, 4] > 0
    home = track[0]
    first = track[np.argmax(returning)]  # where the autopilot's own return began
    assert returning.any() and first[0] > 370.0 and first[2] < 50.0, first  # beyond, below
    assert np.linalg.norm(track[-1, :2] - home[:2]) < 2.0 and track[-1, 2] < 1.0  # back home
    away = np.linalg.norm(track[:, :2] - home[:2], axis=1) > 3.0  # not the take-off column
    clearance = world.height_map.distance(track[away], max_distance_m=20.0).min()
    assert clearance >= 0.95 * world.free.clearance_m, clearance
    assert not any("collision" in line.lower() for line in lines), lines[-5:]
    # Restored after the flight: the stub's own values again.
    shipped = {"RTL_ALT": 1500.0, "RTL_CONE_SLOPE": 3.0} if flavor == "ardupilot" else \
        {"RTL_RETURN_ALT": 60.0, "RTL_CONE_ANG": 45.0}
    for param, value in shipped.items():
        assert sitl.autopilot.core.params[param] == pytest.approx(value), param
    restored = next(line for line in lines if line.startswith("autopilot parameters restored"))
    assert cone in restored and (name in restored) == (flavor == "ardupilot"), restored
    print(said)


def test_a_ceiling_that_leaves_no_room_for_the_return_refuses_the_take_off() -> None:
    world, plan = world_and_plan("env2", "offboard")
    # The plan stays under 50 m; the ridge needs a return above 55 m: a 56 m ceiling forbids it.
    low = world.mission.with_overrides(map={"ceiling_m": 56.0})
    height_map = HeightMap(world.height_map.heights, 1.0, 56.0)
    world = dataclasses.replace(world, mission=low, height_map=height_map,
                                free=height_map.inflate(2.0))
    lines: list[str] = []
    options = FlyOptions(plan=plan, in_process=True)
    with pytest.raises(FlightError, match="leaves no room") as caught:
        run_virtual(lambda: fly(world, options, lines.append, channel=LocalChannel()))
    text = str(caught.value)
    assert "refusing to take off" in text and "ceiling of 56 m" in text, text
    assert not any("armed" in line.lower() and "disarmed" not in line.lower() for line in lines)
