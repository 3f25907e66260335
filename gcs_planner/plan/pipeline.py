"""The planning pipeline: connectivity proof -> global guidance -> RRT* -> genetic optimisation
-> local search -> route classes -> smoothing -> verify -> time parameterisation. Pure
computation on a loaded World; no I/O.

    result = plan_path(world, start, goal, seed=0)

First an exact search of every map cell (core.guidance.connected) decides whether start and
goal are connected at all: if not, UnreachableGoalError (proven). Then a deterministic
any-angle search over a layered lattice gives the least-cost route and routes through other
homotopy classes; RRT* starts from the best one (its first solution, informed sampling,
samples drawn around it) and improves it; the GA's population is seeded from all routes;
the local search tightens the best individuals; they are sorted into route classes (two
routes are one class when each point's counterpart at the same arc-length fraction is in
sight, or they nearly coincide) and the best of each class is a candidate. The candidate of
least cost under planner.objective is smoothed, verified and timed.

RRT*, the GA and the local search plan with the vehicle's clearance plus smoothing.margin_m
(falling back to the bare clearance when only that connects start and goal), so the
Savitzky-Golay filter can round corners by up to the margin and stay clear. Every path that
leaves (the candidates, the chosen one, the smoothed waypoints and the sparse mission
waypoints) passed the exact segment check of the vehicle-clearance map (world.free);
min_clearance_m is measured independently with HeightMap.distance on a dense resampling.

Budget and determinism: every stage does a fixed amount of work for a seed (guidance node
expansions, RRT* iterations, GA generations, local-search sweeps), so a seed gives the same
plan on any machine; planner.time_budget_s only caps RRT* (a hit is reported). With
planner.anytime RRT* spends what is left of that budget instead, trading repeatability for
using the time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from ..core.genetic import GaParams, evolve
from ..core.geometry import arc_length, point_at, resample_polyline
from ..core.guidance import (
    GuidanceResult,
    alternative_routes,
    connected,
    goal_field,
    guidance_route,
)
from ..core.heightmap import HeightMap, InflatedMap
from ..core.objective import CostModel, cost_model, path_climb_m, profile_energy_j
from ..core.rrt_star import RrtResult, rrt_star
from ..core.rrt_star import alternative_routes as tree_routes
from ..core.shortcut import local_search, path_length, shortcut
from ..core.smoothing import smooth_path
from ..core.thinning import AUTOPILOT_CORNER_CUT_M, AUTOPILOT_TRACK_MARGIN_M, thin_path
from ..core.timing import TimedPath, densify, time_parameterize
from ..core.wind import CALM, Wind
from ..errors import GcsPlannerError, PlanningBudgetError, UnreachableGoalError
from .world import World, plan_wind, require_free, require_holdable

__all__ = ["Candidate", "PlanResult", "default_step_m", "measure_clearance", "plan_path"]

Progress = Callable[[str, float], None]
STAGES = ("guidance", "rrt", "ga", "local_search", "smoothing", "verify", "timing")
# Blocks of the first (coarsest) guidance lattice: at 80 000, 2 cells on a 700 x 450 map, the
# lattice threads 5-6 m gaps at 0.5-1 m/px (3 cells missed them and flew over a district); on
# maps above _SMALL_MAP_CELLS 30 000 (finer lattices there cost more and, on the 2000 px
# bench maps, chose worse routes).
_LATTICE_BLOCKS = 80_000
_LATTICE_BLOCKS_LARGE = 30_000
_SMALL_MAP_CELLS = 1_500_000
# Weighted A* (costs at most this times the lattice's best): the first route's weight keeps
# its class right on the hard maps and cuts the search's expansions several times where ways
# nearly tie; the alternatives only need to be good routes of other classes.
_FIRST_WEIGHT = 1.03
_ALTERNATIVE_WEIGHT = 1.25
_MARGIN_WORTH = 0.99  # the bare clearance's route must be 1 % cheaper to drop the margin


@dataclass(frozen=True, eq=False)
class Candidate:
    """The best route of one homotopy class, after the local search. cost is under the plan's
    objective; duration_s is its speed profile's (at rest at both ends), climb_m the metres it
    climbs, energy_j the power model's energy over that profile; origin names what first
    produced it (guidance, rrt, or the GA operator: mutation, evolution, reproduction)."""

    name: str
    path: np.ndarray
    length_m: float
    cost: float
    duration_s: float
    climb_m: float
    energy_j: float
    origin: str

    def to_json_dict(self) -> dict:
        return {"name": self.name, "origin": self.origin, "length_m": round(self.length_m, 3),
                "cost": round(self.cost, 3), "duration_s": round(self.duration_s, 3),
                "climb_m": round(self.climb_m, 3), "energy_j": round(self.energy_j, 1),
                "path": np.round(self.path, 3).tolist()}


@dataclass(frozen=True)
class GuidanceStats:
    """The global search: node expansions (all routes), the stride and layer count of the
    first route's lattice, how many routes it found, and whether it ran out of expansions."""

    expansions: int
    stride: int
    layers: int
    routes: int
    budget_hit: bool

    def to_json_dict(self) -> dict:
        return {"expansions": self.expansions, "stride": self.stride, "layers": self.layers,
                "routes": self.routes, "budget_hit": self.budget_hit}


