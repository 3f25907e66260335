"""Offboard: the thesis's path-following controller flown as velocity setpoints, closing the
loop on the reported position. Take off, hold at the path's start until there, follow; a pause
brakes along the path and holds on it; a `goto` replans from where the vehicle is; a lost link
is ridden out holding, and the vehicle taken back into offboard if it failed safe into a hold.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np

from ..core.controller import PathFollower
from ..errors import FlightError, GcsPlannerError, LinkError
from ..link.clock import LoopSeconds, VehicleSeconds
from ..plan.world import column_clear, lifted_clear
from ..report.metrics import PlanSegment
from .backend import VehicleBackend
from .context import PHASE_S, FlightContext, LinkOutage
from .landing import landed, not_continued
from .outage import ride_out_outage
from .replanning import path_follower, replan_in_motion, take_handover

STALE_POSITION_S = VehicleSeconds(0.5)
"""Vehicle time without a new position after which offboard streams a hold instead of the
controller's last command (nothing is computed from a stale position)."""
STALE_FLOOR_S = LoopSeconds(0.05)
"""Loop seconds: the shortest such wait however fast the vehicle's clock runs."""
START_SETTLE_M = 0.3
"""How near the path's first point the vehicle is brought, holding there, before it follows
the path (a take-off climb drifts sideways: docs/autopilots.md, the hold at the start)."""
SETTLED_SPEED_M_S = 0.3
"""How still the vehicle must be, there and after a pause's brake, to count as stopped."""
START_SETTLE_S = 15.0
"""Vehicle time that hold may take; then the path is followed from where the vehicle is."""


async def fly_offboard(ctx: FlightContext, backend: VehicleBackend, start: np.ndarray) -> None:
    plan = ctx.require_plan()
    state = backend.state
    ctx.status("takeoff")
    await backend.takeoff(float(start[2]), PHASE_S)
    follower = path_follower(ctx, plan, backend.flavor)
    # Load the compiled kernels before the setpoint stream starts: at a high speedup the
    # first call's delay (0.2 s with an empty numba cache) would leave the stream stale.
    path_follower(ctx, plan, backend.flavor).update(state.time_s, plan.timed.points[0],
                                                    state.yaw_rad)
    try:
        await backend.start_offboard(PHASE_S)
        await settle_at(ctx, backend, plan.timed.points[0])
        if ctx.mission.wind == "autopilot":
            follower = await plan_in_reported_wind(ctx, backend, follower)
        # From here (ArduPilot took off in GUIDED already: not from the climb).
        ctx.record_from(backend, "offboard", float(start[2]))
        if ctx.aborted:  # in the take-off's column, which was verified for the climb
            ctx.status("abort")
            ctx.say("abort before the traverse: landing in the take-off's column")
        else:
            ctx.say(f"following the path in {state.mode}")
            ctx.on_change = lambda change: replan_in_motion(ctx, backend.flavor, change)
            try:
                end = await follow(ctx, backend, follower)
            except asyncio.CancelledError:  # SIGINT, SIGTERM, SIGHUP: once; a second stops
                ctx.on_change = None
                await land_after_signal(ctx, backend)
                raise
            finally:
                ctx.on_change = None
            ctx.say(ENDS[end])
        await land_here(ctx, backend)
    finally:
        await backend.end_offboard()


ENDS = {"goal": "goal reached: landing", "start": "back over the start: landing",
        "here": "the column below is clear: landing here"}
"""What `follow` ended at -> what is said before the landing there."""


async def land_after_signal(ctx: FlightContext, backend: VehicleBackend) -> None:
    """The ground station is being stopped: brake along the verified path, hold, and land on a
    verified spot (the column below if clear, else back over the start), then let it stop."""
    task = asyncio.current_task()
    if task is not None:
        task.uncancel()
    ctx.interrupted = True
    ctx.status("interrupted")
    ctx.say("interrupted: stopping on the verified path, then landing on a verified spot")
    assert ctx.follower is not None
    end = await follow(ctx, backend, ctx.follower, returning=ctx.aborted)
    ctx.say(f"interrupted: {ENDS[end]}")
    await land_here(ctx, backend)


async def land_here(ctx: FlightContext, backend: VehicleBackend) -> None:
    """Land where the vehicle is (a verified column: the goal's, the start's) and wait."""
    await backend.hold_vehicle_time(1.0, PHASE_S)
    ctx.status("land")
    ctx.landing_from = len(ctx.recorder.t_s)
    await backend.land(PHASE_S)
    await landed(ctx, backend, "landing", PHASE_S)


