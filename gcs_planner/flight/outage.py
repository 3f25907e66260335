"""Riding out a lost link: say so, wait for the vehicle's heartbeat, and read fresh telemetry
before the flight decides anything. What to do after it is the phase's own (offboard takes the
vehicle back, a mission flies on, a landing is watched on)."""

from __future__ import annotations

import numpy as np

from ..errors import LinkError
from ..link.clock import LoopSeconds, VehicleSeconds
from .backend import VehicleBackend
from .context import PHASE_S, FlightContext, LinkOutage

LINK_RETURN_S = VehicleSeconds(120.0)
"""Vehicle time a lost link may take to come back before the flight is given up."""
RESYNC_S = 1.0
"""Vehicle time of telemetry read after the link returns before deciding anything: mode and
armed come with the first heartbeat, the landed state and mission progress at 2 Hz."""


async def ride_out_outage(ctx: FlightContext, backend: VehicleBackend, where: str,
                          doing: str) -> LinkOutage:
    """The link is lost: say so (line, status), wait up to LINK_RETURN_S for it, then read
    RESYNC_S of fresh telemetry. LinkError if it does not come back."""
    state, clock = backend.state, ctx.clock
    now = clock.now()
    received = state.received_at if state.received_at is not None else now
    outage = LinkOutage(state.time_s, clock.vehicle_s(LoopSeconds(now - received)))
    ctx.outages.append(outage)
    positions_at_loss = state.positions
    lost = (f"link lost {where} at t={outage.start_s:.1f} s (no heartbeat from the vehicle; "
            f"detected {outage.detected_after_s:.1f} s after its last position)")
    ctx.say(f"{lost}: {doing}")
    ctx.status("link_lost", 0.0, lost)
    deadline = clock.deadline(LINK_RETURN_S, LoopSeconds(10.0))
    while True:
        while state.link_lost:
            left = clock.left(deadline)
            if left <= 0:
                outage.action = f"waited {LINK_RETURN_S:g} s; the link did not come back"
                raise LinkError(f"link to the vehicle lost {where} and not back within "
                                f"{LINK_RETURN_S:g} s")
            await state.changed(min(left, clock.loop_s(VehicleSeconds(0.5), LoopSeconds(0.01))))
        try:
            if state.positions == positions_at_loss:
                await backend.next_position("a position after the link came back", PHASE_S)
            outage.duration_s = state.time_s - outage.start_s
            await backend.hold_vehicle_time(RESYNC_S, PHASE_S)
            break
        except LinkError:  # lost again before the resynchronisation: the same outage
            if not state.link_lost:
                raise
    outage.mode_after = state.mode
    here = state.position if state.position is not None else np.full(3, np.nan)
    ctx.say(f"link back after {outage.duration_s:.1f} s: the vehicle is in {state.mode}, "
            f"{'armed' if state.armed else 'disarmed'}"
            f"{', on the ground' if state.on_ground else ''}, at "
            f"({here[0]:.1f}, {here[1]:.1f}, {here[2]:.1f})")
    return outage
