"""Replanning from motion: a new verified path that begins where the vehicle is going, taken
over without stopping.

The vehicle keeps following its verified path while the new one is planned, so the new path
begins with a head: the old path from the reference point to the hand-over point `lead_m`
ahead (already flown through, verified again here against the changed world). From the
hand-over point the global guidance route to the goal (on the bare clearance or the smoothing
margin, chosen as the first plan chooses), shortcut and tightened by the local search, is
joined to the head; the whole is smoothed (the junction rounded like any corner), thinned,
verified and timed from the reference's speed. RRT* and the GA are left out: on the 700 x 450
maps of bench/replan_bench.py the flown replans are within 2 % of a fresh full plan from the
same state (median 1.000), in a tenth of its time. Pure computation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..core.geometry import arc_length, point_at
from ..core.guidance import connected, goal_field
from ..core.rrt_star import RrtResult, RrtStats
from ..core.shortcut import local_search, path_length, shortcut
from ..errors import PlanningBudgetError, UnreachableGoalError
from .pipeline import (
    Candidate,
    GuidanceStats,
    PlanResult,
    finish_plan,
    guided_route,
    objective_model,
)
from .world import World, require_free

__all__ = ["LOCAL_SEARCH_SWEEPS", "bare_goal_field", "head_of", "replan_path",
           "first_blocked_m"]

ROUTE_WEIGHT = 1.2
"""The guidance search's heuristic weight in a replan (the first plan's is 1.03): a weighted
search expands fewer nodes where many ways nearly tie, as on the dense district maps."""
MARGIN_EFFORT = 2.0
"""A replan's search with the smoothing margin may expand this many times the bare
clearance's search, no more (then the bare route is taken): on the dense district maps the
margin's search flooded the map for 130 ms to find no route within 1 % of the bare one's."""
LOCAL_SEARCH_SWEEPS = 20
"""Local-search sweeps on the replanned route (the full pipeline's GA candidates get
ga.local_search_iterations)."""


def head_of(points: np.ndarray, s_from_m: float, lead_m: float) -> np.ndarray:
    """The polyline's piece from arc length s_from_m to s_from_m + lead_m (clipped to its
    end), its end points interpolated: (K >= 2, 3)."""
    s = arc_length(points)
    end = min(s_from_m + lead_m, float(s[-1]))
    inside = (s > s_from_m) & (s < end)
    ends = point_at(points, s, np.array([s_from_m, end]))
    return np.vstack([ends[:1], points[inside], ends[1:]])


def first_blocked_m(world: World, points: np.ndarray) -> float | None:
    """Arc length along the polyline to the start of its first segment that is not free in
    the world (None: all free)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return None
    bad = np.flatnonzero(~world.free.segments_free(p[:-1], p[1:]))
    if len(bad) == 0:
        return None
    s = arc_length(p)
    k = int(bad[0])  # where on that segment, to a metre (a mission leg may be long)
    along = np.arange(0.0, s[k + 1] - s[k] + 1.0, 1.0)
    direction = (p[k + 1] - p[k]) / max(float(s[k + 1] - s[k]), 1e-9)
    blocked = np.flatnonzero(~world.free.points_free(p[k] + along[:, None] * direction))
    return float(s[k] + (along[blocked[0]] if len(blocked) else 0.0))


def bare_goal_field(world: World, goal: np.ndarray) -> np.ndarray:
    """The guidance's goal field on the map without its zones: zones only add matter, so it
    bounds the way to the goal from below whatever zones come and go, and one computed
    before the flight serves every replan to that goal (on env1-4 it is 50-65 ms of a
    replan's 60-90)."""
    return goal_field(world.bare_height_map.inflated(world.free.clearance_m),
                      np.asarray(goal, dtype=np.float64))


def replan_path(world: World, goal: np.ndarray, head: np.ndarray,
                start_speed_m_s: float = 0.0, field: np.ndarray | None = None) -> PlanResult:
    """A verified plan that begins with `head` (K >= 1 points: one is planning from rest)
    and ends at the goal, timed from start_speed_m_s; `field`: a goal field for the search
    (bare_goal_field's; None: computed here, on the world with its zones). Raises
    UnreachableGoalError when the hand-over point and the goal are not connected (an exact
    search), MissionError when the goal or the hand-over point is not free,
    PlanningBudgetError when the guidance finds no route within its expansions."""
    clock = time.perf_counter()
    head = np.atleast_2d(np.asarray(head, dtype=np.float64))
    handover = require_free(world, "hand-over point", head[-1])
    goal = require_free(world, "goal", goal)
    if len(head) > 1 and not world.free.path_free(head):
        raise PlanningBudgetError("the path ahead up to the hand-over point is not free")
    free = world.free
    if not connected(free, handover, goal):
        raise UnreachableGoalError(
            f"no collision-free path joins ({handover[0]:.1f}, {handover[1]:.1f}, "
            f"{handover[2]:.1f}) and the goal with {free.clearance_m:g} m clearance (an exact "
            "search of every map cell)")
    cost = objective_model(world)
    if field is None:
        field = goal_field(free, goal)
    found, space = guided_route(world, handover, goal, cost, field, weight=ROUTE_WEIGHT,
                                 margin_effort=MARGIN_EFFORT)
    if found.path is None:
        raise PlanningBudgetError(
            f"no route found within planner.guidance_expansions "
            f"({world.mission.planner.guidance_expansions}), though one exists")
    route = local_search(shortcut(found.path, space), space, LOCAL_SEARCH_SWEEPS)
    guidance_s = time.perf_counter() - clock
    joined = np.vstack([head[:-1], route]) if len(head) > 1 else route
    finished = finish_plan(world, joined, start_speed_m_s)
    timings = {"guidance": guidance_s, **finished.pop("timings")}
    timings["total"] = time.perf_counter() - clock
    length = path_length(route)
    candidate = Candidate("route1", route, length, float(cost.path_cost(route)),
                          finished["timed"].duration_s, 0.0, 0.0, "guidance")
    chain = RrtResult(route, length, route, np.arange(-1, len(route) - 1),
                      arc_length(route), RrtStats(0, 0.0, len(route), None, False, 0.0))
    return PlanResult(**finished, candidates=(candidate,), chosen="route1", rrt=chain,
                      timings_s=timings, seed=world.mission.planner.seed,
                      objective=cost.objective,
                      guidance=GuidanceStats(found.expansions, found.stride, found.layers, 1,
                                             found.budget_hit),
                      planning_clearance_m=space.clearance_m)


@dataclass(frozen=True)
class Lead:
    """How far ahead of the reference the new path takes over."""

    lead_m: float
    shortest_m: float
    """The least lead worth trying: what the vehicle flies while the plan is made."""


def lead_for(speed_m_s: float, latency_vehicle_s: float, window_m: float) -> Lead:
    """The hand-over lead at this speed: twice the expected planning time flown (so the plan
    is ready before the vehicle gets there), at least a smoothing window (so the junction's
    rounding keeps off the vehicle); the shortest: once that time, plus a few metres."""
    flown = speed_m_s * latency_vehicle_s
    shortest = flown + max(0.5 * speed_m_s, 2.0)
    return Lead(max(2.0 * flown + speed_m_s, window_m, shortest), shortest)
