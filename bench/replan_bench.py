#!/usr/bin/env python3
"""Zones dropped across the path in flight, replanned from motion (issue 21, deliverables 4 and
6): seeded scenarios flown on virtual time in process (the flight sequencer and the pymavlink
backend against the stub's autopilot, tests/helpers/virtual_flight.py), each judged from the
flown track, independently of the planner.

Maps: env1-4 (missions/), env-like maps from scripts/make_envs.py's generators on other seeds
("gen"), bench/hard_maps.py's district family ("district", 700 x 450 cells), and a separate
row for a 2 km x 2 km city (bench/geo_city.py's old town, 1 m cells, as a picture map). Each
scenario: a map, a link mode (offboard, mission) and a flavor (px4, ardupilot); at a random
time (20-70 % of the plan's duration after the traverse began) a zone (circle or polygon,
radius 8-25 m, no ceiling or one 3-20 m above the path there) is dropped centred on the
remaining path 30-150 m ahead of the vehicle (its telemetry position).

Judged per scenario:
- goal reached; zone entries: traverse samples after the drop within the clearance of the
  zone's own shape (shapely on the polygon, the exact circle, floor and ceiling above the
  ground), not the planner's free-space check;
- hand-over speed: least speed from 2 s before to 5 s after the new plan's first sample, as a
  fraction of the speed when the zone was dropped; beside it the new plan's own least planned
  speed over its first 5 s (same fraction): a low one is the new path's corner, not the
  hand-over; likewise the new plan's own least distance to the zone beside the flown one;
- latency: report.json's (segments[-1].latency_s: the command's arrival to the first setpoint
  of the new plan) and the bench's own (wall time from putting the command on the channel to
  the channel showing the new plan);
- extra length: the track flown on the new plan / a fresh plan_path to the goal on the world
  with the zone (RRT* budget 5 s) from the same state: the vehicle comes at speed, so the fresh
  plan begins where the new path leaves the old one (the judge's reading of the two) and the
  track up to there is added to it; beside it the ratio against a plan from rest at the new
  segment's first sample (free to turn at once).

Zones that would hold the vehicle or the goal (the agent refuses them) and zones that leave no
path (the agent holds outside every zone: the bench clears the zone 5 s later and the flight
goes on) are counted apart as "no path"; so are zones whose clearance the path meets nearer
than the vehicle can stop (v^2 / 2a plus REACTION_S of flight, a the vehicle's deceleration,
ArduPilot's WPNAV_ACCEL at most): no plan keeps out of those, and their entries are listed
apart. A zone the agent refuses otherwise (mission mode
before in-flight replanning there) counts as "refused", the reason in the table. Every
scenario off a target is listed under the table with the command that flies it alone
(`--only N`: the same scenario, bit for bit on virtual time; only wall-clock latencies vary).

    .venv/bin/python bench/replan_bench.py [--scenarios 56] [--seed 1] [--city 4]
        [--modes offboard,mission] [--flavors px4,ardupilot] [--quick] [--only 3,17]
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import shapely

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "bench"))
sys.path.insert(0, str(REPO / "scripts"))

from geo_city import make_city  # noqa: E402
from hard_maps import hard_map  # noqa: E402
from helpers.virtual_flight import fly_virtual, position, until_status  # noqa: E402
from make_envs import ENVS, mission_yaml  # noqa: E402

from gcs_planner.core.geometry import arc_length, closest_point_on_polyline, point_at  # noqa: E402
from gcs_planner.core.guidance import connected  # noqa: E402
from gcs_planner.errors import GcsPlannerError  # noqa: E402
from gcs_planner.flight import FlightOutcome  # noqa: E402
from gcs_planner.flight.channel import LocalChannel  # noqa: E402
from gcs_planner.mission import load_mission  # noqa: E402
from gcs_planner.mission.zones import CircleSettings, ZoneSettings  # noqa: E402
from gcs_planner.mqtt import Abort, ClearZone, Zone  # noqa: E402
from gcs_planner.plan.pipeline import PlanResult, plan_path  # noqa: E402
from gcs_planner.plan.world import World, load_world, place_zone, with_zones  # noqa: E402  # noqa: E402

MISSIONS = REPO / "missions"
ZONE_ID = "bench-zone"
DROP_FRACTION = (0.2, 0.7)
"""When the zone is dropped: this fraction of the plan's duration after the traverse began."""
AHEAD_M = (30.0, 150.0)
RADIUS_M = (8.0, 25.0)
CEILING_ABOVE_M = (3.0, 20.0)
"""A zone with a ceiling: its top this far above the path's highest point inside it."""
HOLD_BEFORE_CLEAR_S = 5.0
"""Vehicle seconds the bench leaves a zone that closed every way before clearing it."""
FRESH_BUDGET_S = 5.0
"""planner.time_budget_s of the fresh plan the replanned path is compared with."""
HANDOVER_WINDOW_S = (2.0, 5.0)
"""The hand-over speed: least speed from this long before to this long after it."""

