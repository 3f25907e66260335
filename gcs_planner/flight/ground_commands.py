"""Commands from the ground channel (MQTT) during a flight: abort, pause, resume, and the
changes of course (goto, zone, clear_zone: flight.replanning). Each
sets the flight's course in the context; the phase flying reads it (mission mode's pause and
resume are the autopilot's own hold and mission modes). Every command is answered on the
channel: carried out (and what that does) or refused (and why); none is left unanswered."""

from __future__ import annotations

import asyncio

from ..errors import GcsPlannerError, MissionError
from ..mqtt.protocol import Abort, ClearZone, Command, Goto, Pause, Resume, Zone, command_name
from .backend import VehicleBackend
from .context import FlightContext
from .replanning import world_change

ON_THE_GROUND = frozenset({"plan", "connect", "preflight", "fence", "upload"})
"""Status phases before the take-off: the vehicle is on the ground."""


CHANGES = (Goto, Zone, ClearZone)
"""Changes of course: carried out one after another beside the other commands, so that an
abort or a pause is obeyed while a replan or an upload in flight is under way."""


async def obey_commands(ctx: FlightContext, backend: VehicleBackend) -> None:
    """Until cancelled: each command from the channel answered; the changes of course in
    arrival order among themselves, the others at once (an abort abandons a change under
    way)."""
    if ctx.channel is None:
        return
    changes: asyncio.Queue[Command] = asyncio.Queue()
    current: list[asyncio.Task[tuple[bool, str]]] = []
    worker = asyncio.create_task(_carry_out_changes(ctx, backend, changes, current))
    try:
        while True:
            command = await ctx.channel.commands.get()
            ctx.say(f"command: {command}")
            if isinstance(command, CHANGES):
                changes.put_nowait(command)
                continue
            _answer(ctx, command, *await obey(ctx, backend, command))
            if ctx.aborted:
                for task in current:
                    task.cancel()
    finally:
        worker.cancel()
        for task in current:
            task.cancel()


async def _carry_out_changes(ctx: FlightContext, backend: VehicleBackend,
                             changes: asyncio.Queue[Command],
                             current: list[asyncio.Task[tuple[bool, str]]]) -> None:
    while True:
        command = await changes.get()
        task = asyncio.ensure_future(obey(ctx, backend, command))
        current[:] = [task]
        try:
            await asyncio.wait({task})
        finally:
            current.clear()
        if task.cancelled():
            ctx.handover = None
            _answer(ctx, command, False, "abandoned: the flight is being aborted")
        elif isinstance(task.exception(), GcsPlannerError):
            _answer(ctx, command, False, str(task.exception()))
        else:
            _answer(ctx, command, *task.result())


def _answer(ctx: FlightContext, command: Command, accepted: bool, detail: str) -> None:
    assert ctx.channel is not None
    ctx.channel.acknowledge(command_name(command), accepted, detail)
    ctx.say(f"{command_name(command)}: {detail}" if accepted
            else f"{command_name(command)} refused: {detail}")


async def obey(ctx: FlightContext, backend: VehicleBackend,
               command: Command) -> tuple[bool, str]:
    """(carried out, what it does) or (False, why not)."""
    mission_mode = ctx.mission.link.mode == "mission"
    on_the_ground = ctx.phase[0] in ON_THE_GROUND
    if ctx.aborted:
        return False, "the flight is being aborted"
    match command:
        case Abort():
            ctx.aborted = True
            backend.state.notify()
            if on_the_ground:
                return True, "the vehicle stays on the ground"
            return True, "stop on the verified path, return to the start on a verified path, land"
        case Pause():
            if on_the_ground:
                return False, "the vehicle is not flying yet"
            if ctx.paused:
                return True, "already paused"
            ctx.paused = True
            backend.state.notify()
            if mission_mode:
                return True, "the autopilot holds once its straight stop is clear of matter"
            return True, "braking along the path, then holding on it"
        case Resume():
            if ctx.blocked is not None:
                return False, f"{ctx.blocked}: clear_zone, goto or abort"
            if not ctx.paused:
                return False, "not paused"
            ctx.paused = False
            backend.state.notify()
            return True, "following the path again"
        case Goto() | Zone() | ClearZone():
            if on_the_ground:
                what = "add it to the mission's zones" if isinstance(command, Zone) else ""
                return False, "the vehicle is not flying yet" + (f": {what}" if what else "")
            if ctx.on_change is None:
                return False, f"the flight cannot change course now ({ctx.phase[0]})"
            try:  # refused here, the flight unchanged
                change = world_change(ctx, command, backend.state.position)
            except MissionError as exc:
                return False, str(exc)
            return await ctx.on_change(change)
    return False, "unknown command"  # the parser admits no other


def refuse_unread(ctx: FlightContext, why: str) -> None:
    """Answer every command still queued: refused, `why` (the flight has ended)."""
    if ctx.channel is None:
        return
    while not ctx.channel.commands.empty():
        command = ctx.channel.commands.get_nowait()
        ctx.channel.acknowledge(command_name(command), False, why)
        ctx.say(f"{command_name(command)} refused: {why}")