@dataclass(frozen=True, eq=False)
class PlanResult:
    """A verified plan.

    waypoints (N, 3): the final smoothed, verified path, map metres, about
    smoothing.resample_step_m apart. mission_waypoints (M, 3): the same path thinned to the
    few straight legs an autopilot flies in mission mode (each leg verified, within 0.5 m of
    the smoothed path). timed: the speed profile over exactly these waypoints. candidates:
    the best route of each homotopy class found (route1 the cheapest, at most
    planner.routes), each after the local search; chosen names the one of least cost under
    `objective`. rrt: the RRT* path, tree and stats. timings_s: seconds per stage and "total".
    """

    waypoints: np.ndarray
    mission_waypoints: np.ndarray
    timed: TimedPath
    length_m: float
    min_clearance_m: float
    candidates: tuple[Candidate, ...]
    chosen: str
    rrt: RrtResult
    timings_s: dict[str, float]
    seed: int
    objective: str = "length"
    guidance: GuidanceStats | None = None
    planning_clearance_m: float = 0.0
    """Clearance RRT*, GA and local search kept: the vehicle's plus smoothing.margin_m, or
    the bare clearance when only that connects start and goal."""
    smoothing_repaired_fraction: float = 0.0
    ga_evaluations: int = 0
    mission_clearance_m: float = 0.0
    """Least distance from the mission legs (mission_waypoints' straight chords) to matter:
    in mission mode at least the clearance plus AUTOPILOT_TRACK_MARGIN_M where the map
    allows."""
    wind: Wind = CALM
    """The wind the plan was made and timed in (calm: none)."""

    @property
    def chosen_candidate(self) -> Candidate:
        return next(c for c in self.candidates if c.name == self.chosen)

    @property
    def rrt_path(self) -> np.ndarray:
        """The RRT* path (K, 3): every PlanResult has one (plan_path raises without)."""
        path = self.rrt.path
        assert path is not None, "plan_path raises when RRT* finds no path"
        return path

    def to_json_dict(self) -> dict:
        """plan.json content (map-frame metres): see
        docs/planning.md#planjson-and-the-exported-missions."""
        return {
            "waypoints": np.round(self.waypoints, 3).tolist(),
            "mission_waypoints": np.round(self.mission_waypoints, 3).tolist(),
            "length_m": round(self.length_m, 3),
            "min_clearance_m": round(self.min_clearance_m, 3),
            "duration_s": round(self.timed.duration_s, 3),
            "objective": self.objective,
            "candidates": [c.to_json_dict() for c in self.candidates],
            "chosen": self.chosen,
            "guidance": None if self.guidance is None else self.guidance.to_json_dict(),
            "rrt": {
                "length_m": round(self.rrt.length_m, 3),
                "path": np.round(self.rrt_path, 3).tolist(),
                "stats": self.rrt.stats.to_json_dict(),
            },
            "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()},
            "seed": self.seed,
            "planning_clearance_m": round(self.planning_clearance_m, 3),
            "smoothing_repaired_fraction": round(self.smoothing_repaired_fraction, 4),
            "ga_evaluations": self.ga_evaluations,
            "mission_clearance_m": round(self.mission_clearance_m, 3),
            "timed": self.timed.to_json_dict(),
            **({} if self.wind.calm else {"wind": {
                "speed_m_s": round(self.wind.speed_m_s, 3),
                "from_deg": round(self.wind.from_deg, 2), "profile": self.wind.profile,
                "reference_height_m": self.wind.reference_height_m,
                "ground_z_m": round(self.wind.ground_z_m, 3)}}),
        }


