"""Changes to the world in flight (a `zone`, a `clear_zone`, a `goto`), replanned from motion.

A change is checked first (world_change: a zone over the vehicle or the goal, an unknown id,
a goal that cannot be flown to are refused, the flight unchanged). In offboard the vehicle
flies on while the new path is planned from where it will be (plan.replan: the old path's
head, then a route to the goal); the follow loop takes the new path over at its next
position (take_handover), in motion. Where no head is free (the zone is nearer than the
vehicle can turn away) the follower brakes on its path and replans from the stop; where no
path is left at all it holds there, outside every zone, until a clear_zone, goto or abort.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time

import numpy as np

from ..core.controller import PathFollower
from ..core.geometry import arc_length, point_at
from ..errors import GcsPlannerError, MissionError, UnreachableGoalError
from ..mqtt.protocol import ClearZone, Command, GeoGoal, Goto, Zone
from ..plan.pipeline import PlanResult
from ..plan.replan import bare_goal_field, first_blocked_m, head_of, lead_for, replan_path
from ..plan.world import (
    World,
    follower_settings,
    place_zone,
    point_on_map,
    require_free,
    with_zones,
    zone_holds,
)
from ..report.metrics import PlanSegment
from .changes import Change, Handover
from .context import FlightContext
from .tuning import offboard_velocity_gain

HANDOVER_WAIT_S = 5.0
"""Wall seconds a planned hand-over waits for the follow loop to take it (it does at the next
position, a few tens of milliseconds)."""
HANDOVER_TRIES = 3
"""Plans a hand-over may take before the vehicle passes it (each with twice the lead)."""
HANDOVER_SPEED_SHARE = 0.95
"""A new plan must begin at this share of the speed the vehicle flies at, or the old plan slows
to (slowing_to), at least: one that begins slower brakes late into its first corner."""
SLOWING_S = 1.0
"""A new plan may begin as slow as the old one gets this many seconds ahead (slowing_to)."""
LATENCY_GUESS_S = 0.15
"""Wall seconds a replan is expected to take before the first has been measured."""


def path_follower(ctx: FlightContext, plan: PlanResult, flavor: str) -> PathFollower:
    settings = dataclasses.replace(follower_settings(ctx.mission),
                                   velocity_gain=offboard_velocity_gain(flavor))
    return PathFollower(plan.timed.points, plan.timed.speed_m_s, settings)


def world_change(ctx: FlightContext, command: Command, here: np.ndarray | None) -> Change:
    """The change a command makes, checked against the vehicle at `here`; MissionError (why)
    when it is refused."""
    world = ctx.world
    match command:
        case Zone(settings=settings):
            if settings.geographic and world.place is None and \
                    world.mission.home == type(world.mission.home)():
                raise MissionError("WGS84 corners need a map placed on Earth")
            zone = place_zone(world, settings)
            for label, point in (("the vehicle", here), ("the goal", ctx.goal)):
                if point is not None and zone_holds(world, zone, point):
                    raise MissionError(f"zone {zone.id} holds {label} (within the "
                                       f"{world.free.clearance_m:g} m clearance of it)")
            zones = [z for z in world.zones if z.id != zone.id] + [zone]
            return Change(f"zone {zone.id}", with_zones(world, zones), ctx.goal, zone)
        case ClearZone(id=zone_id):
            if all(z.id != zone_id for z in world.zones):
                known = ", ".join(z.id for z in world.zones) or "none"
                raise MissionError(f"no zone {zone_id!r} (zones: {known})")
            zones = [z for z in world.zones if z.id != zone_id]
            return Change(f"clear_zone {zone_id}", with_zones(world, zones), ctx.goal)
        case Goto(goal=goal):
            if isinstance(goal, GeoGoal):
                goal = point_on_map(world, goal.lat_deg, goal.lon_deg, goal.height_m)
            return Change("goto", world, require_free(world, "goto goal", goal))
    raise MissionError("not a change of the world")


def take_handover(ctx: FlightContext, follower: PathFollower, sample: int) -> PathFollower:
    """The follower to fly from now: the waiting hand-over's, if it is still ahead of the
    reference on the path it was planned from (else it is dropped, stale); sample: the
    recorded sample its segment begins at."""
    handover, ctx.handover = ctx.handover, None
    if handover is None:
        return follower
    moved = follower.s_ref_m - handover.s_from_m
    if handover.old is not follower or moved > handover.head_m - 0.5:
        handover.taken.set()  # stale: taken_wall_s stays None
        return follower
    handover.follower.take_over(follower, moved)
    ctx.keep_first_segment()
    change = handover.change
    ctx.world, ctx.goal, ctx.plan = change.world, change.goal, handover.plan
    handover.taken_wall_s = time.perf_counter()
    segment = PlanSegment.of(sample, handover.plan, change.goal, reason=change.reason,
                             at_s=follower._last_t,
                             latency_s=handover.taken_wall_s - change.received_wall_s,
                             extra_m=handover.extra_m)
    ctx.segments.append(segment)
    handover.taken.set()
    return handover.follower


def remaining_path(follower: PathFollower) -> np.ndarray:
    """The follower's path from its reference point to its end."""
    s_ref = follower.s_ref_m
    later = follower.points[follower.s_m > s_ref]
    return np.vstack([point_at(follower.points, follower.s_m, s_ref)[None], later])


