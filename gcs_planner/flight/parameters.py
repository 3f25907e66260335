"""Autopilot parameters around a flight, over the link: the limits read (and the plan
re-timed within them), the values set for the flight and restored however it ends, and the
corner-shaping values only read and said. What to read and set is tuning.py's (pure)."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
from collections.abc import AsyncIterator

from ..errors import LinkError
from .backend import VehicleBackend
from .context import FlightContext
from .tuning import flight_parameters, limit_parameters, reported_parameters, within_limits


async def read_parameters(backend: VehicleBackend, names: tuple[str, ...]) -> list[float | None]:
    """Each parameter's value, None where the vehicle has none by that name."""
    values = await asyncio.gather(*(backend.get_param(name) for name in names),
                                  return_exceptions=True)
    return [v if isinstance(v, float) else None for v in values]


async def fly_within_autopilot_limits(ctx: FlightContext, backend: VehicleBackend) -> None:
    """The context's mission and plan become those within the autopilot's limits (said)."""
    names = limit_parameters(backend.flavor)
    read = dict(zip(names, await read_parameters(backend, names), strict=True))
    values = {k: v for k, v in read.items() if v is not None}
    if ctx.plan is None:
        return
    limited = within_limits(ctx.plan, ctx.mission, backend.flavor, values)
    ctx.world = dataclasses.replace(ctx.world, mission=limited.mission)
    ctx.plan = limited.plan
    if limited.note is not None:
        ctx.say(limited.note)


@contextlib.asynccontextmanager
async def flight_parameters_set(ctx: FlightContext,
                                backend: VehicleBackend) -> AsyncIterator[None]:
    """Fly within the autopilot's limits and with the parameters of
    tuning.flight_parameters; say what was read and set; restore every value set however
    the flight ends (success, failure, abort)."""
    await fly_within_autopilot_limits(ctx, backend)
    reported = reported_parameters(backend.flavor, ctx.mission)
    read = [f"{name} {value:g}" for name, value in
            zip(reported, await read_parameters(backend, reported), strict=True)
            if value is not None]
    if read:
        ctx.say(f"autopilot parameters: {', '.join(read)}")
    wanted = flight_parameters(backend.flavor, ctx.mission)
    restore: dict[str, float] = {}
    try:
        for name, value in wanted.items():
            try:
                before = await backend.get_param(name)
                if not math.isclose(before, value, rel_tol=1e-6, abs_tol=1e-6):
                    await backend.set_param(name, value)
                    restore[name] = before
            except LinkError as exc:
                ctx.say(f"parameter {name} not set for the flight: {exc}")
        if restore:
            ctx.say("autopilot parameters set for the flight (restored after it): "
                    + ", ".join(f"{name} {before:g} -> {wanted[name]:g}"
                                for name, before in restore.items()))
        yield
    finally:
        restored = []
        for name, before in restore.items():
            try:
                await backend.set_param(name, before)
                restored.append(f"{name} {before:g}")
            except LinkError as exc:  # the flight's own outcome stays the one reported
                ctx.say(f"parameter {name} NOT restored to {before:g}: {exc}")
        if restored:
            ctx.say(f"autopilot parameters restored: {', '.join(restored)}")