def default_step_m(world: World) -> float:
    """RRT* steering distance: the mission's, else a tenth of the map's diagonal (>= 10 cells)."""
    if world.mission.planner.step_m:
        return float(world.mission.planner.step_m)
    hm = world.height_map
    return max(0.1 * math.hypot(hm.x_max, hm.y_max), 10.0 * hm.resolution_m)


def measure_clearance(world: World, path: np.ndarray) -> float:
    """Least distance from the path to matter (columns or ground), on a resampling at a
    quarter cell: an independent check of the clearance the inflated map guarantees."""
    dense = resample_polyline(path, 0.25 * world.height_map.resolution_m)
    cap = 4.0 * world.free.clearance_m + world.height_map.resolution_m
    return float(world.height_map.distance(dense, max_distance_m=cap).min())


ENERGY_TIE = 0.02
"""Energy objective: finished plans within this share of the least energy are a tie, won by
the fastest (the follower overruns a winding route's time: env2 in calm air, the route the
model put 1.7 % below the shortest flew 103 s against 85 s and 1.7 % more energy)."""


def _chosen_and_finished(world: World, candidates: list[Candidate],
                         objective: str) -> tuple[Candidate, dict]:
    """The candidate flown and its finish_plan: length, the cheapest; time and energy, each
    candidate finished (smoothed, verified, timed) and the least by its timed profile (the
    segment costs leave out the corners' braking), for energy the fastest of a tie."""
    if objective == "length":
        return candidates[0], finish_plan(world, candidates[0].path)
    finished: dict[str, dict] = {}
    refused: GcsPlannerError | None = None
    for c in candidates:
        try:
            finished[c.name] = finish_plan(world, c.path)
        except GcsPlannerError as exc:  # e.g. the wind too strong where it flies
            refused = refused or exc
    if not finished:
        assert refused is not None
        raise refused

    def seconds(name: str) -> float:
        return float(finished[name]["timed"].duration_s)

    def joules(name: str) -> float:
        timed = finished[name]["timed"]
        return profile_energy_j(timed.points, timed.t_s, wind=finished[name]["wind"])

    if objective == "time":
        name = min(finished, key=seconds)
    else:
        least = min(joules(n) for n in finished)
        name = min((n for n in finished if joules(n) <= (1.0 + ENERGY_TIE) * least),
                   key=seconds)
    return next(c for c in candidates if c.name == name), finished[name]


def objective_model(world: World) -> CostModel:
    """The cost model of the mission's planner.objective at its vehicle's speed limits, in
    the mission's wind."""
    v = world.mission.vehicle
    return cost_model(world.mission.planner.objective, v.max_speed_m_s, v.max_climb_m_s,
                      v.max_descent_m_s, **in_the_air(world))


def in_the_air(world: World) -> dict:
    """The timing and cost models' air: the vehicle's airspeed limit and the mission's wind
    (the keyword arguments of time_parameterize, cost_model and path_energy_j)."""
    return {"max_airspeed_m_s": world.mission.vehicle.max_airspeed_m_s,
            "wind": plan_wind(world)}


def guidance_stride(height_map: HeightMap) -> int:
    """Cells per side of the first guidance lattice's blocks: about _LATTICE_BLOCKS blocks
    (_LATTICE_BLOCKS_LARGE on large maps)."""
    cells = height_map.rows * height_map.cols
    blocks = _LATTICE_BLOCKS if cells <= _SMALL_MAP_CELLS else _LATTICE_BLOCKS_LARGE
    return max(1, int(round(math.sqrt(cells / blocks))))