TARGET_SUCCESS = 1.0
TARGET_P95_S = 0.150
TARGET_P95_CITY_S = 1.0
TARGET_SPEED_FRACTION = 0.5
"""Of the plans' speed at the hand-over: the speed before, or the new plan's own least over
the window where its way round turns soon after (as tests/test_zones_flight judges it)."""
NO_STOP_M_S = 1.0
"""ArduPilot in mission mode: Copter re-initialises its waypoint controller on every upload
(the real one slowed 8.06 -> 2.54 m/s on env2; the stub so too): judged as "no stop"."""
TARGET_EXTRA = 1.02


# -- maps ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MapCase:
    key: str
    family: str
    """env, gen, district (700 x 450 cells) or city (2 km x 2 km)."""
    mission_file: Path


def write_map(directory: Path, name: str, image: np.ndarray, yaml_text: str) -> Path:
    if not cv2.imwrite(str(directory / f"{name}.png"), image):
        raise OSError(f"could not write {directory / name}.png")
    path = directory / f"{name}.yaml"
    path.write_text(yaml_text)
    return path


def mission_text(data: dict[str, Any]) -> str:
    import yaml

    return yaml.safe_dump(data, sort_keys=False)


def gen_map(directory: Path, seed: int, k: int) -> MapCase:
    """scripts/make_envs.py's k-th generator (downtown, campus, industrial, highrise) on a seed
    of its own; the env's start, goal and home (their plazas are cleared by the generator)."""
    env = ENVS[k % len(ENVS)]
    name = f"gen{k + 1}-{env.name}"
    grey = env.build(np.random.default_rng([seed, 2019, k])).grey()
    text = mission_yaml(dataclasses.replace(env, name=name))
    return MapCase(name, "gen", write_map(directory, name, grey, text))


def district_map(directory: Path, k: int) -> MapCase:
    """bench/hard_maps.py's district family (seeds 3, 9, 15, ...: 700 x 450 cells)."""
    name, image, data, _ = hard_map(3 + 6 * k)
    data["map"]["image"] = f"{name}.png"
    return MapCase(name, "district", write_map(directory, name, image, mission_text(data)))


def city_map(directory: Path, seed: int) -> MapCase:
    """bench/geo_city.py's old town, 2000 x 2000 cells of 1 m, as a picture map (heights above
    the ground; its canal as ground); start and goal over two junctions of main streets, near
    opposite corners."""
    city = make_city(cells=2000, resolution_m=1.0, seed=seed)
    heights = np.nan_to_num(city.surface_m - city.ground_m, nan=0.0)
    max_height = 60.0
    grey = np.round(255.0 * (1.0 - np.clip(heights / max_height, 0.0, 1.0))).astype(np.uint8)
    junctions = np.asarray(city.junctions_m)
    start = junctions[np.argmin(np.linalg.norm(junctions - [150.0, 150.0], axis=1))]
    goal = junctions[np.argmin(np.linalg.norm(junctions - [1850.0, 1850.0], axis=1))]
    name = "city-2km"
    data = {"name": name, "map": {"image": f"{name}.png", "resolution_m": 1.0,
                                  "max_height_m": max_height, "ceiling_m": 120.0},
            "vehicle": {"clearance_m": 2.0},
            "start": [float(start[0]), float(start[1]), 5.0],
            "goal": [float(goal[0]), float(goal[1]), 5.0]}
    return MapCase(name, "city", write_map(directory, name, grey, mission_text(data)))


def small_maps(directory: Path, seed: int) -> list[MapCase]:
    """The 700 x 450 maps, families interleaved (env1, gen1, district1, env2, ...)."""
    maps = []
    for k in range(4):
        maps.append(MapCase(f"env{k + 1}", "env", MISSIONS / f"env{k + 1}.yaml"))
        maps.append(gen_map(directory, seed, k))
        maps.append(district_map(directory, k))
    return maps


class Worlds:
    """Each map's world per mode and flavor, and its plan per mode, made once."""

    def __init__(self) -> None:
        self.base: dict[str, World] = {}
        self.plans: dict[tuple[str, str], PlanResult] = {}

    def world(self, case: MapCase, mode: str, flavor: str) -> World:
        if case.key not in self.base:
            self.base[case.key] = load_world(load_mission(case.mission_file))
        base = self.base[case.key]
        return dataclasses.replace(base, mission=base.mission.with_overrides(
            link={"mode": mode, "flavor": flavor}))

    def plan(self, case: MapCase, mode: str) -> PlanResult:
        if (case.key, mode) not in self.plans:
            world = self.world(case, mode, "px4")
            self.plans[case.key, mode] = plan_path(world, np.asarray(world.mission.start),
                                                   np.asarray(world.mission.goal))
        return self.plans[case.key, mode]


