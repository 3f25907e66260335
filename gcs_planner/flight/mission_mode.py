"""Mission mode: the plan uploaded as the autopilot's own mission (verified by reading it
back), started, and watched to its landing; a pause holds the autopilot, a lost link is ridden
out while the vehicle flies on by itself."""

from __future__ import annotations

import numpy as np

from ..errors import FlightError
from ..link.clock import LoopSeconds, VehicleSeconds
from ..plan.mission_items import plan_mission_items
from .backend import VehicleBackend
from .context import PHASE_S, FlightContext
from .landing import abort, landed, not_continued
from .outage import ride_out_outage


async def fly_mission(ctx: FlightContext, backend: VehicleBackend, start: np.ndarray) -> None:
    state = backend.state
    items = plan_mission_items(ctx.require_plan(), ctx.mission, backend.flavor,
                               state.home_amsl_m, state.home_floor_m)
    ctx.status("upload")
    await backend.upload_mission(items)
    ctx.say(f"mission uploaded and verified: {len(items)} items")
    ctx.status("takeoff")
    ctx.record_from(backend, "mission", float(start[2]))
    await backend.start_mission(float(start[2]), PHASE_S)
    ctx.say("flying the mission")
    land_seq = len(items) - 1  # the final NAV_LAND: current once every waypoint is reached
    deadline = ctx.flight_deadline()
    while state.mission_seq < land_seq:
        if ctx.aborted:
            await abort(ctx, backend)
            return
        if state.link_lost:
            outage = await ride_out_outage(
                ctx, backend, "during the mission",
                "the vehicle flies its mission on by itself; waiting for the link")
            deadline = LoopSeconds(
                deadline + ctx.clock.loop_s(VehicleSeconds(outage.duration_s or 0.0)))
            if not (backend.is_mode("mission") or ctx.paused or state.mission_seq >= land_seq):
                await not_continued(ctx, backend, outage)
            outage.action = f"kept monitoring the mission (now at item {state.mission_seq})"
            ctx.say(f"link outage ridden out: {outage.action}")
            continue
        backend.check_alive("in flight")
        if not ctx.paused and state.on_ground and not backend.is_mode("mission"):
            raise FlightError(f"the vehicle landed in {state.mode} before the mission's end")
        ctx.status("paused" if ctx.paused else "fly", max(state.mission_seq, 0) / land_seq)
        left = ctx.clock.left(deadline)
        if left <= 0:
            raise FlightError("the mission was not finished within four times its plan")
        await state.changed(
            min(left, ctx.clock.loop_s(VehicleSeconds(0.25), LoopSeconds(0.05))))
    ctx.status("land")
    ctx.say("last waypoint reached: landing")
    await landed(ctx, backend, "landing", PHASE_S)
