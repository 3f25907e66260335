"""A change of course checked and waiting to be flown: what flight.replanning and
flight.mission_replan carry out, and what the flight context holds while they do."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.controller import PathFollower
from ..plan.pipeline import PlanResult
from ..plan.world import World
from ..plan.zones import Zone


@dataclass(frozen=True)
class Change:
    """A checked change: the world and goal after it, and what it is."""

    reason: str
    """"zone crane-3", "clear_zone crane-3", "goto"."""
    world: World
    goal: np.ndarray
    zone: Zone | None = None
    received_wall_s: float = field(default_factory=time.perf_counter)

    @property
    def kind(self) -> str:
        return self.reason.split(" ")[0]


@dataclass(eq=False)
class Handover:
    """A verified new path waiting for the follow loop to take it over from `old`."""

    change: Change
    plan: PlanResult
    follower: PathFollower
    old: PathFollower
    s_from_m: float
    """Where on the old path the new one begins (the reference when it was planned)."""
    head_m: float
    """How much of the old path the new one begins with: passed that, it is stale."""
    extra_m: float
    taken: asyncio.Event = field(default_factory=asyncio.Event)
    taken_wall_s: float | None = None
