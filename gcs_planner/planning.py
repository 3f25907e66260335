"""The planning pipeline: RRT* -> genetic optimisation -> local search -> smoothing -> verify
-> time parameterisation. Pure computation on a loaded World; no I/O.

    result = plan_path(world, start, goal, seed=0)

RRT*, the GA and the local search plan with the vehicle's clearance plus smoothing.margin_m
(falling back to the bare clearance when only that connects start and goal), so the
Savitzky-Golay filter can round corners by up to the margin and stay clear. Every path that
leaves (the three candidates, the chosen one, the smoothed waypoints and the sparse mission
waypoints) passed the exact segment check of the vehicle-clearance map (world.free);
min_clearance_m is measured independently with HeightMap.distance on a dense resampling.
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from .core.genetic import OPERATORS, GaParams, evolve, path_costs
from .core.geometry import resample_polyline
from .core.heightmap import HeightMap, InflatedMap
from .core.rrt_star import RrtResult, alternative_routes, rrt_star
from .core.shortcut import local_search, path_length, shortcut
from .core.smoothing import smooth_path
from .core.thinning import thin_path
from .core.timing import TimedPath, time_parameterize
from .errors import GcsPlannerError, UnreachableGoalError
from .world import World, require_free

__all__ = ["Candidate", "PlanResult", "default_step_m", "measure_clearance", "plan_path"]

Progress = Callable[[str, float], None]
STAGES = ("rrt", "ga", "local_search", "smoothing", "verify", "timing")


@dataclass(frozen=True, eq=False)
class Candidate:
    """One of the thesis's three trajectories, after the local search; cost is the GA's
    (the length unless ga.weight_climb / weight_time are set)."""

    name: str
    path: np.ndarray
    length_m: float
    cost: float

    def to_json_dict(self) -> dict:
        return {"name": self.name, "length_m": round(self.length_m, 3),
                "cost": round(self.cost, 3), "path": np.round(self.path, 3).tolist()}


@dataclass(frozen=True, eq=False)
class PlanResult:
    """A verified plan.

    waypoints (N, 3): the final smoothed, verified path, map metres, about
    smoothing.resample_step_m apart. mission_waypoints (M, 3): the same path thinned to the
    few straight legs an autopilot flies in mission mode (each leg verified, within 0.5 m of
    the smoothed path). timed: the speed profile over exactly these waypoints. candidates:
    mutation, evolution, reproduction, each after the local search; chosen names the one of
    least cost, the shortest by default (tau = min(P, V, D)). rrt: the RRT* path, tree and
    stats. timings_s: seconds per stage and "total".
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
    planning_clearance_m: float = 0.0
    """Clearance RRT*, GA and local search kept: the vehicle's plus smoothing.margin_m, or
    the bare clearance when only that connects start and goal."""
    smoothing_repaired_fraction: float = 0.0
    ga_evaluations: int = 0

    @property
    def chosen_candidate(self) -> Candidate:
        return next(c for c in self.candidates if c.name == self.chosen)

    def to_json_dict(self) -> dict:
        """plan.json content (map-frame metres): see the README's Planning section."""
        return {
            "waypoints": np.round(self.waypoints, 3).tolist(),
            "mission_waypoints": np.round(self.mission_waypoints, 3).tolist(),
            "length_m": round(self.length_m, 3),
            "min_clearance_m": round(self.min_clearance_m, 3),
            "duration_s": round(self.timed.duration_s, 3),
            "candidates": [c.to_json_dict() for c in self.candidates],
            "chosen": self.chosen,
            "rrt": {
                "length_m": round(self.rrt.length_m, 3),
                "path": np.round(self.rrt.path, 3).tolist(),
                "stats": self.rrt.stats.to_json_dict(),
            },
            "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()},
            "seed": self.seed,
            "planning_clearance_m": round(self.planning_clearance_m, 3),
            "smoothing_repaired_fraction": round(self.smoothing_repaired_fraction, 4),
            "ga_evaluations": self.ga_evaluations,
            "timed": self.timed.to_json_dict(),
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
    stages advance (stages: rrt, ga, local_search, smoothing, verify, timing).
    Raises MissionError when start or goal is outside the map or not free with clearance,
    UnreachableGoalError when RRT* spends its budget (max_iterations, then up to
    planner.time_budget_s looking for a first solution) without reaching the goal.
    """
    mission = world.mission
    free = world.free
    start = require_free(world, "start", start)
    goal = require_free(world, "goal", goal)
    seed = mission.planner.seed if seed is None else int(seed)
    rng = np.random.default_rng(seed)
    report = progress or (lambda stage, fraction: None)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(stage: str, since: float) -> float:
        now = time.perf_counter()
        timings[stage] = now - since
        report(stage, 1.0)
        return now

    planner = mission.planner
    step = default_step_m(world)
    report("rrt", 0.0)

    def grow(space: InflatedMap) -> RrtResult:
        return rrt_star(
            space, start, goal, rng,
            max_iterations=planner.max_iterations, step_m=step, goal_bias=planner.goal_bias,
            radius_m=planner.radius_m, informed=planner.informed,
            time_budget_s=planner.time_budget_s, until_solution=space is free,
            progress=lambda f: report("rrt", f),
        )

    # Plan with the smoothing margin when start, goal and a path allow it, else with the
    # bare clearance; only that last attempt may run past max_iterations to a first solution.
    space = free
    if mission.smoothing.margin_m > 0:
        wide = _inflated(world.height_map, free.clearance_m + mission.smoothing.margin_m)
        if wide.points_free(np.stack([start, goal])).all():
            space = wide
    rrt = grow(space)
    if not rrt.success and space is not free:
        space = free
        rrt = grow(space)
    t = lap("rrt", clock)
    if not rrt.success:
        raise UnreachableGoalError(
            f"{mission.name}: no collision-free path from start to goal after "
            f"{rrt.stats.iterations} RRT* iterations ({rrt.stats.time_s:.2f} s, "
            f"{rrt.stats.nodes} nodes): the goal looks enclosed (or raise planner.time_budget_s)"
        )

    ga_settings = mission.ga
    seeds = [rrt.path, shortcut(rrt.path, space)]
    for route in alternative_routes(rrt, space, ga_settings.seed_routes, step, 2.0 * step / 3.0):
        seeds += [route, shortcut(route, space)]
    params = _ga_params(world)
    ga = evolve(space, seeds, rng, params)
    t = lap("ga", t)

    refined = []
    for k, name in enumerate(OPERATORS):
        report("local_search", k / len(OPERATORS))
        refined.append(local_search(ga.candidates[name][0], space,
                                    ga_settings.local_search_iterations))
    costs, _ = path_costs(refined, space, params)
    candidates = [Candidate(name, path, path_length(path), float(cost))
                  for name, path, cost in zip(OPERATORS, refined, costs)]
    chosen = min(candidates, key=lambda c: c.cost)
    t = lap("local_search", t)

    finished = _finish(world, chosen.path)
    for label, path in (("RRT* path", rrt.path),
                        *((f"candidate {c.name}", c.path) for c in candidates)):
        if not free.path_free(path):  # cannot happen: every stage only keeps free segments
            raise GcsPlannerError(f"{mission.name}: internal error: the {label} failed verification")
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
        planning_clearance_m=space.clearance_m,
        ga_evaluations=ga.evaluations,
    )


def _finish(world: World, path: np.ndarray) -> dict:
    """Smooth, thin, verify and time one path: the PlanResult fields that depend on it."""
    mission, free = world.mission, world.free
    timings: dict[str, float] = {}
    t = time.perf_counter()
    smoothing = mission.smoothing
    smooth = smooth_path(path, free, smoothing.resample_step_m, smoothing.window_m,
                         smoothing.polyorder)
    timings["smoothing"], t = time.perf_counter() - t, time.perf_counter()
    waypoints = smooth.points
    sparse = waypoints[thin_path(waypoints, free)]
    for label, checked in (("smoothed path", waypoints), ("mission waypoints", sparse)):
        if not free.path_free(checked):  # cannot happen: every stage only keeps free segments
            raise GcsPlannerError(f"{mission.name}: internal error: the {label} failed verification")
    clearance = measure_clearance(world, waypoints)
    timings["verify"], t = time.perf_counter() - t, time.perf_counter()
    v = mission.vehicle
    spacing = float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).max())
    timed = time_parameterize(waypoints, v.max_speed_m_s, v.max_climb_m_s, v.max_descent_m_s,
                              v.max_accel_m_s2, max_step_m=max(spacing, smoothing.resample_step_m))
    timings["timing"] = time.perf_counter() - t
    return dict(waypoints=waypoints, mission_waypoints=sparse, timed=timed,
                length_m=path_length(waypoints), min_clearance_m=clearance,
                smoothing_repaired_fraction=smooth.repaired_fraction, timings=timings)


def with_candidate(world: World, result: PlanResult, name: str) -> PlanResult:
    """The same plan with another of its GA candidates chosen, smoothed, verified and timed
    (for flying the three candidates in turn, as the thesis's table does)."""
    candidate = next(c for c in result.candidates if c.name == name)
    finished = _finish(world, candidate.path)
    timings = {**result.timings_s, **finished.pop("timings")}
    return replace(result, **finished, chosen=name, timings_s=timings)


_inflated_cache: "weakref.WeakKeyDictionary[HeightMap, dict[float, InflatedMap]]" = (
    weakref.WeakKeyDictionary())


def _inflated(height_map: HeightMap, clearance_m: float) -> InflatedMap:
    """height_map.inflate(clearance_m), kept while the height map lives (replanning reuses it)."""
    maps = _inflated_cache.setdefault(height_map, {})
    if clearance_m not in maps:
        maps[clearance_m] = height_map.inflate(clearance_m)
    return maps[clearance_m]


def _ga_params(world: World) -> GaParams:
    ga, v = world.mission.ga, world.mission.vehicle
    return GaParams(
        population=ga.population, generations=ga.generations, crossover_rate=ga.crossover_rate,
        mutation_rate=ga.mutation_rate, mutation_sigma_m=ga.mutation_sigma_m,
        selection=ga.selection, tournament_size=ga.tournament_size, elite=ga.elite,
        weight_length=ga.weight_length, weight_climb=ga.weight_climb,
        weight_time=ga.weight_time, collision_penalty=ga.collision_penalty,
        max_speed_m_s=v.max_speed_m_s, max_climb_m_s=v.max_climb_m_s,
        max_descent_m_s=v.max_descent_m_s,
    )
