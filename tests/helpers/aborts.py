"""Aborts on virtual time and their judge, independent of the planner's checks (HeightMap.distance
over the flown track): shared by tests/test_abort.py and bench/abort_bench.py."""

from __future__ import annotations

import asyncio

import numpy as np

from gcs_planner.core.geometry import arc_length, closest_point_on_polyline
from gcs_planner.flight import FlightOutcome
from gcs_planner.flight.channel import LocalChannel
from gcs_planner.mqtt.protocol import Abort
from gcs_planner.plan.pipeline import PlanResult
from gcs_planner.plan.world import World

from .virtual_flight import fly_virtual, position, world_and_plan

JUDGE_SLACK_M = 0.5
COLUMN_RADIUS_M = 1.5
"""Samples this near the start's column, below the start's altitude: the take-off and landing."""


def closest_approach_m(world: World, track: np.ndarray, start: np.ndarray) -> float:
    """Least distance to matter (columns and ground) over the track, the take-off in the
    start's column and the final landing in the touchdown's column left out."""
    track = np.asarray(track, dtype=np.float64)
    touchdown = track[-1]
    in_start = ((np.linalg.norm(track[:, :2] - start[:2], axis=1) <= COLUMN_RADIUS_M)
                & (track[:, 2] <= start[2] + 0.5))
    near_touchdown = np.linalg.norm(track[:, :2] - touchdown[:2], axis=1) <= COLUMN_RADIUS_M
    # The landing: the last run of samples over the touchdown.
    landing = np.zeros(len(track), dtype=bool)
    k = len(track) - 1
    while k >= 0 and near_touchdown[k]:
        landing[k] = True
        k -= 1
    away = track[~(in_start | landing)]
    if not len(away):
        return float("inf")  # it never left the take-off and landing columns
    return float(world.height_map.distance(away, max_distance_m=20.0).min())


async def until_along(channel: LocalChannel, path: np.ndarray, fraction: float) -> None:
    """Until the vehicle is `fraction` of the way along the path (its closest point's arc
    length): the same measure in both modes (mission mode's status counts items)."""
    total = float(arc_length(path)[-1])
    there = asyncio.Event()

    def check(kind: str, _value: object) -> None:
        if kind == "telemetry" and channel.telemetry is not None:
            along = closest_point_on_polyline(path, position(channel)[None]).s_m[0]
            if along >= fraction * total:
                there.set()

    channel.on_publish.append(check)
    try:
        await there.wait()
    finally:
        channel.on_publish.remove(check)


def fly_and_abort(env: str, mode: str, flavor: str, progress: float
                  ) -> tuple[World, PlanResult, FlightOutcome, list[str], LocalChannel]:
    """Fly the env in mode on flavor; abort once `progress` of the way along the plan."""
    world, plan = world_and_plan(env, mode)
    world = World(world.mission.with_overrides(link={"flavor": flavor}), world.height_map,
                  world.free)

    async def abort(channel: LocalChannel) -> None:
        await until_along(channel, plan.waypoints, progress)
        await channel.commands.put(Abort())

    outcome, lines, channel = fly_virtual(world, plan, during=abort)
    return world, plan, outcome, lines, channel