async def follow(ctx: FlightContext, backend: VehicleBackend, follower: PathFollower,
                 returning: bool = False) -> str:
    """Follow to the path's end. A pause, a goto, an abort and an interruption first brake
    along the verified path and hold where it stopped; then a pause waits there, a goto
    replans from there, an abort plans a verified return to the start and follows it, an
    interruption ends there if the column below is clear, else returns as an abort does.
    Where it ended (ENDS): "goal", "start" (a return's end) or "here"."""
    state = backend.state
    deadline = ctx.flight_deadline()
    holding = False  # stopped on the path, and held there
    while True:
        ctx.follower = follower
        outage = await next_offboard_position(ctx, backend)
        if outage is not None:
            deadline = LoopSeconds(
                deadline + ctx.clock.loop_s(VehicleSeconds(outage.duration_s or 0.0)))
            follower.hold(state.time_s, state.position)
        backend.check_alive("in flight")
        if not backend.is_mode("offboard"):  # a pause holds in offboard too
            raise FlightError(f"the vehicle left offboard (now {state.mode}): "
                              "failsafe or pilot override")
        turning_back = (ctx.aborted or ctx.interrupted) and not returning
        if ctx.handover is not None and not (turning_back or returning):
            follower = ctx.follower = take_handover(ctx, follower, len(ctx.recorder.t_s))
        if ctx.paused or ctx.blocked or turning_back or ctx.replan_goal is not None:
            if not holding:
                follower.brake(state.time_s)
                if follower.stopped and float(
                        np.linalg.norm(state.velocity)) <= SETTLED_SPEED_M_S:
                    # On the path, not where the vehicle is (which may have left it in the
                    # brake): the hold keeps the verified path.
                    backend.hold_at(follower.reference_point)
                    holding = True
            if holding:
                here = follower.reference_point.copy()
                if ctx.interrupted and not returning and column_clear(ctx.world, here):
                    return "here"
                if turning_back:
                    back = await return_to_start(ctx, backend, here)
                    if back is None:
                        return "start"
                    follower, returning = back, True
                elif ctx.replan_goal is not None:
                    follower = await replan_offboard(ctx, backend, here, follower)
                else:
                    await backend.send_velocity(None)
                    follower.hold(state.time_s, state.position)
                    ctx.status("paused", follower.s_ref_m / max(follower.length_m, 1e-9))
                    continue
                holding = False
                backend.release_hold()
                deadline = ctx.flight_deadline()
                continue
        else:
            holding = False
            follower.release(state.time_s)
        assert state.position is not None
        command = follower.update(state.time_s, state.position, state.yaw_rad,
                                  np.asarray(state.velocity))
        await backend.send_velocity(None if command.done else command)
        if not command.done:
            ctx.recorder.note_command(command.east_m_s, command.north_m_s, command.up_m_s)
        phase = "abort" if returning or turning_back else "paused" if ctx.paused else "fly"
        ctx.status(phase, follower.s_ref_m / max(follower.length_m, 1e-9))
        if command.done:
            return "start" if returning else "goal"
        if ctx.clock.left(deadline) <= 0:
            raise FlightError("the path was not finished within four times its plan")


async def return_to_start(ctx: FlightContext, backend: VehicleBackend,
                          here: np.ndarray) -> PathFollower | None:
    """Abort: a path from `here` (held, on a verified path) back over the start (the take-off's
    verified column), planned and verified like the traverse, to follow; None when `here` is
    over the start already. Without one: land here if the column below is clear, else hold
    (FlightError, the vehicle left holding)."""
    start = ctx.require_start()
    if math.dist(here, start) <= ctx.mission.controller.goal_tolerance_m:
        ctx.status("abort")
        return None
    ctx.status("abort")
    ctx.say(f"abort: stopped at ({here[0]:.1f}, {here[1]:.1f}, {here[2]:.1f}); "
            f"planning a verified return to the start ({start[0]:.1f}, {start[1]:.1f}, "
            f"{start[2]:.1f})")
    ctx.keep_first_segment()
    try:
        # Held a hair inside the clearance band (an autopilot's hold is not exact): plan from
        # just above, where the climb only moves away from matter.
        origin = lifted_clear(ctx.world, here)
        plan = await ctx.plan_in_flight(here if origin is None else origin, start)
    except GcsPlannerError as exc:
        if column_clear(ctx.world, here):
            ctx.say(f"abort: no verified return ({exc}); the column below is clear: landing here")
            await land_here(ctx, backend)
            raise FlightError(f"aborted: no verified return ({exc}); landed where it "
                              "stopped, its column clear") from None
        ctx.status("abort", error=f"no verified return: {exc}")
        raise FlightError(f"aborted: no verified return ({exc}) and the column below is not "
                          "clear: the vehicle holds where it stopped") from None
    ctx.plan = plan
    ctx.announce_plan()
    ctx.segments.append(PlanSegment.of(len(ctx.recorder.t_s), plan, start, purpose="return"))
    return path_follower(ctx, plan, backend.flavor)