def plan_path(
    world: World,
    start: np.ndarray,
    goal: np.ndarray,
    *,
    seed: int | None = None,
    progress: Progress | None = None,
) -> PlanResult:
    """Plan, optimise, smooth, verify and time a path from start to goal ((3,) map metres).

    seed None takes the mission's planner.seed. progress(stage, fraction) is called as
    stages advance (STAGES). Raises MissionError when start or goal is outside the map or not
    free with clearance, UnreachableGoalError when no path exists (proven by an exact search
    of every map cell), PlanningBudgetError when one exists but none was found within the
    budget (possible only with planner.guidance off or its expansions spent).
    """
    mission = world.mission
    free = world.free
    start = require_free(world, "start", start)
    goal = require_free(world, "goal", goal)
    wind = plan_wind(world)
    require_holdable(world, wind, start, "start")
    require_holdable(world, wind, goal, "goal")
    seed = mission.planner.seed if seed is None else int(seed)
    rng = np.random.default_rng(seed)
    report = progress or (lambda stage, fraction: None)
    timings: dict[str, float] = {}
    clock = time.perf_counter()
    planner = mission.planner
    cost = objective_model(world)

    def lap(stage: str, since: float) -> float:
        now = time.perf_counter()
        timings[stage] = now - since
        report(stage, 1.0)
        return now

    report("guidance", 0.0)
    if not connected(free, start, goal):
        raise UnreachableGoalError(
            f"{mission.name}: the goal is unreachable: no collision-free path joins start and "
            f"goal with {free.clearance_m:g} m clearance (an exact search of every map cell: the "
            f"goal is enclosed, or every way to it is narrower than 2 x clearance + one cell)")
    routes: list[np.ndarray] = []
    stats = None
    if planner.guidance:
        field = goal_field(free, goal)  # the bare clearance frees the most: it bounds both
        found, space = guided_route(world, start, goal, cost, field)
        routes, stats = _alternatives(world, space, start, goal, cost, found, field)
    else:
        space = planning_space(world, start, goal)
    t = lap("guidance", clock)

    step = default_step_m(world)
    budget = planner.time_budget_s

    def grow(space: InflatedMap, initial: np.ndarray | None) -> RrtResult:
        return rrt_star(
            space, start, goal, rng,
            max_iterations=planner.max_iterations, step_m=step, goal_bias=planner.goal_bias,
            radius_m=planner.radius_m, informed=planner.informed, time_budget_s=budget,
            until_solution=initial is None, anytime=planner.anytime, initial_path=initial,
            path_bias=planner.path_bias, path_sigma_m=2.0 * space.resolution_m,
            progress=lambda f: report("rrt", f),
        )

    rrt = grow(space, shortcut(routes[0], space) if routes else None)
    if not rrt.success and space is not free:
        space = free
        rrt = grow(space, None)
    t = lap("rrt", t)
    if rrt.path is None:  # no solution (rrt.success is False)
        spent = "" if stats is None else (
            f" and {stats.expansions} guidance node expansions" if stats.budget_hit else "")
        raise PlanningBudgetError(
            f"{mission.name}: no path found within the planning budget ({rrt.stats.iterations} "
            f"RRT* iterations, {rrt.stats.time_s:.2f} s{spent}), though one exists (an exact "
            f"search of every map cell connects start and goal): raise planner.time_budget_s "
            f"or planner.max_iterations, or turn planner.guidance on (or raise "
            f"planner.guidance_expansions)")

    ga_settings = mission.ga
    seeds = []
    for route in [*routes, rrt.path,
                  *tree_routes(rrt, space, ga_settings.seed_routes, step, 2.0 * step / 3.0)]:
        seeds += [route, shortcut(route, space)]
    params = _ga_params(world, cost)
    ga = evolve(space, seeds, rng, params)
    t = lap("ga", t)

    origins = ["guidance"] * (2 * len(routes)) + ["rrt"] * (len(seeds) - 2 * len(routes))
    # Each seed's shortcut stands for it (the local search takes both to the same place).
    pool = [(path, origin) for path, origin in zip(seeds[1::2], origins[1::2], strict=True)]
    pool += [(path, name) for path, _, name in ga.hall_of_fame]
    refined = _refine(pool, space, cost, ga_settings.local_search_iterations,
                      lambda f: report("local_search", f))
    classes = _route_classes(refined, space, planner.routes)
    if planner.guidance and cost.objective != "length":
        classes += _shortest_route(world, start, goal, field, classes, cost,
                                   ga_settings.local_search_iterations)
    candidates = [_candidate(world, f"route{k + 1}", path, path_cost, origin)
                  for k, (path, path_cost, origin) in enumerate(classes)]
    t = lap("local_search", t)

    chosen, finished = _chosen_and_finished(world, candidates, cost.objective)
    for label, path in (("RRT* path", rrt.path),
                        *((f"candidate {c.name}", c.path) for c in candidates)):
        if not free.path_free(path):  # cannot happen: every stage only keeps free segments
            raise GcsPlannerError(
                f"{mission.name}: internal error: the {label} failed verification")
    for stage, seconds in finished.pop("timings").items():
        timings[stage] = seconds
        report(stage, 1.0)
    timings["total"] = time.perf_counter() - clock
    return PlanResult(
        **finished,
        candidates=tuple(candidates),
        chosen=chosen.name,
        rrt=rrt,
        timings_s=timings,
        seed=seed,
        objective=cost.objective,
        guidance=stats,
        planning_clearance_m=space.clearance_m,
        ga_evaluations=ga.evaluations,
    )


