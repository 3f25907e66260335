"""Flights on virtual time for the fast tier: the shipped envs' worlds and plans, each computed
once per session (every test that flies env3 shares one plan), and `fly_virtual`, the flight
sequencer and the pymavlink backend against the stub's autopilot in this process over an
in-memory link on a VirtualTimeLoop (see tests/test_flight_virtual.py). `flown` is the plain
flight of an env's plan, also flown once per session, for the tests that only read it."""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable, Coroutine
from typing import Any

import numpy as np

from gcs_planner.flight import FlightOutcome, FlyOptions, fly
from gcs_planner.flight.channel import LocalChannel
from gcs_planner.link.clock import run_virtual
from gcs_planner.mission import load_mission
from gcs_planner.plan.pipeline import PlanResult, plan_path
from gcs_planner.plan.world import World, load_world

from . import MISSIONS


@functools.cache
def world_and_plan(env: str, mode: str) -> tuple[World, PlanResult]:
    """The env's world with link.mode set, and its plan (computed once per session)."""
    world = load_world(load_mission(MISSIONS / f"{env}.yaml").with_overrides(link={"mode": mode}))
    return world, plan_of(env)


@functools.cache
def plan_of(env: str) -> PlanResult:
    world = load_world(load_mission(MISSIONS / f"{env}.yaml"))
    return plan_path(world, np.asarray(world.mission.start), np.asarray(world.mission.goal))


@functools.cache
def flown(env: str, mode: str) -> tuple[FlightOutcome, list[str], LocalChannel]:
    """`fly_virtual(*world_and_plan(env, mode))`, flown once per session: read it, never
    change it (every test that reads it gets the same objects)."""
    return fly_virtual(*world_and_plan(env, mode))


def fly_virtual(world: World, plan: PlanResult | None = None, *,
                during: Callable[[LocalChannel], Coroutine[Any, Any, None]] | None = None,
                lines: list[str] | None = None,
                **options: Any) -> tuple[FlightOutcome, list[str], LocalChannel]:
    """Fly on virtual time; `during(channel)` runs beside the flight (to send commands); the
    flight's lines go to `lines` (a new list by default: kept when the flight fails)."""
    lines = [] if lines is None else lines
    channel = LocalChannel()

    async def main() -> FlightOutcome:
        flight = fly(world, FlyOptions(plan=plan, in_process=True, **options), lines.append,
                     channel=channel)
        if during is None:
            return await flight
        helper = asyncio.create_task(during(channel))
        flying = asyncio.create_task(flight)
        await asyncio.wait({helper, flying}, return_when=asyncio.FIRST_COMPLETED)
        if helper.done() and helper.exception() is not None:
            flying.cancel()
            raise helper.exception()
        try:
            return await flying
        finally:
            helper.cancel()

    return run_virtual(main), lines, channel


async def until_status(channel: LocalChannel, phase: str, progress: float = 0.0) -> None:
    """Until the flight publishes `phase` with at least `progress`."""
    seen = asyncio.Event()

    def check(kind: str, value: Any) -> None:
        if kind == "status" and value["phase"] == phase and value["progress"] >= progress:
            seen.set()

    channel.on_publish.append(check)
    await seen.wait()


def position(channel: LocalChannel) -> np.ndarray:
    """The latest telemetry position, map frame."""
    local = channel.telemetry["local"]
    return np.array([local["x_m"], local["y_m"], local["z_m"]])