async def settle_at(ctx: FlightContext, backend: VehicleBackend, point: np.ndarray) -> None:
    """Hold at `point` until the vehicle is within START_SETTLE_M of it and nearly still,
    or START_SETTLE_S have passed (then say how far off it is)."""
    state = backend.state
    if not backend.hold_at(point):
        return
    await backend.send_velocity(None)

    def off_m() -> float:
        return float(np.linalg.norm(np.asarray(state.position) - point))

    def settled() -> bool:
        return (off_m() <= START_SETTLE_M
                and float(np.linalg.norm(state.velocity)) <= SETTLED_SPEED_M_S)

    until = state.time_s + START_SETTLE_S
    await backend.wait_until(lambda: settled() or state.time_s >= until,
                             "the vehicle at the path's start", PHASE_S)
    if not settled():
        ctx.warn(f"the vehicle is {off_m():.2f} m from the path's start after "
                 f"{START_SETTLE_S:g} s holding there: following from where it is")
    backend.release_hold()


WIND_WAIT_S = 30.0
"""Vehicle seconds `wind: autopilot` hovers over the start for a settled estimate."""
WIND_SETTLED_S = 5.0
WIND_SETTLED_M_S = 0.5
"""Settled: the estimates of the last WIND_SETTLED_S (at least 3) within this of their mean."""


async def plan_in_reported_wind(ctx: FlightContext, backend: VehicleBackend,
                                follower: PathFollower) -> PathFollower:
    """`wind: autopilot`: hover over the path's start until the autopilot's wind estimate has
    settled (at most WIND_WAIT_S), then plan again from there in that wind, verified, and
    follow that plan; without an estimate, the calm plan. A wind too strong to hold lands
    in the take-off's column (FlightError)."""
    state = backend.state
    here = ctx.require_plan().timed.points[0]
    if not backend.hold_at(here):
        return follower
    await backend.send_velocity(None)
    ctx.say(f"wind: autopilot: hovering over the start for its estimate (at most "
            f"{WIND_WAIT_S:g} s)")

    def settled() -> np.ndarray | None:
        seen = backend.wind_observations()
        recent = seen.t_s >= state.time_s - WIND_SETTLED_S
        if recent.sum() < 3:
            return None
        winds = np.stack([seen.east_m_s[recent], seen.north_m_s[recent]], axis=1)
        mean = winds.mean(axis=0)
        spread = float(np.linalg.norm(winds - mean, axis=1).max())
        return mean if spread <= WIND_SETTLED_M_S else None

    until = state.time_s + WIND_WAIT_S
    await backend.wait_until(lambda: settled() is not None or state.time_s >= until,
                             "the autopilot's wind estimate", PHASE_S + WIND_WAIT_S)
    wind = settled()
    backend.release_hold()
    if wind is None:
        seen = backend.wind_observations()
        ctx.warn(f"wind: autopilot: no settled estimate in {WIND_WAIT_S:g} s ({len(seen.t_s)} "
                 f"{seen.message or 'estimates'}; {seen.without_estimate} without one: "
                 "ArduPilot estimates with EKF3 drag fusion, EK3_DRAG_BCOEF_X/Y, PX4 sends "
                 "none): flying the plan made in calm air")
        return follower
    speed = float(np.hypot(*wind))
    from_deg = float(np.degrees(np.arctan2(-wind[0], -wind[1])) % 360.0)
    ctx.say(f"wind: autopilot: {speed:.1f} m/s from {from_deg:.0f} degrees: planning in it")
    world = ctx.world
    ctx.world = dataclasses.replace(world, mission=world.mission.with_overrides(
        wind={"speed_m_s": round(speed, 2), "from_deg": round(from_deg, 1)}))
    try:
        ctx.plan = await ctx.plan_in_flight(here, ctx.goal)
    except GcsPlannerError as exc:
        ctx.world = world
        ctx.warn(f"wind: autopilot: no plan in that wind: {exc}: landing at the start")
        await land_here(ctx, backend)
        raise FlightError(f"wind: autopilot: no plan in the estimated wind: {exc}") from None
    ctx.announce_plan()
    return path_follower(ctx, ctx.plan, backend.flavor)


