"""What every phase of one flight shares: the world it is verified against, what `fly` was
told, the vehicle's clock, the recorder, the ground channel, and the flight's course so far
(the plan flown, its goal, the commands received, the link outages).

Each phase (offboard.py, mission_mode.py, landing.py, outage.py, ground_commands.py,
parameters.py, outcome.py) is a function of this context and a backend, so none needs the
sequencer (which would make a cycle) and each reads on its own.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import multiprocessing
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from ..core.controller import PathFollower
from ..errors import FlightError, LinkError
from ..link.clock import LoopSeconds, VehicleClock, VehicleSeconds
from ..mission import Mission
from ..plan.mission_items import mission_legs_note
from ..plan.pipeline import PlanResult, plan_path
from ..plan.world import World
from ..report.metrics import PlanSegment
from .backend import ModeRole, VehicleBackend
from .changes import Change, Handover
from .channel import GroundChannel
from .options import FlyOptions
from .recorder import Recorder

T = TypeVar("T")

Say = Callable[[str], None]
Progress = Callable[[str, float], None]

PHASE_S = VehicleSeconds(300.0)
"""Vehicle-time budget of one phase (take-off, landing, a mode change)."""


@dataclass
class LinkOutage:
    """One loss of the vehicle's heartbeat during the flight (vehicle seconds)."""

    start_s: float
    """Vehicle time of the last position before the loss."""
    detected_after_s: float
    """From that position to the agent declaring the link lost."""
    duration_s: float | None = None
    """Until the first position after it came back (None: it did not)."""
    mode_after: str | None = None
    """The vehicle's mode when the link came back."""
    action: str = ""
    """What the agent did."""

    def to_json_dict(self) -> dict[str, object]:
        return {k: (round(v, 3) if isinstance(v, float) else v)
                for k, v in dataclasses.asdict(self).items()}


