"""Autopilot parameters around a flight, over the link: the limits read (and the plan
re-timed within them), the values set for the flight and restored however it ends, and the
corner-shaping values only read and said. What to read and set is tuning.py's (pure)."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
from collections.abc import AsyncIterator

from ..errors import FlightError, LinkError
from ..plan.return_altitude import ReturnAltitude, return_altitude
from .backend import VehicleBackend
from .context import FlightContext
from .tuning import (
    RETURN_MARGIN_M,
    ReturnSettings,
    flight_parameters,
    limit_parameters,
    reported_parameters,
    return_parameter_names,
    return_settings,
    within_limits,
)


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
    ctx.timing_limits = limited.timing
    if limited.note is not None:
        ctx.say(limited.note)


@contextlib.asynccontextmanager
async def flight_parameters_set(ctx: FlightContext,
                                backend: VehicleBackend) -> AsyncIterator[None]:
    """Fly within the autopilot's limits and with the parameters of
    tuning.flight_parameters and the return altitude of `return_needs` (refused, FlightError,
    where the ceiling leaves no room for it); say what was read and set; restore every value
    set however the flight ends (success, failure, abort)."""
    await fly_within_autopilot_limits(ctx, backend)
    needs = return_needs(ctx)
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
        await set_return_altitude(ctx, backend, needs, restore)
        if any(name in wanted for name in restore):
            ctx.say("autopilot parameters set for the flight (restored after it): "
                    + ", ".join(f"{name} {before:g} -> {wanted[name]:g}"
                                for name, before in restore.items() if name in wanted))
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


def return_needs(ctx: FlightContext) -> tuple[ReturnAltitude, bool]:
    """What a straight return home from every point of the plan needs (map frame), judged with
    the clearance plus tuning.RETURN_MARGIN_M, and whether the margin fits; FlightError (before
    the take-off) where even the clearance alone leaves no room under the ceiling."""
    world, plan = ctx.world, ctx.require_plan()
    path, home = plan.waypoints, plan.waypoints[0, :2]
    clearance = world.free.clearance_m
    bare = return_altitude(world.free, path, home)
    with_margin = return_altitude(world.height_map.inflated(clearance + RETURN_MARGIN_M),
                                  path, home)
    # The margin is for matter; the ceiling is judged with the clearance alone.
    with_margin = dataclasses.replace(with_margin, top_m=bare.top_m, top_xy=bare.top_xy,
                                      above_top=bare.above_top)
    if with_margin.fits:
        return with_margin, True
    if not bare.fits:
        raise FlightError(f"the autopilot's own return (RTL) cannot be made safe: "
                          f"{bare.refusal(world.mission.map.ceiling_m)}; refusing to take off")
    return bare, False


async def set_return_altitude(ctx: FlightContext, backend: VehicleBackend,
                              needs: tuple[ReturnAltitude, bool],
                              restore: dict[str, float]) -> None:
    """Set the return parameters of tuning.return_settings (each old value into `restore`) and
    say them in one line; FlightError where the return altitude cannot be read or set."""
    need, margin = needs
    floor = backend.state.home_floor_m  # map z = above home + the floor home stands on
    names = return_parameter_names(backend.flavor)
    read = dict(zip(names, await read_parameters(backend, names), strict=True))
    if read[names[0]] is None:
        raise FlightError(f"the autopilot's return altitude {names[0]} could not be read: its "
                          "own return (RTL) would not be checked; refusing to take off")
    plan = ctx.require_plan()
    settings = return_settings(backend.flavor, max(need.needed_m - floor, 0.0) if need.needed_m
                               else 0.0, need.top_m - floor,
                               float(plan.waypoints[:, 2].max()) - floor, read)
    for name, value in settings.values.items():
        before = read[name]
        assert before is not None  # return_settings sets only what it read (or the altitude)
        try:
            await backend.set_param(name, value)
        except LinkError as exc:
            raise FlightError(f"return parameter {name} not set ({exc}): the autopilot's own "
                              "return (RTL) would not be safe; refusing to take off") from None
        restore[name] = before
    ctx.say(return_line(backend.flavor, need, margin, settings, read, floor))


def return_line(flavor: str, need: ReturnAltitude, margin: bool, settings: ReturnSettings,
                read: dict[str, float | None], floor_m: float) -> str:
    """The preflight line: what was set for the autopilot's own return and why."""
    changes = []
    for name, reason in settings.reasons.items():
        before = read[name]
        text = f"{name} {before:g}" if before is not None else name
        if name in settings.values:
            text += f" -> {settings.values[name]:g}"
        changes.append(f"{text} ({reason})")
    kept = (f"by the {need.clearance_m - RETURN_MARGIN_M:g} m clearance and a "
            f"{RETURN_MARGIN_M:g} m margin" if margin else
            f"by the {need.clearance_m:g} m clearance; the ceiling leaves no room for the "
            f"{RETURN_MARGIN_M:g} m margin")
    if need.needed_m > 0:
        x, y, _ = need.point
        why = (f"a straight return from every point of the path clears matter {kept}; the "
               f"highest need: from {100 * need.fraction:.0f} % of the path ({x:.0f}, {y:.0f}) "
               f"over {need.matter_m:.0f} m of matter at ({need.matter_xy[0]:.0f}, "
               f"{need.matter_xy[1]:.0f}), above {need.needed_m - floor_m:.1f} m")
    else:
        why = f"from every point of the path a return at its own altitude clears matter {kept}"
    above = f"{settings.altitude_m:g} m above home" if settings.altitude_m > 0 else "its own"
    return f"return altitude {above}: {', '.join(changes)}; {why}"
