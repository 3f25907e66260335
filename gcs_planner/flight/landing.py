"""The ends of a flight: waiting for a landing, leaving the vehicle safe when the ground
station is stopped, and watching a failsafe landing after an outage (an abort's verified return
is the flying phase's: offboard.return_to_start)."""

from __future__ import annotations

import asyncio
import contextlib

from ..errors import FlightError, LinkError
from .backend import VehicleBackend
from .context import PHASE_S, FlightContext, LinkOutage
from .outage import ride_out_outage


async def landed(ctx: FlightContext, backend: VehicleBackend, what: str,
                 timeout_s: float) -> None:
    """Until on the ground (the vehicle lands by itself: a lost link is ridden out): the
    recording ends there; then until disarmed."""
    while True:
        try:
            await backend.wait_landed(what, timeout_s)
            break
        except LinkError:
            if not backend.state.link_lost:
                raise
            outage = await ride_out_outage(ctx, backend, f"during the {what}",
                                           "the vehicle lands by itself")
            outage.action = f"kept watching the {what}"
    ctx.recorder.stop()
    await backend.settle_disarmed(timeout_s / 4)


async def leave_safely(ctx: FlightContext, backend: VehicleBackend) -> None:
    """Cancelled (SIGINT, SIGTERM, SIGHUP in the CLI): leave the vehicle safe before the link
    closes. A mission flies on to its own landing; anything else (offboard, a take-off) holds
    and lands where it is. A second cancellation stops at once."""
    task = asyncio.current_task()
    if task is not None:
        task.uncancel()
    state = backend.state
    ctx.interrupted = True
    ctx.status("interrupted")
    if state.armed is not True or state.on_ground:
        ctx.say("interrupted on the ground")
        with contextlib.suppress(FlightError, LinkError):
            await backend.settle_disarmed(10.0)
        return
    if backend.is_mode("mission"):
        ctx.say("interrupted: the vehicle flies on; the mission's last item lands it")
        return
    ctx.say("interrupted: hold, then land where the vehicle is")
    try:
        await ctx.safe(backend.set_mode("hold", PHASE_S))
        await backend.hold_vehicle_time(1.0, PHASE_S)
        await backend.land(PHASE_S)
        await landed(ctx, backend, "the landing in place", PHASE_S)
    except (FlightError, LinkError) as exc:
        ctx.say(f"could not land the vehicle: {exc}")


async def not_continued(ctx: FlightContext, backend: VehicleBackend, outage: LinkOutage) -> None:
    """After an outage, the vehicle is in a state the flight does not go on from: say so,
    watch a failsafe landing to its end (for the report), then LinkError (exit 4)."""
    state = backend.state
    if state.armed is True and not state.on_ground:
        outage.action = f"the vehicle had failed safe into {state.mode}: watched it land"
        ctx.say(f"the vehicle failed safe into {state.mode} during the outage: it is not "
                "taken back; watching it land")
        with contextlib.suppress(FlightError, LinkError):
            await landed(ctx, backend, f"the vehicle's own {state.mode}", 4 * PHASE_S)
    else:
        outage.action = f"none: the vehicle was on the ground in {state.mode}"
    ctx.status("failed", 0.0, f"link lost; {outage.action}")
    raise LinkError(f"link to the vehicle lost in flight for {outage.duration_s:.1f} s; "
                    f"{outage.action}: the flight could not finish")