@dataclass
class FlightContext:
    """One flight's shared state (see the module docstring). `say` prints a progress line."""

    world: World
    """The world flown in; re-timing for the autopilot's limits replaces it (never mutates)."""
    options: FlyOptions
    say: Say
    channel: GroundChannel | None
    progress: Progress | None
    clock: VehicleClock
    goal: np.ndarray
    """The goal flown to (a `goto` replaces the mission's)."""
    plan: PlanResult | None = None
    start: np.ndarray | None = None
    """Where the traverse starts: above the take-off's verified column (an abort returns here)."""
    recorder: Recorder = field(default_factory=Recorder)
    aborted: bool = False
    interrupted: bool = False
    """The ground station is being stopped (a signal): land on a verified spot."""
    paused: bool = False
    replan_goal: np.ndarray | None = None
    """A `goto` goal waiting for the offboard loop to replan."""
    segments: list[PlanSegment] = field(default_factory=list)
    """After a goto: each plan flown, from its first sample (the report judges each)."""
    outages: list[LinkOutage] = field(default_factory=list)
    phase: tuple[str, float] = ("connect", 0.0)
    landing_from: int | None = None
    """The recorded sample the final landing began at (the report judges it apart)."""
    started_utc: str = field(default_factory=lambda: time.strftime(
        "%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    follower: PathFollower | None = None
    """The path follower flying now (offboard): an interruption brakes with it."""
    on_change: Callable[[Change], Awaitable[tuple[bool, str]]] | None = None
    """How the phase flying now carries out a zone, clear_zone or goto (None: it cannot)."""
    handover: Handover | None = None
    """A new path planned in motion, for the follow loop to take over (flight.replanning)."""
    blocked: str | None = None
    """Why the vehicle holds with no path to its goal (a zone closed the last way)."""
    replan_reason: str = "goto"
    """What the stop-and-replan waiting in replan_goal is for."""
    replan_wall_s: float = 0.15
    """Wall seconds a replan in motion is expected to take (the last ones measured)."""
    timing_limits: dict[str, float] = field(default_factory=dict)
    """mission.vehicle fields the plans are timed with, below the vehicle's (flight.tuning's
    timing_limits: PX4 offboard's acceleration), for the replans in flight too."""
    goal_fields: dict[tuple[float, ...], np.ndarray] = field(default_factory=dict)
    """plan.replan.bare_goal_field per goal flown to (computed once, for every replan)."""

    @property
    def mission(self) -> Mission:
        return self.world.mission

    def require_start(self) -> np.ndarray:
        if self.start is None:
            raise FlightError("no start point")  # a sequencing bug: set before the take-off
        return self.start

    def require_plan(self) -> PlanResult:
        if self.plan is None:
            raise FlightError("no plan to fly")  # a sequencing bug: planned before flying
        return self.plan

    # --- status ---------------------------------------------------------------------------

    def status(self, phase: str, progress: float = 0.0, error: str | None = None) -> None:
        self.phase = (phase, progress)
        if self.channel is not None:
            self.channel.publish_status(phase, progress, error)

    def warn(self, text: str) -> None:
        """Something the operator should know and the flight goes on: stdout and status."""
        self.say(f"WARNING: {text}")
        self.status(*self.phase, error=f"warning: {text}")

    def plan_progress(self, stage: str, fraction: float) -> None:
        self.status("plan", fraction)
        if self.progress is not None:
            self.progress(stage, fraction)

    def announce_plan(self) -> None:
        plan = self.require_plan()
        self.say(f"plan: {plan.length_m:.1f} m ({plan.chosen}), clearance "
                 f"{plan.min_clearance_m:.2f} m, {plan.timed.duration_s:.1f} s, "
                 f"{len(plan.mission_waypoints)} mission waypoints, planned in "
                 f"{plan.timings_s['total']:.2f} s")
        if self.mission.link.mode == "mission":
            self.say(mission_legs_note(plan, self.world.free.clearance_m))
        if self.channel is not None:
            self.channel.publish_plan({**plan.to_json_dict(),
                                       "zones": [z.to_json_dict() for z in self.world.zones]})

    def keep_first_segment(self) -> None:
        """Before a new plan's segment: the plan flown so far as the first, if none is yet."""
        if not self.segments:
            self.segments.append(PlanSegment.of(0, self.require_plan(), self.goal))

    def announce_zones(self) -> None:
        """The zones changed and the plan did not: publish the plan with the zones now."""
        if self.channel is not None and self.plan is not None:
            self.channel.publish_plan({**self.plan.to_json_dict(),
                                       "zones": [z.to_json_dict() for z in self.world.zones]})

    async def safe(self, operation: Awaitable[object]) -> None:
        """Run a command whose failure the flight survives: say it (line, status)."""
        try:
            await operation
        except (LinkError, FlightError) as exc:
            self.status("fly", error=str(exc))
            self.say(f"command failed: {exc}")

    # --- planning and timing --------------------------------------------------------------

    async def plan_in_flight(self, start: np.ndarray, goal: np.ndarray) -> PlanResult:
        """Plan while a vehicle is connected: in a child process (see plan_in_process), or
        inline on virtual time, where the vehicle waits for us."""
        if self.clock.is_virtual():
            return plan_path(self.world, start, goal, seed=self.options.seed)
        return await plan_in_process(self.world, start, goal, self.options.seed)

    async def off_the_loop(self, work: Callable[..., T], *args: Any) -> T:
        """work(*args) inline on virtual time (the vehicle waits for us), else in a thread
        (the compiled loops release the GIL: the setpoint stream goes on)."""
        if self.clock.is_virtual():
            return work(*args)
        return await asyncio.to_thread(work, *args)

    def flight_deadline(self) -> LoopSeconds:
        """Loop time by which the path must be flown: four times its plan, plus a phase."""
        return self.clock.deadline(
            VehicleSeconds(4.0 * self.require_plan().timed.duration_s + PHASE_S),
            LoopSeconds(60.0))

    def record_from(self, backend: VehicleBackend, role: ModeRole, altitude_m: float) -> None:
        """Record from the first position in the flight's mode at the start's altitude."""
        self.recorder.start_when(lambda st: backend.is_mode(role) and st.position is not None
                                 and st.position[2] >= altitude_m - 0.5)


async def plan_in_thread(world: World, start: np.ndarray, goal: np.ndarray, seed: int | None,
                         progress: Progress | None) -> PlanResult:
    """plan_path off the event loop, before the vehicle is connected (with progress)."""
    return await asyncio.to_thread(plan_path, world, start, goal, seed=seed, progress=progress)


def _plan_quietly(world: World, start: np.ndarray, goal: np.ndarray,
                  seed: int | None) -> PlanResult:
    return plan_path(world, start, goal, seed=seed)


def _plan_in_child(world: World, start: np.ndarray, goal: np.ndarray,
                   seed: int | None) -> PlanResult:
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=context) as pool:
        return pool.submit(_plan_quietly, world, start, goal, seed).result()


async def plan_in_process(world: World, start: np.ndarray, goal: np.ndarray,
                          seed: int | None) -> PlanResult:
    """plan_path in a child process, while a vehicle is connected: compiled planner loops
    may hold the GIL for longer than a sped-up autopilot waits for a setpoint or heartbeat.
    Starting and joining the child blocks, so that happens in a thread."""
    return await asyncio.to_thread(_plan_in_child, world, start, goal, seed)