def guided_route(world: World, start: np.ndarray, goal: np.ndarray, cost: CostModel,
                 field: np.ndarray, weight: float = _FIRST_WEIGHT,
                 margin_effort: float = math.inf) -> tuple[GuidanceResult, InflatedMap]:
    """The guidance's cheapest route and the space it was found in. The margin may close the
    narrowest ways: the route is planned with the bare clearance when its best is clearly
    cheaper (smoothing then rounds fewer corners), else with the margin (a search that gives
    up once its route cannot be cheap enough, or after margin_effort times the bare search's
    expansions). The field is the bare clearance's."""
    free = world.free
    space = planning_space(world, start, goal)
    found = first_route(world, free, start, goal, cost, field, weight=weight)
    if space is free:
        return found, free
    expansions = world.mission.planner.guidance_expansions
    if math.isfinite(margin_effort):
        expansions = min(expansions, int(margin_effort * found.expansions) + 1000)
    with_margin = first_route(world, space, start, goal, cost, field,
                              max_cost=found.cost / _MARGIN_WORTH, weight=weight,
                              max_expansions=expansions)
    if with_margin.path is not None or found.path is None:
        return replace(with_margin, expansions=with_margin.expansions + found.expansions), space
    return found, free


def first_route(world: World, space: InflatedMap, start: np.ndarray, goal: np.ndarray,
                cost: CostModel, field: np.ndarray, max_cost: float = math.inf,
                weight: float = _FIRST_WEIGHT, max_expansions: int | None = None
                ) -> GuidanceResult:
    expansions = world.mission.planner.guidance_expansions if max_expansions is None \
        else max_expansions
    return guidance_route(space, start, goal, cost, stride=guidance_stride(world.height_map),
                          max_expansions=expansions, field=field, max_cost=max_cost,
                          weight=weight)


def _alternatives(world: World, space: InflatedMap, start: np.ndarray, goal: np.ndarray,
                  cost: CostModel, found: GuidanceResult,
                  field: np.ndarray) -> tuple[list[np.ndarray], GuidanceStats]:
    """The guidance's best route and the routes of other classes it finds after it."""
    planner = world.mission.planner
    if found.path is None:
        return [], GuidanceStats(found.expansions, found.stride, found.layers, 0,
                                 found.budget_hit)
    hm = world.height_map
    # The tube a next route must avoid: a few clearances, at least two lattice blocks.
    tube = max(3.0 * space.clearance_m, 2.0 * found.stride * hm.resolution_m)
    # An alternative may cost a few times the first search, no more: where the map has no
    # other way, the search would otherwise flood it. (The field knows nothing of the raised
    # tube, so an alternative needs more than the first.)
    others = alternative_routes(
        space, start, goal, cost, found.path, planner.routes, stride=found.stride,
        tube_m=tube, keep_m=2.0 * tube,
        max_expansions=min(planner.guidance_expansions, 3 * found.expansions + 40_000),
        field=field, weight=_ALTERNATIVE_WEIGHT)
    routes = [found.path, *others]
    return routes, GuidanceStats(found.expansions, found.stride, found.layers, len(routes),
                                 found.budget_hit)