async def replan_in_motion(ctx: FlightContext, flavor: str, change: Change) -> tuple[bool, str]:
    """Offboard: carry out a checked change (see the module docstring): (True, what it did),
    or (False, why not: the flight goes on unchanged)."""
    follower = ctx.follower
    assert follower is not None, "set by the follow loop before any command is obeyed"
    remaining = remaining_path(follower)
    blocked_at = first_blocked_m(change.world, remaining)
    if change.kind == "zone" and blocked_at is None and ctx.blocked is None:
        ctx.world = change.world
        ctx.announce_zones()
        return True, f"{change.reason} is clear of the remaining path: no change"
    from_rest = ctx.paused or ctx.blocked is not None or follower.braking
    speed = 0.0 if from_rest else follower.reference_speed_m_s
    latency_vehicle_s = 0.0 if ctx.clock.is_virtual() else ctx.replan_wall_s * ctx.clock.speedup
    window = ctx.mission.smoothing.window_m
    remaining_m = float(arc_length(remaining)[-1])
    slow_down_m = 0.0  # more lead for a path whose start is slower than the vehicle
    for attempt in range(HANDOVER_TRIES):
        lead = lead_for(speed, latency_vehicle_s * 2 ** attempt, window)
        s_from = follower.s_ref_m
        head = follower.reference_point[None] if from_rest else free_head(
            change.world, follower.points, s_from, lead.lead_m + slow_down_m, lead.shortest_m)
        if head is None:
            return _stop_and_replan(ctx, change, "too near ahead to turn away")
        try:
            plan = await plan_in_motion(ctx, change, head, speed)
        except UnreachableGoalError as exc:
            return _no_path(ctx, change, str(exc))
        except GcsPlannerError as exc:
            if change.kind == "goto":
                return False, str(exc)
            return _stop_and_replan(ctx, change, str(exc))
        start_m_s = float(plan.timed.speed_m_s[0])
        if not from_rest and start_m_s < HANDOVER_SPEED_SHARE * slowing_to(follower, speed) - 0.1:
            # The new path turns sooner after the hand-over than the vehicle can slow down for:
            # a longer head, or (none free) brake on the old path and replan from there.
            if attempt == HANDOVER_TRIES - 1:
                return _stop_and_replan(ctx, change, "the way round turns sooner than the "
                                        "vehicle can slow down")
            accel = ctx.timing_limits.get("max_accel_m_s2", ctx.mission.vehicle.max_accel_m_s2)
            slow_down_m += (speed ** 2 - start_m_s ** 2) / (2.0 * accel)
            continue
        extra = plan.length_m - (remaining_m if change.kind != "goto" else plan.length_m)
        if change.kind == "clear_zone" and ctx.blocked is None and extra > -1.0:
            ctx.world = change.world
            ctx.announce_zones()
            return True, f"{change.reason}: the path is as short as any: no change"
        handover = Handover(change, plan, path_follower(ctx, plan, flavor), follower, s_from,
                            float(arc_length(head)[-1]) if len(head) > 1 else 1e9, extra)
        ctx.handover = handover
        try:
            await asyncio.wait_for(handover.taken.wait(), HANDOVER_WAIT_S)
        except TimeoutError:
            ctx.handover = None
        if handover.taken_wall_s is not None:
            latency = handover.taken_wall_s - change.received_wall_s
            ctx.replan_wall_s = max(0.5 * ctx.replan_wall_s + 0.5 * latency, latency)
            was_blocked, ctx.blocked = ctx.blocked, None
            ctx.announce_plan()
            where = (f"crosses the path at {blocked_at:.0f} m" if blocked_at is not None
                     else "frees the way" if was_blocked is None else "opens a way")
            what = "replanned" if change.kind != "goto" else "replanned to " + ", ".join(
                f"{v:g}" for v in change.goal)
            lead_text = "from the hold" if from_rest else "in motion"
            if change.kind == "goto":
                return True, f"goto: {what} {lead_text}, {plan.length_m:.0f} m, " \
                             f"{latency * 1000:.0f} ms"
            return True, (f"{change.reason} {where}: {what} {lead_text}, {extra:+.0f} m, "
                          f"{latency * 1000:.0f} ms")
        if ctx.follower is not follower or ctx.aborted:
            return False, "the flight changed course meanwhile (abort, return): not replanned"
        ctx.replan_wall_s *= 2.0
    return _stop_and_replan(ctx, change, "the vehicle passed each hand-over before it was ready")