async def next_offboard_position(ctx: FlightContext,
                                 backend: VehicleBackend) -> LinkOutage | None:
    """Until a new position. Without one for STALE_POSITION_S the setpoint becomes a hold;
    a lost link is ridden out (hold, wait, resynchronise, take the vehicle back into offboard
    if it failed safe into a hold): the outage, else None."""
    state, clock = backend.state, ctx.clock
    seen = state.positions
    stale_at = clock.deadline(STALE_POSITION_S, STALE_FLOOR_S)
    give_up = clock.deadline(PHASE_S, LoopSeconds(60.0))
    held = False
    while state.positions == seen or state.link_lost:  # a position, then the loss timer
        if state.link_lost:
            await backend.send_velocity(None)
            outage = await ride_out_outage(
                ctx, backend, "in offboard",
                "holding (a position setpoint at the stopping point of the last position); "
                "should they not reach it, the autopilot fails safe by itself (PX4: "
                "COM_OF_LOSS_T then COM_OBL_RC_ACT; ArduPilot GUIDED stops after "
                "GUID_TIMEOUT)")
            await take_back_offboard(ctx, backend, outage)
            return outage
        backend.check_alive("in flight")
        if not held and clock.left(stale_at) <= 0:
            await backend.send_velocity(None)
            held = True
        left = clock.left(give_up)
        if left <= 0:
            raise FlightError(f"timed out after {PHASE_S:g} s waiting for a position "
                              "in offboard")
        await state.changed(
            min(left, clock.loop_s(VehicleSeconds(STALE_POSITION_S / 2), LoopSeconds(0.01))))
    return None


async def take_back_offboard(ctx: FlightContext, backend: VehicleBackend,
                             outage: LinkOutage) -> None:
    """Resume following: still in offboard, or back into it from a failsafe hold."""
    state = backend.state
    if state.armed is not True or state.on_ground:
        await not_continued(ctx, backend, outage)
    if backend.is_mode("offboard"):
        outage.action = "held; the vehicle stayed in offboard: following resumed"
    elif backend.is_mode("hold"):
        failsafe = state.mode
        try:  # as at the start: a hold setpoint streamed for a second, then OFFBOARD
            await backend.start_offboard(PHASE_S)
        except (FlightError, LinkError) as exc:
            outage.action = f"the vehicle failed safe into {failsafe}; offboard refused"
            raise LinkError(f"link lost in flight; {outage.action}: {exc}") from None
        outage.action = (f"held; the vehicle had failed safe into {failsafe}: offboard "
                         "re-entered, following resumed")
    else:
        await not_continued(ctx, backend, outage)
    ctx.say(f"link outage ridden out: {outage.action}")


async def replan_offboard(ctx: FlightContext, backend: VehicleBackend, here: np.ndarray,
                          follower: PathFollower) -> PathFollower:
    """`goto`: from `here` (held, on the verified path), plan to the new goal, verify, and
    follow the new path."""
    goal, ctx.replan_goal = ctx.replan_goal, None
    assert goal is not None
    reason = ctx.replan_reason
    ctx.keep_first_segment()
    ctx.say(f"{reason}: replanning to ({goal[0]:g}, {goal[1]:g}, {goal[2]:g}) from "
            f"({here[0]:.1f}, {here[1]:.1f}, {here[2]:.1f})")
    try:
        origin = lifted_clear(ctx.world, here)  # held a hair inside a new zone's clearance
        ctx.plan = await ctx.plan_in_flight(here if origin is None else origin, goal)
    except GcsPlannerError as exc:
        if reason == "goto":
            ctx.status("fly", error=f"goto refused: {exc}")
            ctx.say(f"goto refused: {exc}")
            raise FlightError(f"goto refused: {exc}") from None
        ctx.blocked = f"{reason} leaves no path to the goal"
        ctx.warn(f"{ctx.blocked}: holding (clear_zone, goto or abort): {exc}")
        return follower
    ctx.announce_plan()
    ctx.goal = goal
    ctx.segments.append(PlanSegment.of(len(ctx.recorder.t_s), ctx.plan, goal, reason=reason,
                                       at_s=backend.state.time_s))
    return path_follower(ctx, ctx.plan, backend.flavor)