# -- scenarios ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenario:
    index: int
    case: MapCase
    mode: str
    flavor: str
    drop_fraction: float
    ahead_m: float
    radius_m: float
    polygon: tuple[tuple[float, float], ...] | None
    """Corners as (angle rad, fraction of the radius) around the centre; None: a circle."""
    ceiling_above_m: float | None

    @property
    def label(self) -> str:
        shape = "circle" if self.polygon is None else f"{len(self.polygon)}-gon"
        top = "no ceiling" if self.ceiling_above_m is None else \
            f"top +{self.ceiling_above_m:.0f} m"
        return (f"#{self.index} {self.case.key} {self.mode} {self.flavor}: {shape} "
                f"r {self.radius_m:.0f} m, {self.ahead_m:.0f} m ahead at "
                f"{self.drop_fraction:.0%}, {top}")


def draw_scenario(index: int, seed: int, case: MapCase, mode: str, flavor: str) -> Scenario:
    rng = np.random.default_rng([seed, index])
    drop = float(rng.uniform(*DROP_FRACTION))
    ahead = float(rng.uniform(*AHEAD_M))
    radius = float(rng.uniform(*RADIUS_M))
    polygon = None
    if rng.random() < 0.5:
        corners = int(rng.integers(4, 9))
        step = 2.0 * math.pi / corners
        turn = rng.uniform(0.0, step)
        polygon = tuple((float(turn + step * (j + rng.uniform(-0.35, 0.35))),
                         float(rng.uniform(0.6, 1.0))) for j in range(corners))
    ceiling = float(rng.uniform(*CEILING_ABOVE_M)) if rng.random() < 0.5 else None
    return Scenario(index, case, mode, flavor, drop, ahead, radius, polygon, ceiling)