def _refine(pool: list[tuple[np.ndarray, str]], space: InflatedMap, cost: CostModel,
            sweeps: int, progress: Callable[[float], None]) -> list[tuple[np.ndarray, float, str]]:
    """Local search on each distinct path of the pool (never raising its cost), cheapest first."""
    out: list[tuple[np.ndarray, float, str]] = []
    seen: set[bytes] = set()
    for k, (path, origin) in enumerate(pool):
        progress(k / max(len(pool), 1))
        key = np.asarray(path).tobytes()
        if key in seen:
            continue
        seen.add(key)
        before = cost.path_cost(path)
        better = local_search(path, space, sweeps)
        after = cost.path_cost(better)
        out.append((better, after, origin) if after <= before else (path, before, origin))
    out.sort(key=lambda entry: entry[1])
    return out


def _shortest_route(world: World, start: np.ndarray, goal: np.ndarray, field: np.ndarray,
                    classes: list[tuple[np.ndarray, float, str]], cost: CostModel,
                    sweeps: int) -> list[tuple[np.ndarray, float, str]]:
    """The length objective's route, as one more candidate of a time or energy plan where it
    is of a class of its own: the segment costs leave out the corners' braking, so the
    shortest way may fly faster and spend less than the cheapest by them (env2 in calm air:
    the energy objective's 25 corners flew 103 s and 1.7 % more energy than its 85 s)."""
    v = world.mission.vehicle
    length = cost_model("length", v.max_speed_m_s, v.max_climb_m_s, v.max_descent_m_s)
    found, space = guided_route(world, start, goal, length, field)
    if found.path is None:
        return []
    route = local_search(shortcut(found.path, space), space, sweeps)
    if any(_same_route(route, other[0], space) for other in classes):
        return []
    return [(route, cost.path_cost(route), "length")]


def _same_route(a: np.ndarray, b: np.ndarray, space: InflatedMap) -> bool:
    """One homotopy class, as far as can be told cheaply: the two nearly coincide, or every
    point of one sees its counterpart on the other at the same arc-length fraction (the
    straight-line deformation between them stays free)."""
    res = space.resolution_m
    dense_a, dense_b = resample_polyline(a, res), resample_polyline(b, res)
    gap = max(cKDTree(dense_b).query(dense_a)[0].max(), cKDTree(dense_a).query(dense_b)[0].max())
    if gap <= 2.0 * res + 0.5:
        return True
    fractions = np.linspace(0.0, 1.0, 65)[1:-1]
    sa, sb = arc_length(a), arc_length(b)
    pa = point_at(a, sa, fractions * sa[-1])
    pb = point_at(b, sb, fractions * sb[-1])
    return bool(space.segments_free(pa, pb).all())


def _route_classes(refined: list[tuple[np.ndarray, float, str]], space: InflatedMap,
                   count: int) -> list[tuple[np.ndarray, float, str]]:
    """The cheapest path of each of up to `count` distinct classes, cheapest first."""
    kept: list[tuple[np.ndarray, float, str]] = []
    for entry in refined:
        if all(not _same_route(entry[0], other[0], space) for other in kept):
            kept.append(entry)
            if len(kept) == count:
                break
    return kept


def _candidate(world: World, name: str, path: np.ndarray, path_cost: float,
               origin: str) -> Candidate:
    v = world.mission.vehicle
    air = in_the_air(world)
    dense = densify(path, world.mission.smoothing.resample_step_m)
    timed = time_parameterize(dense, v.max_speed_m_s, v.max_climb_m_s, v.max_descent_m_s,
                              v.max_accel_m_s2, **air)
    return Candidate(name, path, path_length(path), float(path_cost), timed.duration_s,
                     path_climb_m(path),
                     profile_energy_j(timed.points, timed.t_s, wind=air["wind"]), origin)


def planning_space(world: World, start: np.ndarray, goal: np.ndarray) -> InflatedMap:
    """Plan with the smoothing margin when start, goal and a path allow it, else with the
    bare clearance."""
    free = world.free
    for margin in _planning_margins(world.mission):
        wide = world.height_map.inflated(free.clearance_m + margin)
        if wide.points_free(np.stack([start, goal])).all() and connected(wide, start, goal):
            return wide
    return free


