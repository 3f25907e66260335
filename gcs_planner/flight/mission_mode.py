"""Mission mode: the plan uploaded as the autopilot's own mission (verified by reading it
back), started, and watched to its landing; a pause holds the autopilot, a lost link is ridden
out while the vehicle flies on by itself. A pause and an abort hold once the autopilot's straight
stop is clear of matter; an abort then flies a verified return to the start in offboard."""

from __future__ import annotations

import numpy as np

from ..errors import FlightError
from ..link.clock import LoopSeconds, VehicleSeconds
from ..plan.mission_items import plan_mission_items
from .backend import VehicleBackend
from .context import PHASE_S, FlightContext
from .landing import landed, not_continued
from .mission_replan import FlownMission, replan_mission, straight_stop_clear
from .offboard import ENDS, SETTLED_SPEED_M_S, follow, land_here, return_to_start
from .outage import ride_out_outage


async def fly_mission(ctx: FlightContext, backend: VehicleBackend, start: np.ndarray) -> None:
    state = backend.state
    plan = ctx.require_plan()
    items = plan_mission_items(plan, ctx.mission, backend.flavor,
                               state.home_amsl_m, state.home_floor_m)
    ctx.status("upload")
    t0 = state.time_s
    await backend.upload_mission(items)
    flown = FlownMission(items, plan.mission_waypoints,
                         upload_vehicle_s=max(state.time_s - t0, 0.1))
    ctx.say(f"mission uploaded and verified: {len(items)} items")
    ctx.status("takeoff")
    ctx.record_from(backend, "mission", float(start[2]))
    await backend.start_mission(float(start[2]), PHASE_S)
    ctx.say("flying the mission")
    ctx.on_change = lambda change: replan_mission(ctx, backend, flown, change)
    try:
        await _watch_mission(ctx, backend, flown)
    finally:
        ctx.on_change = None


async def _watch_mission(ctx: FlightContext, backend: VehicleBackend,
                         flown: FlownMission) -> None:
    """Until the mission's last waypoint (its NAV_LAND current; a change of course replaces
    the mission and flown with it), then watch the landing."""
    state = backend.state
    deadline = ctx.flight_deadline()
    deadline_plan = ctx.plan
    held = False  # a pause's (or a block's) hold commanded
    while state.mission_seq < flown.land_seq:
        if ctx.plan is not deadline_plan:  # replanned in flight: four times the new plan
            deadline, deadline_plan = ctx.flight_deadline(), ctx.plan
        holding = ctx.paused or ctx.blocked is not None
        if holding != held and not state.link_lost and state.position is not None:
            # A pause holds once the autopilot's straight stop is clear (the mission flies on,
            # verified, until then); a resume flies the mission on.
            world = flown.hold_world if ctx.blocked is not None else None
            if not held and straight_stop_clear(ctx, state.position, state.velocity, world):
                await ctx.safe(backend.set_mode("hold", PHASE_S))
                held = True
            elif held:
                await ctx.safe(backend.set_mode("mission", PHASE_S))
                held = False
        if ctx.aborted:
            ctx.on_change = None
            await abort_mission(ctx, backend, flown.land_seq)
            return
        if state.link_lost:
            outage = await ride_out_outage(
                ctx, backend, "during the mission",
                "the vehicle flies its mission on by itself; waiting for the link")
            deadline = LoopSeconds(
                deadline + ctx.clock.loop_s(VehicleSeconds(outage.duration_s or 0.0)))
            if not (backend.is_mode("mission") or ctx.paused or
                    state.mission_seq >= flown.land_seq):
                await not_continued(ctx, backend, outage)
            outage.action = f"kept monitoring the mission (now at item {state.mission_seq})"
            ctx.say(f"link outage ridden out: {outage.action}")
            continue
        backend.check_alive("in flight")
        if not holding and state.on_ground and not backend.is_mode("mission"):
            raise FlightError(f"the vehicle landed in {state.mode} before the mission's end")
        ctx.status("paused" if holding else "fly", max(state.mission_seq, 0) / flown.land_seq)
        left = ctx.clock.left(deadline)
        if left <= 0:
            raise FlightError("the mission was not finished within four times its plan")
        await state.changed(
            min(left, ctx.clock.loop_s(VehicleSeconds(0.25), LoopSeconds(0.05))))
    ctx.on_change = None
    ctx.status("land")
    ctx.landing_from = len(ctx.recorder.t_s)
    ctx.say("last waypoint reached: landing")
    await landed(ctx, backend, "landing", PHASE_S)


async def abort_mission(ctx: FlightContext, backend: VehicleBackend, land_seq: int) -> None:
    """The mission flies on (verified) until a straight stop from where the vehicle is stays
    clear; then hold, and once stopped fly a verified return to the start in offboard, and
    land there. Already landing (the last item): the mission's own landing is watched."""
    state = backend.state
    ctx.status("abort")
    ctx.say("abort: holding once the stop ahead is clear of matter, then a verified return "
            "to the start")
    while state.mission_seq < land_seq:
        assert state.position is not None
        if straight_stop_clear(ctx, state.position, state.velocity):
            break
        backend.check_alive("in flight")
        await state.changed(ctx.clock.loop_s(VehicleSeconds(0.25), LoopSeconds(0.05)))
    else:
        ctx.say("abort: the mission is landing already: watching its landing")
        await landed(ctx, backend, "landing", PHASE_S)
        return
    await backend.set_mode("hold", PHASE_S)
    await backend.wait_until(
        lambda: float(np.linalg.norm(state.velocity)) <= SETTLED_SPEED_M_S,
        "the vehicle stopped in its hold", PHASE_S)
    assert state.position is not None
    here = state.position.copy()
    try:
        await backend.start_offboard(PHASE_S)
        follower = await return_to_start(ctx, backend, here)
        if follower is not None:
            await follow(ctx, backend, follower, returning=True)
        ctx.say(ENDS["start"])
        await land_here(ctx, backend)
    finally:
        await backend.end_offboard()