def scenarios_of(maps: list[MapCase], count: int, first: int, seed: int, modes: list[str],
                 flavors: list[str]) -> list[Scenario]:
    """count scenarios from index `first`: maps in turn, modes and flavors in turn (shifted by
    one each round of the maps, so that each map meets each of them)."""
    combos = [(m, f) for m in modes for f in flavors]
    out = []
    for i in range(count):
        case = maps[i % len(maps)]
        mode, flavor = combos[(i + i // len(maps)) % len(combos)]
        out.append(draw_scenario(first + i, seed, case, mode, flavor))
    return out


@dataclass(frozen=True)
class PlacedShape:
    """The zone as the judge sees it: the polygon or the exact circle, its band above the
    ground (z 0 on these picture maps)."""

    polygon: shapely.Polygon | None
    circle: tuple[float, float, float] | None
    floor_m: float
    ceiling_m: float | None

    def distance(self, points: np.ndarray) -> np.ndarray:
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if self.circle is not None:
            cx, cy, r = self.circle
            across = np.maximum(np.hypot(p[:, 0] - cx, p[:, 1] - cy) - r, 0.0)
        else:
            assert self.polygon is not None
            across = shapely.distance(self.polygon, shapely.points(p[:, :2]))
        top = np.inf if self.ceiling_m is None else self.ceiling_m
        up = np.maximum.reduce([self.floor_m - p[:, 2], p[:, 2] - top, np.zeros(len(p))])
        return np.asarray(np.hypot(across, up), dtype=np.float64)


def zone_for(scenario: Scenario, path: np.ndarray, here: np.ndarray,
             clearance_m: float) -> tuple[ZoneSettings, PlacedShape]:
    """The scenario's zone on the remaining path ahead of `here`."""
    s = arc_length(path)
    at = float(closest_point_on_polyline(path, here[None]).s_m[0])
    cx, cy, _ = point_at(path, s, min(at + scenario.ahead_m, float(s[-1])))
    r = scenario.radius_m
    ceiling = None
    if scenario.ceiling_above_m is not None:
        later = path[s >= at]
        near = later[np.hypot(later[:, 0] - cx, later[:, 1] - cy) <= r + clearance_m]
        top = float(near[:, 2].max()) if len(near) else float(path[-1, 2])
        ceiling = round(top + scenario.ceiling_above_m, 2)
    if scenario.polygon is None:
        circle = CircleSettings(center=(float(cx), float(cy)), radius_m=r)
        settings = ZoneSettings(id=ZONE_ID, circle=circle, ceiling_m=ceiling)
        return settings, PlacedShape(None, (cx, cy, r), 0.0, ceiling)
    corners = [(cx + f * r * math.cos(a), cy + f * r * math.sin(a))
               for a, f in scenario.polygon]
    settings = ZoneSettings(id=ZONE_ID, polygon=corners, ceiling_m=ceiling)
    return settings, PlacedShape(shapely.Polygon(corners), None, 0.0, ceiling)


# -- one scenario -------------------------------------------------------------------------------

@dataclass
class Drop:
    """What the bench saw in flight."""

    settings: ZoneSettings | None = None
    shape: PlacedShape | None = None
    here: np.ndarray | None = None
    speed_m_s: float = 0.0
    put_wall_s: float | None = None
    plan_wall_s: float | None = None
    new_plan: dict[str, Any] | None = None
    ack: dict[str, Any] | None = None
    cleared_at: np.ndarray | None = None
    """Where the vehicle was when the bench cleared a zone that left no path."""
    watchdog: bool = False
    blocked_m: float | None = None
    """Along the path from the vehicle, where it first comes within the clearance of the zone
    (the judge's own shape; None: nowhere)."""
    old_path: np.ndarray | None = None
    """The path the vehicle flew when the zone was dropped."""


REACTION_S = 0.5
"""Seconds of a stop before the vehicle brakes at its full deceleration (the command's way,
the replan's check, the autopilot's jerk limit)."""
ARDUPILOT_ACCEL_M_S2 = 2.5
"""ArduPilot's GUIDED and mission deceleration as its SITL ships it (WPNAV_ACCEL)."""


def stopping_m(speed_m_s: float, world: World, flavor: str) -> float:
    """How far the vehicle flies before it can stand still: a zone nearer than this on the
    path cannot be kept out of by any plan (judged apart)."""
    accel = world.mission.vehicle.max_accel_m_s2
    if flavor == "ardupilot":
        accel = min(accel, ARDUPILOT_ACCEL_M_S2)
    return speed_m_s ** 2 / (2.0 * accel) + speed_m_s * REACTION_S


@dataclass
class Result:
    scenario: Scenario
    outcome: str
    """replanned, no change, no path, refused, failed."""
    detail: str = ""
    reached: bool | None = None
    entries: int | None = None
    margin_m: float | None = None
    """Least distance of the track after the drop to the zone, less the clearance."""
    planned_margin_m: float | None = None
    """The same of the new plan (its waypoints, sampled every 0.25 m)."""
    latency_s: float | None = None
    latency_bench_s: float | None = None
    speed_fraction: float | None = None
    planned_speed_fraction: float | None = None
    """The new plan's own least speed over the window after the hand-over (its corners), as
    a fraction of the same speed: where the flown one is no higher, the plan slowed there."""
    least_speed_m_s: float | None = None
    too_near: bool = False
    """The zone began within the vehicle's stopping distance (stopping_m): judged apart."""
    extra_ratio: float | None = None
    """Flown on the new plan / the same flight up to where the new path leaves the old one,
    then a fresh plan from there (the judged one)."""
    planned_ratio: float | None = None
    rest_ratio: float | None = None
    """Flown on the new plan / a fresh plan from the new segment's first point, from rest (it
    may turn at once, which a vehicle at speed cannot)."""
    wall_s: float = 0.0
    problems: list[str] = field(default_factory=list)

    @property
    def slowed_too_much(self) -> bool:
        """Off the hand-over speed target (TARGET_SPEED_FRACTION, NO_STOP_M_S)."""
        if self.speed_fraction is None or self.least_speed_m_s is None:
            return False
        sc = self.scenario
        if sc.mode == "mission" and sc.flavor == "ardupilot":
            return self.least_speed_m_s <= NO_STOP_M_S
        own = self.planned_speed_fraction
        plans = min(1.0, 1.0 if own is None else own)
        return self.speed_fraction < TARGET_SPEED_FRACTION * plans

    @property
    def path_exists(self) -> bool:
        return self.outcome != "no path" and not self.too_near

    @property
    def success(self) -> bool:
        return (self.outcome in ("replanned", "no change") and bool(self.reached)
                and self.entries == 0)


def speed(channel: LocalChannel) -> float:
    assert channel.telemetry is not None
    v = channel.telemetry["velocity"]
    return float(np.linalg.norm([v["x_m_s"], v["y_m_s"], v["z_m_s"]]))


def drop_zone(scenario: Scenario, plan: PlanResult, clearance_m: float, drop: Drop
              ) -> Callable[[LocalChannel], Any]:
    async def during(channel: LocalChannel) -> None:
        await until_status(channel, "fly", 0.0)
        await asyncio.sleep(scenario.drop_fraction * plan.timed.duration_s)
        here = position(channel)
        path = np.asarray(channel.plans[-1]["waypoints"], dtype=np.float64) if channel.plans \
            else plan.waypoints
        drop.settings, drop.shape = zone_for(scenario, path, here, clearance_m)
        drop.here, drop.speed_m_s, drop.old_path = here, speed(channel), path
        s = arc_length(path)
        at = float(closest_point_on_polyline(path, here[None]).s_m[0])
        along = np.arange(at, float(s[-1]), 0.25)
        near = np.flatnonzero(drop.shape.distance(point_at(path, s, along)) < clearance_m)
        drop.blocked_m = float(along[near[0]] - at) if len(near) else None
        acked = asyncio.Event()

        def watch(kind: str, value: Any) -> None:
            if kind == "plan" and drop.plan_wall_s is None:
                drop.plan_wall_s, drop.new_plan = time.perf_counter(), dict(value)
            elif kind == "ack" and drop.ack is None:
                drop.ack = dict(value)
                acked.set()

        channel.on_publish.append(watch)
        drop.put_wall_s = time.perf_counter()
        await channel.commands.put(Zone(drop.settings))
        await acked.wait()
        assert drop.ack is not None
        if drop.ack["accepted"] and "leaves no path" in drop.ack["detail"]:
            await asyncio.sleep(HOLD_BEFORE_CLEAR_S)
            drop.cleared_at = position(channel)
            await channel.commands.put(ClearZone(ZONE_ID))
        # A flight still going long after it should have ended: abort it (counted failed).
        await asyncio.sleep(4.0 * plan.timed.duration_s + 300.0)
        drop.watchdog = True
        await channel.commands.put(Abort())

    return during


def fly_scenario(scenario: Scenario, worlds: Worlds) -> Result:
    began = time.perf_counter()
    result = run_scenario(scenario, worlds)
    result.wall_s = time.perf_counter() - began
    return result


VERBOSE = False
"""--verbose: print the end of a failed flight's output."""


def run_scenario(scenario: Scenario, worlds: Worlds) -> Result:
    case = scenario.case
    world = worlds.world(case, scenario.mode, scenario.flavor)
    plan = worlds.plan(case, scenario.mode)
    clearance = world.free.clearance_m
    drop = Drop()
    lines: list[str] = []
    try:
        outcome, _, _ = fly_virtual(world, plan, lines=lines,
                                    during=drop_zone(scenario, plan, clearance, drop))
    except GcsPlannerError as exc:
        if VERBOSE:
            print("\n".join(lines[-40:]))
        return Result(scenario, "failed", f"flight failed: {exc}"[:160])
    except Exception as exc:  # a crash is a result here, not the end of the bench
        return Result(scenario, "failed", f"crashed: {exc!r}"[:160])
    if drop.ack is None or drop.settings is None or drop.shape is None or drop.here is None:
        return Result(scenario, "failed", "the flight ended before the zone was answered",
                      reached=outcome.report.reached_goal)
    accepted, detail = bool(drop.ack["accepted"]), str(drop.ack["detail"])
    # The judge's own view of a zone over the vehicle or the goal.
    goal = np.asarray(world.mission.goal, dtype=np.float64)
    holds = [what for what, p in (("the vehicle", drop.here), ("the goal", goal))
             if drop.shape.distance(p)[0] < clearance]
    result = Result(scenario, "replanned", detail, reached=outcome.report.reached_goal)
    if not accepted:
        result.outcome = "no path" if "holds" in detail else "refused"
        if "holds" in detail and not holds:
            result.problems.append(f"refused as holding, but the judge finds it clear of the "
                                   f"vehicle and the goal: {detail}")
        if result.outcome == "no path":
            return result
    elif holds:
        result.problems.append(f"accepted though it holds {' and '.join(holds)}")
    if accepted and "leaves no path" in detail:
        result.outcome = "no path"
        zoned = with_zones(world, [place_zone(world, drop.settings)])
        if connected(zoned.free, drop.here, goal):
            result.problems.append("held for no path, but an exact search of the zoned map "
                                   "joins the vehicle's position and the goal")
    elif accepted and "no change" in detail:
        result.outcome = "no change"
    if drop.watchdog:
        result.problems.append("the flight went on long after its plan: aborted by the bench")
    result.too_near = drop.blocked_m is not None and \
        drop.blocked_m < stopping_m(drop.speed_m_s, world, scenario.flavor)
    judge_track(result, outcome, drop, clearance)
    if result.outcome == "replanned":
        judge_replan(result, outcome, drop, world)
    return result


def nearest_sample(track: np.ndarray, point: np.ndarray, first: int = 0,
                   last: int | None = None) -> int:
    """The sample in track[first:last] nearest to the point (where the vehicle was then)."""
    part = track[first:last if last is None else max(last, first + 1)]
    return first + int(np.argmin(np.linalg.norm(part - point, axis=1)))


def densified(points: np.ndarray, step_m: float = 0.25) -> np.ndarray:
    s = arc_length(points)
    return point_at(points, s, np.linspace(0.0, float(s[-1]), int(s[-1] / step_m) + 2))


def judge_track(result: Result, outcome: FlightOutcome, drop: Drop, clearance_m: float) -> None:
    """Zone entries from the drop (to the bench's clear_zone, for a zone that left no path);
    the refused zones' too (flown through on the old path)."""
    report, samples = outcome.report, outcome.samples
    assert drop.shape is not None and drop.here is not None
    track = samples.position[:report.traverse_samples]
    if not len(track):
        return
    ends = [s["first_sample"] for s in report.segments if s["reason"] == f"zone {ZONE_ID}"]
    k = nearest_sample(track, drop.here, 0, ends[0] if ends else None)
    end = None if drop.cleared_at is None else nearest_sample(track, drop.cleared_at, k)
    after = track[k:end]
    if not len(after):
        return
    d = drop.shape.distance(after)
    result.entries = int((d < clearance_m).sum())
    result.margin_m = float(d.min() - clearance_m)
    if drop.new_plan is not None and result.outcome == "replanned":
        planned = densified(np.asarray(drop.new_plan["waypoints"], dtype=np.float64))
        result.planned_margin_m = float(drop.shape.distance(planned).min() - clearance_m)


def judge_replan(result: Result, outcome: FlightOutcome, drop: Drop, world: World) -> None:
    report, samples = outcome.report, outcome.samples
    zone_segments = [s for s in report.segments if s["reason"] == f"zone {ZONE_ID}"]
    if not zone_segments:
        result.problems.append("replanned, but no segment of the zone in the report")
        return
    segment = zone_segments[-1]
    result.latency_s = segment["latency_s"]
    if drop.put_wall_s is not None and drop.plan_wall_s is not None:
        result.latency_bench_s = drop.plan_wall_s - drop.put_wall_s
    first = int(segment["first_sample"])
    t = samples.t_s
    around = (t >= t[first] - HANDOVER_WINDOW_S[0]) & (t <= t[first] + HANDOVER_WINDOW_S[1])
    least = float(np.linalg.norm(samples.velocity[around], axis=1).min())
    result.least_speed_m_s = least
    result.speed_fraction = least / drop.speed_m_s if drop.speed_m_s > 0.1 else None
    timed = outcome.plan.timed  # the last plan flown: the zone's
    if drop.speed_m_s > 0.1 and zone_segments[-1] is report.segments[-1]:
        window = timed.t_s <= HANDOVER_WINDOW_S[1]
        result.planned_speed_fraction = float(timed.speed_m_s[window].min()) / drop.speed_m_s
    # Extra length: flown on the new plan vs a fresh plan from the same state. The vehicle
    # comes at speed; a plan from rest at its position could turn at once, one from its state
    # cannot: so the fresh plan begins where the new path leaves the old one (the judge's own
    # reading of the two paths), and the flight up to there is counted on both sides.
    assert drop.settings is not None
    track = samples.position[first:report.traverse_samples]
    if len(track) < 2:
        return
    flown = arc_length(track)
    zoned = with_zones(world, [place_zone(world, drop.settings)])
    zoned = dataclasses.replace(zoned, mission=zoned.mission.with_overrides(
        planner={"time_budget_s": FRESH_BUDGET_S}))
    goal = np.asarray(world.mission.goal, dtype=np.float64)
    why = ""

    def fresh_length(start: np.ndarray) -> float | None:
        nonlocal why
        try:
            return plan_path(zoned, start, goal).length_m
        except GcsPlannerError as exc:
            why = str(exc)
            return None

    new = None if drop.new_plan is None else np.asarray(drop.new_plan["waypoints"],
                                                         dtype=np.float64)
    departure = None if new is None or drop.old_path is None else departure_point(
        new, drop.old_path, track[0])
    if departure is not None and (fresh_m := fresh_length(departure)) is not None:
        assert drop.new_plan is not None and new is not None
        committed_m = float(flown[nearest_sample(track, departure)])
        result.extra_ratio = float(flown[-1]) / (committed_m + fresh_m)
        planned_committed = float(closest_point_on_polyline(new, departure[None]).s_m[0])
        result.planned_ratio = float(drop.new_plan["length_m"]) / (planned_committed + fresh_m)
    if (rest_m := fresh_length(track[0])) is not None:
        result.rest_ratio = float(flown[-1]) / rest_m
    if result.extra_ratio is None and departure is None:
        result.extra_ratio = result.rest_ratio
    if result.extra_ratio is None:
        result.problems.append(f"no fresh plan to compare with: {why}"[:160])

DEPARTS_M = 1.0
"""The new path leaves the old one where it is first this far from it."""


def departure_point(new: np.ndarray, old: np.ndarray, here: np.ndarray) -> np.ndarray | None:
    """The last point of the new path (sampled every 0.25 m) before it leaves the old one
    ahead of `here`: more than DEPARTS_M off it, or turned back along it (None: never)."""
    s_here = float(closest_point_on_polyline(old, here[None]).s_m[0])
    s_old = arc_length(old)
    ahead = np.vstack([point_at(old, s_old, np.array([s_here])), old[s_old > s_here]])
    dense = densified(new)
    near = closest_point_on_polyline(ahead, dense)
    back = near.s_m < np.maximum.accumulate(near.s_m) - DEPARTS_M
    away = np.flatnonzero((near.distance_m > DEPARTS_M) | back)
    return None if not len(away) else dense[max(int(away[0]) - 1, 0)]


# -- the table ----------------------------------------------------------------------------------

def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def ms(value: float | None) -> str:
    return "n/a" if value is None else f"{1000 * value:.0f}"


def row(label: str, mode: str, results: list[Result], p95_target_s: float) -> str:
    exist = [r for r in results if r.path_exists]
    ok = [r for r in exist if r.success]
    holds = sum(1 for r in results if r.outcome == "no path" and "holds" in r.detail)
    near = sum(1 for r in results if r.too_near and r.outcome != "no path")
    closed = len(results) - len(exist) - holds - near
    refused: dict[str, int] = {}
    for r in results:
        if r.outcome in ("refused", "failed"):
            key = f"{r.outcome}: {r.detail}"[:70]
            refused[key] = refused.get(key, 0) + 1
    judged = [r for r in results if r.entries is not None and r.outcome != "refused"
              and not r.too_near]
    entries = [r.entries for r in judged if r.entries is not None]
    margins = [r.margin_m for r in judged if r.margin_m is not None]
    plan_margins = [r.planned_margin_m for r in judged if r.planned_margin_m is not None]
    entered = sum(1 for e in entries if e > 0)
    lat = [r.latency_s for r in results if r.latency_s is not None]
    lat_b = [r.latency_bench_s for r in results if r.latency_bench_s is not None]
    speeds = [r.speed_fraction for r in results if r.speed_fraction is not None]
    planned = [r.planned_speed_fraction for r in results if r.planned_speed_fraction is not None]
    extra = [r.extra_ratio for r in results if r.extra_ratio is not None]

    def lat_cell(values: list[float]) -> str:
        if not values:
            return "n/a"
        return f"{ms(pct(values, 50))} / {ms(pct(values, 95))} / {ms(max(values))}"

    success = f"{100 * len(ok) / len(exist):.0f} % ({len(ok)}/{len(exist)})" if exist else "n/a"
    p95 = pct(lat, 95) if lat else None
    marks = []
    if exist and len(ok) < len(exist):
        marks.append("success")
    if entered:
        marks.append("entries")
    if p95 is not None and p95 > p95_target_s:
        marks.append("p95")
    if any(r.slowed_too_much and not r.too_near for r in results):
        marks.append("speed")
    if extra and max(extra) > TARGET_EXTRA:
        marks.append("extra")
    extra_cell = f"{statistics.median(extra):.3f} / {max(extra):.3f}" if extra else "n/a"
    return (f"| {label} | {mode} | {len(results)} | {success} | {holds} / {closed} / {near} "
            f"| {sum(entries)} in {entered} "
            f"| {f'{min(margins):+.2f}' if margins else 'n/a'} / "
            f"{f'{min(plan_margins):+.2f}' if plan_margins else 'n/a'} "
            f"| {lat_cell(lat)} | {lat_cell(lat_b)} "
            f"| {f'{min(speeds):.2f}' if speeds else 'n/a'} "
            f"({f'{min(planned):.2f}' if planned else 'n/a'}) | {extra_cell} "
            f"| {'; '.join(f'{n}x {k}' for k, n in refused.items()) or '-'} "
            f"| {', '.join(marks) or 'met'} |")


def print_table(results: list[Result]) -> bool:
    print("\n| maps | mode | scenarios | success (path exists) | no path: the zone holds the "
          "vehicle or goal / closes every way / begins within the stopping distance "
          "| zone entries "
          "(samples in scenarios) | least distance to the zone less the clearance m (flown "
          "/ new plans) | latency p50 / p95 / max ms (report) | latency p50 / p95 / "
          "max ms (bench: command put -> new plan on the channel) | min hand-over speed "
          "fraction (the new plans' own) | extra length ratio median / max | refused or failed "
          "| targets |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    met = True
    groups: dict[tuple[str, str], list[Result]] = {}
    for r in results:
        groups.setdefault((r.scenario.case.family, r.scenario.mode), []).append(r)
    order = ["env", "gen", "district", "city"]
    modes = sorted({m for _, m in groups}, key=lambda m: (m != "offboard", m))
    for mode in modes:
        small = [r for (f, m), rs in groups.items() if m == mode and f != "city" for r in rs]
        for family in order:
            if (family, mode) in groups:
                line = row(family, mode, groups[family, mode],
                           TARGET_P95_CITY_S if family == "city" else TARGET_P95_S)
                print(line)
                met &= line.endswith("| met |")
        if len({r.scenario.case.family for r in small}) > 1:
            line = row("all 700 x 450", mode, small, TARGET_P95_S)
            print(line.replace("| all 700 x 450 |", "| **all 700 x 450** |"))
    print(f"| targets | | | {TARGET_SUCCESS:.0%} | (apart) | 0 | >= 0 "
          f"| p95 <= {TARGET_P95_S * 1000:.0f} "
          f"(city <= {TARGET_P95_CITY_S * 1000:.0f}) | (report) | >= {TARGET_SPEED_FRACTION} "
          f"of the plans' (ArduPilot mission: > {NO_STOP_M_S:g} m/s) "
          f"| max <= {TARGET_EXTRA} | 0 | |")
    return met


def failures(results: list[Result], rerun: Callable[[Result], str]) -> list[str]:
    lines = []
    for r in results:
        why = list(r.problems)
        city = r.scenario.case.family == "city"
        if r.outcome == "refused":
            why.append(f"refused: {r.detail} (flown through on the old path: {r.entries} "
                       "samples within the zone's clearance)")
        elif r.too_near:
            if r.entries:
                lines.append(f"- {r.scenario.label} (judged apart: the zone's clearance began "
                             f"within the stopping distance): {r.entries} samples within it, "
                             f"{r.margin_m or 0:+.2f} m at the least; {r.detail}\n  "
                             f"`{rerun(r)}`")
            continue
        elif r.path_exists and not r.success:
            why.append(f"{r.outcome}: reached {r.reached}, entries {r.entries}: {r.detail}")
        elif r.entries:
            why.append(f"{r.entries} samples within the clearance of the zone")
        if r.entries and r.outcome != "refused":
            planned = "n/a" if r.planned_margin_m is None else f"{r.planned_margin_m:+.2f}"
            why.append(f"least distance to the zone less the clearance: flown "
                       f"{r.margin_m or 0:+.2f} m, the new plan's {planned} m")
        if r.latency_s is not None and r.latency_s > (TARGET_P95_CITY_S if city
                                                      else TARGET_P95_S):
            why.append(f"latency {ms(r.latency_s)} ms (bench {ms(r.latency_bench_s)} ms)")
        if r.slowed_too_much:
            planned = "n/a" if r.planned_speed_fraction is None else \
                f"{r.planned_speed_fraction:.2f}"
            why.append(f"hand-over speed {r.speed_fraction:.2f} of the speed before (the new "
                       f"plan's own profile there: {planned})")
        if r.extra_ratio is not None and r.extra_ratio > TARGET_EXTRA:
            why.append(f"extra length {r.extra_ratio:.3f} (planned {r.planned_ratio or 0:.3f}; "
                       f"against a plan from rest {r.rest_ratio or 0:.3f})")
        if why:
            lines.append(f"- {r.scenario.label}: {'; '.join(why)}\n  `{rerun(r)}`")
    return lines


def result_line(r: Result) -> str:
    def num(value: float | None, fmt: str) -> str:
        return "-" if value is None else format(value, fmt)

    return (f"{r.scenario.label} -> {r.outcome}, reached {r.reached}, entries {r.entries}, "
            f"margin {num(r.margin_m, '+.2f')} m (plan {num(r.planned_margin_m, '+.2f')}), "
            f"latency {ms(r.latency_s)} ms (bench "
            f"{ms(r.latency_bench_s)}), speed {num(r.speed_fraction, '.2f')} (planned "
            f"{num(r.planned_speed_fraction, '.2f')}), extra "
            f"{num(r.extra_ratio, '.3f')} (planned {num(r.planned_ratio, '.3f')}, from rest "
            f"{num(r.rest_ratio, '.3f')}), "
            f"{r.wall_s:.1f} s: {r.detail}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=56, help="on the 700 x 450 maps")
    parser.add_argument("--city", type=int, default=4, help="scenarios on the 2 km city")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--modes", default="offboard,mission")
    parser.add_argument("--flavors", default="px4,ardupilot")
    parser.add_argument("--quick", action="store_true", help="8 scenarios, 1 on the city")
    parser.add_argument("--only", default=None,
                        help="run only these scenario indices (comma-separated), as numbered "
                             "in a full run of the same --scenarios, --city, --seed, --modes "
                             "and --flavors")
    parser.add_argument("--verbose", action="store_true",
                        help="print the end of a failed flight's output")
    args = parser.parse_args()
    global VERBOSE
    VERBOSE = args.verbose
    if args.quick:
        args.scenarios, args.city = 8, 1
    modes, flavors = args.modes.split(","), args.flavors.split(",")
    only = None if args.only is None else {int(v) for v in args.only.split(",")}
    began = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="replan-bench-") as directory:
        folder = Path(directory)
        maps = small_maps(folder, args.seed)
        todo = scenarios_of(maps, args.scenarios, 0, args.seed, modes, flavors)
        if args.city > 0 and (only is None or any(i >= args.scenarios for i in only)):
            todo += scenarios_of([city_map(folder, args.seed)], args.city, args.scenarios,
                                 args.seed, modes, flavors)
        if only is not None:
            todo = [s for s in todo if s.index in only]
        worlds = Worlds()
        results = []
        for scenario in todo:
            result = fly_scenario(scenario, worlds)
            results.append(result)
            print(result_line(result), flush=True)
    met = print_table(results)

    def rerun(r: Result) -> str:
        return (f".venv/bin/python bench/replan_bench.py --scenarios {args.scenarios} "
                f"--city {args.city} --seed {args.seed} --modes {args.modes} "
                f"--flavors {args.flavors} --only {r.scenario.index}")

    found = failures(results, rerun)
    if found:
        print("\nScenarios off target (each with its command):")
        print("\n".join(found))
    print(f"\n{len(results)} scenarios in {time.perf_counter() - began:.0f} s "
          f"(seed {args.seed}; maps: {', '.join(sorted({r.scenario.case.key for r in results}))})")
    return 0 if met and not found else 1


if __name__ == "__main__":
    sys.exit(main())
