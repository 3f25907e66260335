"""Mission mode's changes of course (a zone, clear_zone or goto), replanned from motion.

The autopilot flies its uploaded legs; the new plan begins with a head along them (from where
the vehicle is to the hand-over point ahead, verified again in the changed world), then the
route to the goal. Its items are uploaded while the vehicle flies (no take-off; the first new
waypoint, the hand-over point's, at the seq the autopilot is flying to now, so that whether it
keeps its current seq across the upload, as ArduPilot does, or starts over it flies on
towards the same point), read back, and made current. The head ends before the leg's
waypoint the autopilot is flying to, so the autopilot's current seq cannot move during the
upload. Where the vehicle is too near that waypoint the change waits until it has passed it;
where no head is free, or the vehicle passed the hand-over point before the upload was done,
the autopilot holds, and the route is planned and uploaded from the stop
(pause-upload-resume, said on the status). Where no path is left it holds there.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..core.geometry import arc_length, closest_point_on_polyline
from ..errors import GcsPlannerError, UnreachableGoalError
from ..link.clock import LoopSeconds, VehicleSeconds
from ..link.connection import ARDUPILOT
from ..link.mission import MissionItem
from ..plan.mission_items import ACCEPTANCE_RADIUS_M, airborne_mission_items
from ..plan.pipeline import PlanResult
from ..plan.replan import first_blocked_m, lead_for
from ..plan.world import World
from ..report.metrics import PlanSegment
from .backend import VehicleBackend, stopping_point
from .changes import Change
from .context import PHASE_S, FlightContext
from .replanning import free_head, plan_in_motion

PASS_MARGIN_M = 3.0
"""The head ends at least this far before the waypoint the autopilot flies to (past its
acceptance radius: the autopilot's current seq stays put during the upload)."""
WAIT_FOR_WAYPOINT_S = 30.0
"""Vehicle seconds a change may wait for the vehicle to pass the waypoint it is near."""
SETTLED_M_S = 0.3
_NAV = (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LAND)


@dataclass
class FlownMission:
    """The mission on the autopilot: its items and the plan waypoints they fly to."""

    items: list[MissionItem]
    waypoints: np.ndarray
    first_waypoint: int = 1
    """The waypoint the first NAV_WAYPOINT item flies to (1 from the ground; a replanned
    mission's hand-over point)."""
    upload_vehicle_s: float = 1.0
    """Vehicle seconds its upload and read-back took."""
    hold_world: World | None = None
    """While blocked: the world the hold's straight stop is checked in (matter and the zones
    it was flying among; the new zone is nearer than it can stop)."""
    waypoint_of_seq: list[int] = field(init=False)

    def __post_init__(self) -> None:
        target, nav = [], []
        k = self.first_waypoint
        for item in self.items:
            if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.seq > 0:
                nav.append(k)
                k += 1
            elif item.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                nav.append(0)
            elif item.command == mavlink.MAV_CMD_NAV_LAND:
                nav.append(len(self.waypoints) - 1)
            else:
                nav.append(-1)
        following = len(self.waypoints) - 1
        for wp in reversed(nav):  # a DO item's target: the next NAV item's
            following = wp if wp >= 0 else following
            target.append(following)
        self.waypoint_of_seq = target[::-1]

    @property
    def land_seq(self) -> int:
        return len(self.items) - 1

    def target(self, seq: int) -> int:
        """The waypoint the autopilot flies to while item seq is current."""
        return self.waypoint_of_seq[min(max(seq, 0), self.land_seq)]

    def seq_of(self, waypoint: int) -> int:
        """The NAV item's seq that flies to the waypoint."""
        return next(seq for seq, (item, wp) in enumerate(zip(self.items, self.waypoint_of_seq,
                                                              strict=True))
                    if wp == waypoint and item.command in _NAV and item.seq > 0)


STOP_LAG_S = 0.5
"""Vehicle seconds the autopilot flies on before its hold brakes (command, mode change, its
velocity loop's lag): part of the straight stop that must be clear."""


def straight_stop_clear(ctx: FlightContext, position: np.ndarray,
                        velocity: tuple[float, float, float], world: World | None = None) -> bool:
    """Does the autopilot's hold from here (it brakes straight along its velocity, at the
    mission's acceleration or harder) stay clear of matter with the clearance (in `world`,
    the flight's by default)?"""
    stop = np.array(stopping_point(position, velocity, STOP_LAG_S,
                                   ctx.mission.vehicle.max_accel_m_s2), dtype=np.float64)
    free = (ctx.world if world is None else world).free
    return bool(free.segments_free(np.asarray(position)[None], stop[None])[0])


async def replan_mission(ctx: FlightContext, backend: VehicleBackend, flown: FlownMission,
                         change: Change) -> tuple[bool, str]:
    """Carry out a checked change in mission mode (module docstring): (True, what it did), or
    (False, why not: the mission flies on unchanged)."""
    state = backend.state
    deadline = state.time_s + WAIT_FOR_WAYPOINT_S
    while True:
        assert state.position is not None
        here = state.position.copy()
        target = flown.target(state.mission_seq)
        if target == 0:
            return False, "the vehicle is still taking off: send it again once it flies"
        remaining = np.vstack([here[None], flown.waypoints[target:]])
        blocked_at = first_blocked_m(change.world, remaining)
        if change.kind == "zone" and blocked_at is None and ctx.blocked is None:
            ctx.world = change.world
            ctx.announce_zones()
            return True, f"{change.reason} is clear of the remaining path: no change"
        from_rest = ctx.paused or ctx.blocked is not None
        speed = 0.0 if from_rest else float(np.linalg.norm(state.velocity))
        latency = flown.upload_vehicle_s * 1.5 + (
            0.0 if ctx.clock.is_virtual() else ctx.replan_wall_s * ctx.clock.speedup)
        lead = lead_for(speed, latency, ctx.mission.smoothing.window_m)
        to_waypoint = float(np.linalg.norm(flown.waypoints[target] - here))
        room = to_waypoint - PASS_MARGIN_M - ACCEPTANCE_RADIUS_M
        if from_rest or room >= lead.shortest_m:
            break
        if target == len(flown.waypoints) - 1 or state.time_s > deadline:
            return await _hold_and_replan(ctx, backend, flown, change, "too near the goal "
                                          "or the next waypoint to turn away in motion")
        if blocked_at is not None and blocked_at < to_waypoint + lead.lead_m + 2.0 * speed:
            return await _hold_and_replan(ctx, backend, flown, change,
                                          "too near ahead to turn away")
        seq = state.mission_seq
        await backend.wait_until(lambda: state.mission_seq != seq,  # noqa: B023
                                 "the vehicle passing its next waypoint", PHASE_S)
    # The zone beyond the waypoint the autopilot flies to: it flies on to it unchanged and the
    # new route begins there (changing its current waypoint makes ArduPilot re-initialise
    # its waypoint controller from its stopping point: it slowed from 8 to 2.5 m/s).
    keep = not from_rest and target < len(flown.waypoints) - 1 and (
        blocked_at is None or blocked_at > to_waypoint + ACCEPTANCE_RADIUS_M + PASS_MARGIN_M)
    plan: PlanResult | None = None
    head = flown.waypoints[target][None]
    if keep:
        try:
            plan = await plan_in_motion(ctx, change, head, speed)
        except GcsPlannerError:
            plan = None
        # The corner the autopilot cuts there, between the old leg and the new one, was
        # verified by neither plan: checked here, else the hand-over goes on the current leg.
        if plan is None or not _corner_clear(change.world, here, plan.mission_waypoints[:2]):
            keep, plan = False, None
    if plan is None:
        ahead = here[None] if from_rest else free_head(
            change.world, remaining, 0.0, min(lead.lead_m, room), lead.shortest_m)
        if ahead is None:
            return await _hold_and_replan(ctx, backend, flown, change,
                                          "too near ahead to turn away")
        head = ahead
        try:
            plan = await plan_in_motion(ctx, change, head, speed)
        except UnreachableGoalError as exc:
            return await _no_path(ctx, backend, flown, change, str(exc))
        except GcsPlannerError as exc:
            if change.kind == "goto":
                return False, str(exc)
            return await _hold_and_replan(ctx, backend, flown, change, str(exc))
    remaining_m = float(arc_length(remaining)[-1])
    extra = plan.length_m - remaining_m
    if change.kind == "clear_zone" and ctx.blocked is None and extra > -1.0:
        ctx.world = change.world
        ctx.announce_zones()
        return True, f"{change.reason}: the path is as short as any: no change"
    head_m = float(arc_length(head)[-1]) if len(head) > 1 else 0.0
    if keep:
        extra = plan.length_m + to_waypoint - remaining_m
    ctx.say(f"{change.reason}: uploading the new route in flight; it begins "
            + (f"at the waypoint the autopilot flies to (item {flown.seq_of(target)}, "
               f"{to_waypoint:.0f} m ahead)" if keep else
               f"{head_m:.0f} m ahead on the current leg (item {state.mission_seq})"))
    try:
        done = await _upload_and_switch(ctx, backend, flown, change, plan, head_m, from_rest,
                                        flown.items[flown.seq_of(target)] if keep else None)
    except GcsPlannerError as exc:
        return False, f"the new mission could not be uploaded ({exc}): the old one flies on"
    if done is None:
        return await _hold_and_replan(ctx, backend, flown, change,
                                      "the vehicle passed the hand-over point during the upload")
    latency_s = done - change.received_wall_s
    ctx.replan_wall_s = max(0.5 * ctx.replan_wall_s + 0.5 * latency_s, latency_s)
    was_blocked, ctx.blocked = ctx.blocked, None
    flown.hold_world = None
    lead_in = None
    if keep:
        assert backend.state.position is not None
        lead_in = backend.state.position[None]
    _record(ctx, change, plan, latency_s, extra, backend.state.time_s, lead_in)
    lead_text = "from the hold" if from_rest else "in motion"
    if change.kind == "goto":
        return True, (f"goto: replanned to {', '.join(f'{v:g}' for v in change.goal)} "
                      f"{lead_text}, mission uploaded in flight, {plan.length_m:.0f} m, "
                      f"{latency_s * 1000:.0f} ms")
    where = (f"crosses the path at {blocked_at:.0f} m" if blocked_at is not None
             else "frees the way" if was_blocked is None else "opens a way")
    return True, (f"{change.reason} {where}: replanned {lead_text}, mission uploaded in "
                  f"flight, {extra:+.0f} m, {latency_s * 1000:.0f} ms")


CORNER_CUT_M = 6.0
"""How far before and after a kept waypoint the chord an autopilot may cut there is checked
(past its acceptance radius and PX4's trajectory rounding)."""


def _corner_clear(world: World, here: np.ndarray, corner_and_next: np.ndarray) -> bool:
    """Is the chord across the corner at corner_and_next[0] (arriving from `here`, leaving
    towards corner_and_next[1]) free, so that a cut corner stays clear?"""
    corner, after = corner_and_next
    inbound, outbound = corner - here, after - corner
    d = min(CORNER_CUT_M, 0.5 * float(np.linalg.norm(inbound)),
            0.5 * float(np.linalg.norm(outbound)))
    if d <= 0.0:
        return True
    a = corner - inbound / np.linalg.norm(inbound) * d
    b = corner + outbound / np.linalg.norm(outbound) * d
    return bool(world.free.segments_free(a[None], b[None])[0])


async def _upload_and_switch(ctx: FlightContext, backend: VehicleBackend, flown: FlownMission,
                             change: Change, plan: PlanResult, head_m: float,
                             from_rest: bool, keep: MissionItem | None = None) -> float | None:
    """Upload the new plan's items while flying, read them back, make the hand-over waypoint
    current (in mission mode unless paused): the wall time that was done, or None when the
    vehicle passed it first (the old mission is then flying again). keep: the current item,
    kept as it is at its seq; the plan begins at its waypoint."""
    state = backend.state
    waypoints = plan.mission_waypoints
    at_seq = max(state.mission_seq, 1)
    if keep is not None:
        first = 0
        items = airborne_mission_items(plan, ctx.mission, backend.flavor, 1, keep.seq + 1,
                                       state.home_amsl_m, state.home_floor_m)
        items[keep.seq] = keep
    else:
        s_wp = closest_point_on_polyline(plan.timed.points, waypoints).s_m
        beyond = np.flatnonzero(s_wp >= head_m - 1e-6)
        first = max(int(beyond[0]) if len(beyond) else len(waypoints) - 1, 1)
        items = airborne_mission_items(plan, ctx.mission, backend.flavor, first, at_seq,
                                       state.home_amsl_m, state.home_floor_m)
    new = FlownMission(items, waypoints, first)
    t0 = state.time_s
    old_items = flown.items
    try:
        await backend.upload_mission(items)
    except GcsPlannerError:
        await backend.upload_mission(old_items)  # the mission flown, as it was
        raise
    assert state.position is not None
    ahead = _first_waypoint_ahead(change.world, waypoints, state.position, first)
    if ahead is None:
        await backend.upload_mission(old_items)
        await backend.set_current_item(max(state.mission_seq, 1))
        return None
    # ArduPilot keeps its current seq across the upload and restarts a leg made current again;
    # PX4 starts the new mission over (its MISSION_CURRENT may not say so yet): always set.
    if backend.flavor != ARDUPILOT or state.mission_seq != new.seq_of(ahead):
        await backend.set_current_item(new.seq_of(ahead))
    if not from_rest and not backend.is_mode("mission"):
        await backend.set_mode("mission", PHASE_S)
    done = time.perf_counter()
    new.upload_vehicle_s = max(state.time_s - t0, 0.1)
    flown.items, flown.waypoints, flown.first_waypoint = new.items, new.waypoints, first
    flown.upload_vehicle_s = new.upload_vehicle_s
    flown.waypoint_of_seq = new.waypoint_of_seq
    return done


def _first_waypoint_ahead(world: World, waypoints: np.ndarray, here: np.ndarray,
                          first: int) -> int | None:
    """The first waypoint from `first` on that the vehicle has not reached yet and can fly
    to straight from here, free in the world."""
    s = arc_length(waypoints)
    s_here = float(closest_point_on_polyline(waypoints, here[None]).s_m[0])
    for k in range(first, len(waypoints)):
        if k == 0:  # the kept waypoint, which the new path begins at: ahead unless reached
            if float(np.linalg.norm(waypoints[0] - here)) > ACCEPTANCE_RADIUS_M + 0.5:
                return 0
            continue
        if s[k] - s_here <= ACCEPTANCE_RADIUS_M + 0.5:
            continue
        if bool(world.free.segments_free(here[None], waypoints[k][None])[0]):
            return k
        return None
    return None


def _record(ctx: FlightContext, change: Change, plan: PlanResult, latency_s: float,
            extra_m: float | None, at_s: float, lead_in: np.ndarray | None = None) -> None:
    """The new plan flown from now; lead_in: the points the vehicle flies through before the
    plan's start (on its old leg to the kept waypoint), part of the segment judged."""
    ctx.keep_first_segment()
    ctx.world, ctx.goal, ctx.plan = change.world, change.goal, plan
    segment = PlanSegment.of(len(ctx.recorder.t_s), plan, change.goal, reason=change.reason,
                             at_s=at_s, latency_s=latency_s, extra_m=extra_m)
    if lead_in is not None:
        stretch_m = float(np.linalg.norm(plan.waypoints[0] - lead_in[-1]))
        speed = max(float(plan.timed.speed_m_s[0]), 0.5)
        segment = dataclasses.replace(
            segment, planned=np.vstack([lead_in, plan.waypoints]), planned_t_s=None,
            planned_duration_s=(segment.planned_duration_s or 0.0) + stretch_m / speed)
    ctx.segments.append(segment)
    ctx.announce_plan()


async def _hold_and_replan(ctx: FlightContext, backend: VehicleBackend, flown: FlownMission,
                           change: Change, why: str) -> tuple[bool, str]:
    """Pause-upload-resume: hold (once the straight stop is clear of what the mission flew
    among), plan from the stop, upload, fly on."""
    state = backend.state
    ctx.warn(f"{change.reason}: {why}: holding to upload the new route (pause-upload-resume)")
    before = ctx.world
    while True:
        assert state.position is not None
        if straight_stop_clear(ctx, state.position, state.velocity, before):
            break
        await state.changed(ctx.clock.loop_s(VehicleSeconds(0.1), LoopSeconds(0.05)))
    paused = ctx.paused
    ctx.paused = True  # the mission loop holds and stays so until we resume
    try:
        await backend.set_mode("hold", PHASE_S)
        await backend.wait_until(lambda: float(np.linalg.norm(state.velocity)) <= SETTLED_M_S,
                                 "the vehicle stopped in its hold", PHASE_S)
        assert state.position is not None
        here = state.position.copy()
        try:
            plan = await plan_in_motion(ctx, change, here[None], 0.0)
        except UnreachableGoalError as exc:
            ctx.paused = paused
            return await _no_path(ctx, backend, flown, change, str(exc))
        except GcsPlannerError as exc:
            if change.kind == "goto":
                return False, f"goto refused: {exc}"
            ctx.world = change.world
            ctx.blocked = f"{change.reason}: no route from the hold: {exc}"
            return True, f"{ctx.blocked}: holding (clear_zone, goto or abort)"
        done = await _upload_and_switch(ctx, backend, flown, change, plan, 0.0, True)
        assert done is not None, "a vehicle at rest does not pass its hand-over point"
        if not paused:
            await backend.set_mode("mission", PHASE_S)
    finally:
        ctx.paused = paused
    latency_s = done - change.received_wall_s
    ctx.blocked = None
    _record(ctx, change, plan, latency_s, None, state.time_s)
    return True, (f"{change.reason}: {why}: held, uploaded the new route and resumed "
                  f"(pause-upload-resume), {plan.length_m:.0f} m to go, "
                  f"{latency_s * 1000:.0f} ms")


async def _no_path(ctx: FlightContext, backend: VehicleBackend, flown: FlownMission,
                   change: Change, why: str) -> tuple[bool, str]:
    if change.kind == "goto":
        return False, f"goto refused: {why}"
    flown.hold_world = ctx.world
    ctx.world = change.world
    ctx.blocked = f"{change.reason} leaves no path to the goal"
    ctx.announce_zones()
    return True, (f"{ctx.blocked}: holding, outside every zone (clear_zone, goto or abort): "
                  f"{why}")
