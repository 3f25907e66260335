"""Commands from the ground channel (MQTT) during a flight: abort, pause, resume, goto. Each
sets the flight's course in the context; the phase flying reads it (mission mode's pause and
resume are the autopilot's own hold and mission modes)."""

from __future__ import annotations

from ..errors import MissionError
from ..mqtt.protocol import Abort, Goto, Pause, Resume
from ..plan.world import require_free
from .backend import VehicleBackend
from .context import PHASE_S, FlightContext


async def obey_commands(ctx: FlightContext, backend: VehicleBackend) -> None:
    """Until cancelled: each command from the channel, in arrival order."""
    if ctx.channel is None:
        return
    mission_mode = ctx.mission.link.mode == "mission"
    while True:
        command = await ctx.channel.commands.get()
        ctx.say(f"command: {command}")
        match command:
            case Abort():
                ctx.aborted = True
                backend.state.notify()
            case Pause():
                ctx.paused = True
                if mission_mode:
                    await ctx.safe(backend.set_mode("hold", PHASE_S))
            case Resume():
                ctx.paused = False
                if mission_mode:
                    await ctx.safe(backend.set_mode("mission", PHASE_S))
            case Goto(goal=goal):
                if mission_mode:
                    ctx.status("fly", error="goto is supported in offboard mode only")
                    continue
                try:  # a goal that cannot be flown to is refused here, the flight unchanged
                    ctx.replan_goal = require_free(ctx.world, "goto goal", goal)
                except MissionError as exc:
                    ctx.status("fly", error=f"goto refused: {exc}")
                    ctx.say(f"goto refused: {exc}")