def _planning_margins(mission) -> list[float]:
    """Margins beyond the clearance to plan with, widest first (the first that connects start
    and goal is used): smoothing.margin_m, and in mission mode AUTOPILOT_TRACK_MARGIN_M on top
    of it, for the autopilots' deviation from the legs."""
    smooth = mission.smoothing.margin_m
    margins = [smooth + AUTOPILOT_TRACK_MARGIN_M] if mission.link.mode == "mission" else []
    return [m for m in (*margins, smooth) if m > 0]


def finish_plan(world: World, path: np.ndarray, start_speed_m_s: float = 0.0) -> dict:
    """Smooth, thin, verify and time one path: the PlanResult fields that depend on it
    (start_speed_m_s: taken over in motion, see plan.replan)."""
    mission, free = world.mission, world.free
    timings: dict[str, float] = {}
    t = time.perf_counter()
    smoothing = mission.smoothing
    smooth = smooth_path(path, free, smoothing.resample_step_m, smoothing.window_m,
                         smoothing.polyorder)
    timings["smoothing"], t = time.perf_counter() - t, time.perf_counter()
    waypoints = smooth.points
    # The vertical take-off and landing meet the first and last legs in corners too.
    below = [np.append(p[:2], free.height_at(p[None, :2])[0] + 0.01)
             for p in (waypoints[0], waypoints[-1])]
    # Mission mode: legs AUTOPILOT_TRACK_MARGIN_M beyond the clearance where the path allows
    # (the autopilots fly off them), the bare clearance where it does not.
    preferred = (world.height_map.inflated(free.clearance_m + AUTOPILOT_TRACK_MARGIN_M)
                 if mission.link.mode == "mission" else None)
    sparse = waypoints[thin_path(waypoints, free, corner_cut_m=AUTOPILOT_CORNER_CUT_M,
                                 approach=below[0], departure=below[1], preferred=preferred)]
    for label, checked in (("smoothed path", waypoints), ("mission waypoints", sparse)):
        if not free.path_free(checked):  # cannot happen: every stage only keeps free segments
            raise GcsPlannerError(
                f"{mission.name}: internal error: the {label} failed verification")
    clearance = measure_clearance(world, waypoints)
    mission_clearance = measure_clearance(world, sparse)
    timings["verify"], t = time.perf_counter() - t, time.perf_counter()
    v = mission.vehicle
    air = in_the_air(world)
    require_holdable(world, air["wind"], waypoints, "path's highest point")
    spacing = float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).max())
    timed = time_parameterize(waypoints, v.max_speed_m_s, v.max_climb_m_s, v.max_descent_m_s,
                              v.max_accel_m_s2, max_step_m=max(spacing, smoothing.resample_step_m),
                              start_speed_m_s=start_speed_m_s, **air)
    timings["timing"] = time.perf_counter() - t
    return dict(waypoints=waypoints, mission_waypoints=sparse, timed=timed,
                length_m=path_length(waypoints), min_clearance_m=clearance,
                mission_clearance_m=mission_clearance,
                smoothing_repaired_fraction=smooth.repaired_fraction, wind=air["wind"],
                timings=timings)


def with_candidate(world: World, result: PlanResult, name: str) -> PlanResult:
    """The same plan with another of its GA candidates chosen, smoothed, verified and timed
    (for flying the three candidates in turn, as the thesis's table does)."""
    candidate = next(c for c in result.candidates if c.name == name)
    finished = finish_plan(world, candidate.path)
    timings = {**result.timings_s, **finished.pop("timings")}
    return replace(result, **finished, chosen=name, timings_s=timings)


def _ga_params(world: World, cost: CostModel) -> GaParams:
    ga = world.mission.ga
    return GaParams(
        population=ga.population, generations=ga.generations, crossover_rate=ga.crossover_rate,
        mutation_rate=ga.mutation_rate, mutation_sigma_m=ga.mutation_sigma_m,
        selection=ga.selection, tournament_size=ga.tournament_size, elite=ga.elite,
        collision_penalty=ga.collision_penalty, cost=cost,
    )