def slowing_to(follower: PathFollower, speed_m_s: float) -> float:
    """The least speed the old plan flies over the next SLOWING_S from its reference: in a
    corner's braking the new plan may begin that slow without a jolt."""
    s0 = follower.s_ref_m
    ahead = (follower.s_m > s0) & (follower.s_m <= s0 + max(speed_m_s * SLOWING_S, 1.0))
    share = speed_m_s / max(float(np.interp(s0, follower.s_m, follower.speed_m_s)), 1e-6)
    least = float(follower.speed_m_s[ahead].min()) * share if ahead.any() else speed_m_s
    return min(speed_m_s, least)


def free_head(world: World, points: np.ndarray, s_from: float, lead_m: float,
              shortest_m: float) -> np.ndarray | None:
    """The longest head of the polyline from s_from, lead_m down to shortest_m long, that is
    free in the new world."""
    for lead in (lead_m, 0.5 * (lead_m + shortest_m), shortest_m):
        head = head_of(points, s_from, lead)
        if world.free.path_free(head) and bool(world.free.points_free(head[-1:])[0]):
            return head
    return None


async def plan_in_motion(ctx: FlightContext, change: Change, head: np.ndarray,
                speed: float) -> PlanResult:
    """replan_path off the loop (FlightContext.off_the_loop), with the goal's field."""
    field = await goal_field_for(ctx, change.world, change.goal)
    world = change.world  # timed as the first plan was: the follower's limits stay the vehicle's
    if ctx.timing_limits:
        m = world.mission  # (values of the vehicle's own validated fields: no re-validation)
        world = dataclasses.replace(world, mission=m.model_copy(
            update={"vehicle": m.vehicle.model_copy(update=ctx.timing_limits)}))
    return await ctx.off_the_loop(replan_path, world, change.goal, head, speed, field)


async def goal_field_for(ctx: FlightContext, world: World, goal: np.ndarray) -> np.ndarray:
    """The bare map's goal field for replans to `goal`, computed once per goal (the flight
    computes the mission goal's before the take-off)."""
    key = tuple(float(v) for v in goal)
    if key not in ctx.goal_fields:
        ctx.goal_fields[key] = await ctx.off_the_loop(bare_goal_field, world, goal)
    return ctx.goal_fields[key]


def _stop_and_replan(ctx: FlightContext, change: Change, why: str) -> tuple[bool, str]:
    """The fallback: brake on the path, hold, replan from there (the follow loop's)."""
    ctx.world = change.world
    ctx.replan_goal = change.goal
    ctx.replan_reason = change.reason
    return True, f"{change.reason}: {why}: stopping on the path, then replanning from there"


def _no_path(ctx: FlightContext, change: Change, why: str) -> tuple[bool, str]:
    if change.kind == "goto":
        return False, f"goto refused: {why}"
    ctx.world = change.world
    ctx.blocked = f"{change.reason} leaves no path to the goal"
    ctx.announce_zones()
    return True, (f"{ctx.blocked}: holding on the path, outside every zone (clear_zone, goto "
                  f"or abort): {why}")
