"""The flight sequencer: plan -> connect -> preflight -> start check -> fence -> fly (offboard
or mission) -> land -> report, with the MQTT commands (abort, pause, resume, goto) on the way.

It owns every decision and is written once for both vehicle backends (`VehicleBackend`: our
pymavlink link or MAVSDK): a backend only says things to the autopilot its own way. The map
frame is anchored at the mission's home; map z is the altitude above home. Durations are
vehicle seconds (the backends' clock turns them into loop seconds for a sped-up SITL).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.controller import PathFollower
from ..core.heightmap import inflation_footprint
from ..core.timing import time_parameterize
from ..errors import FlightError, LinkError, MissionError
from ..link.clock import VehicleClock
from ..link.commands import fence_altitude_params
from ..link.watch import ForeignCommandWatch
from ..plan.mission_items import (
    FENCE_CEILING_MARGIN_M,
    fence_items,
    fence_margin_m,
    mission_legs_note,
    plan_mission_items,
)
from ..plan.pipeline import PlanResult, plan_path
from ..plan.world import World, column_clear, follower_settings, require_apart, require_free
from ..report.metrics import (
    FlightReport,
    FlightSamples,
    PlanSegment,
    battery_or_model_energy_wh,
    segmented_flight_metrics,
    write_report,
)
from .backend import ModeRole, VehicleBackend, VehicleState
from .channel import GroundChannel
from .options import FlyOptions
from .recorder import FlightRecord, Recorder
from .tuning import (
    LIMIT_PARAMETERS,
    TIMING_PARAMETERS,
    capped_limits,
    flight_parameters,
    offboard_velocity_gain,
    reported_parameters,
    timing_limits,
)
from .vehicles import open_backend

Say = Callable[[str], None]
Progress = Callable[[str, float], None]

PHASE_S = 300.0
"""Vehicle-time budget of one phase (take-off, landing, a mode change)."""
PREFLIGHT_S = 60.0
"""Vehicle-time budget for a position, home and a fix (ArduPilot's estimator takes ~30 s)."""
SETPOINT_LEAD_S = 1.0
"""Vehicle time a hold setpoint streams before OFFBOARD (PX4 refuses it without a stream)."""
STALE_POSITION_S = 0.5
"""Vehicle time without a new position after which offboard streams a hold instead of the
controller's last command (nothing is computed from a stale position)."""
STALE_FLOOR_S = 0.05
"""Loop seconds: the shortest such wait however fast the vehicle's clock runs."""
LINK_RETURN_S = 120.0
"""Vehicle time a lost link may take to come back before the flight is given up."""
HOME_FLOOR_RADIUS_M = 2.0
"""How far from where the vehicle says it stands its home's floor is looked for (its position's
error)."""
START_SETTLE_M = 0.3
"""How near the path's first point (and how still: m/s) the vehicle is brought, holding there,
before it follows the path: the real PX4 drifted 0.9 m sideways in a take-off climb (SIH SITL,
env3, 2026-12-20), which a follower starting from there flies as cross-track error."""
START_SETTLE_S = 15.0
"""Vehicle time that hold may take; then the path is followed from where the vehicle is."""
RESYNC_S = 1.0
"""Vehicle time of telemetry read after the link returns before deciding anything: mode and
armed come with the first heartbeat, the landed state and mission progress at 2 Hz."""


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

    def to_json_dict(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v)
                for k, v in dataclasses.asdict(self).items()}


@dataclass
class FlightOutcome:
    plan: PlanResult
    report: FlightReport
    samples: FlightSamples
    flavor: str
    mode: str
    aborted: bool = False


async def plan_in_thread(world: World, start: np.ndarray, goal: np.ndarray, seed: int | None,
                         progress: Progress | None) -> PlanResult:
    """plan_path off the event loop, before the vehicle is connected (with progress)."""
    return await asyncio.to_thread(plan_path, world, start, goal, seed=seed, progress=progress)


def _plan_quietly(world: World, start: np.ndarray, goal: np.ndarray,
                  seed: int | None) -> PlanResult:
    return plan_path(world, start, goal, seed=seed)


def _plan_in_child(world: World, start: np.ndarray, goal: np.ndarray,
                   seed: int | None) -> PlanResult:
    import concurrent.futures
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=context) as pool:
        return pool.submit(_plan_quietly, world, start, goal, seed).result()


async def plan_in_process(world: World, start: np.ndarray, goal: np.ndarray,
                          seed: int | None) -> PlanResult:
    """plan_path in a child process, while a vehicle is connected: compiled planner loops
    may hold the GIL for longer than a sped-up autopilot waits for a setpoint or heartbeat.
    Starting and joining the child blocks, so that happens in a thread."""
    return await asyncio.to_thread(_plan_in_child, world, start, goal, seed)


class FlightSequencer:
    """Sequences one `fly` (see the module docstring). `say` prints a progress line."""

    def __init__(self, world: World, options: FlyOptions, say: Say,
                 channel: GroundChannel | None = None, progress: Progress | None = None) -> None:
        self.world = world
        self.mission = world.mission
        self.options = options
        self.say = say
        self.channel = channel
        self.progress = progress
        self.clock = VehicleClock(options.speedup)
        self.plan: PlanResult | None = None
        self.goal = np.asarray(self.mission.goal, dtype=np.float64)
        """The goal flown to (a `goto` replaces the mission's)."""
        self.recorder = Recorder()
        self.aborted = False
        self._paused = False
        self._replan: np.ndarray | None = None
        """A `goto` goal waiting for the offboard loop to replan."""
        self.segments: list[PlanSegment] = []
        """After a goto: each plan flown, from its first sample (the report judges each)."""
        self.outages: list[LinkOutage] = []

    # --- status -------------------------------------------------------------------------------

    def status(self, phase: str, progress: float = 0.0, error: str | None = None) -> None:
        self._phase = (phase, progress)
        if self.channel is not None:
            self.channel.publish_status(phase, progress, error)

    def _warn(self, text: str) -> None:
        """Another system seems to command the vehicle: say so (stdout and status)."""
        self.say(f"WARNING: {text}")
        self.status(*getattr(self, "_phase", ("connect", 0.0)), error=f"warning: {text}")

    def _plan_progress(self, stage: str, fraction: float) -> None:
        self.status("plan", fraction)
        if self.progress is not None:
            self.progress(stage, fraction)

    def _announce_plan(self) -> None:
        plan = self.plan
        assert plan is not None
        self.say(f"plan: {plan.length_m:.1f} m ({plan.chosen}), clearance "
                 f"{plan.min_clearance_m:.2f} m, {plan.timed.duration_s:.1f} s, "
                 f"{len(plan.mission_waypoints)} mission waypoints, planned in "
                 f"{plan.timings_s['total']:.2f} s")
        if self.world.mission.link.mode == "mission":
            self.say(mission_legs_note(plan, self.world.free.clearance_m))
        if self.channel is not None:
            self.channel.publish_plan(plan.to_json_dict())

    def _publish_telemetry(self, state: VehicleState) -> None:
        from ..mqtt import telemetry_sample

        assert self.channel is not None and state.position is not None
        lat, lon, alt = state.lat_lon_alt
        self.channel.publish_telemetry(telemetry_sample(
            position_m=state.position.tolist(), velocity_m_s=state.velocity,
            yaw_deg=math.degrees(state.yaw_rad), lat_deg=lat, lon_deg=lon, alt_m=alt,
            battery_remaining=state.battery_remaining,
            battery_voltage_v=state.battery_voltage_v, mode=state.mode,
            armed=bool(state.armed)))

    # --- the flight ---------------------------------------------------------------------------

    async def run(self) -> FlightOutcome:
        try:
            return await self._run()
        except Exception as exc:
            self.status("failed", 0.0, str(exc))
            raise

    async def _run(self) -> FlightOutcome:
        mission = self.mission
        if self.options.plan is not None:
            self.plan = self.options.plan
            self._announce_plan()
        elif mission.start != "vehicle":
            self.status("plan")
            self.plan = await plan_in_thread(self.world, np.asarray(mission.start), self.goal,
                                             self.options.seed, self._plan_progress)
            self._announce_plan()
        self.status("connect")
        async with self._backend() as backend:
            backend.state.listeners.append(self.recorder)
            if getattr(backend, "conn", None) is not None:  # our link (MAVSDK hides its own)
                ForeignCommandWatch(backend.conn, self._warn)
            if self.channel is not None:
                backend.state.listeners.append(self._publish_telemetry)
            try:
                await self._fly(backend)
            except (FlightError, LinkError):
                self._report_failed_flight(self._record(backend))
                raise
            except asyncio.CancelledError:  # the ground station is being stopped
                await self._leave_safely(backend)
                self._report_failed_flight(self._record(backend))
                raise
            record = self._record(backend)
        return self._finish(record)

    @contextlib.asynccontextmanager
    async def _backend(self) -> AsyncIterator[VehicleBackend]:
        async with open_backend(self.mission, self.options, self.clock, self.say) as backend:
            yield backend

    async def _fly(self, backend: VehicleBackend) -> None:
        mission = self.mission
        # Position at a rate the controller can use, capped in wall time when sped up.
        await backend.request_telemetry(
            min(mission.controller.rate_hz, max(10.0, 400.0 / self.clock.speedup)))
        self.status("preflight")
        here = await backend.preflight(max(PREFLIGHT_S, mission.link.connect_timeout_s))
        backend.state.home_floor_m = self._home_floor(here)
        start = self._start_point(here)
        if self.plan is None:
            self.status("plan")
            self.plan = await self._plan_in_flight(start, self.goal)
            self._announce_plan()
        self._check_vertical_legs(start)
        self.status("fence")
        hm, v = self.world.height_map, mission.vehicle
        await backend.upload_fence(
            fence_items(hm.x_max, hm.y_max, mission.home,
                        fence_margin_m(v.max_speed_m_s, v.max_accel_m_s2)),
            fence_altitude_params(backend.flavor, mission.map.ceiling_m + FENCE_CEILING_MARGIN_M
                                  - backend.state.home_floor_m))  # a cap above home
        commands = asyncio.create_task(self._commands(backend))
        try:
            async with self._flight_parameters(backend):
                if mission.link.mode == "mission":
                    await self._fly_mission(backend, start)
                else:
                    await self._fly_offboard(backend, start)
        finally:
            commands.cancel()

    @contextlib.asynccontextmanager
    async def _flight_parameters(self, backend: VehicleBackend) -> AsyncIterator[None]:
        """Fly within the autopilot's limits and with the parameters of
        tuning.flight_parameters; say what was read and set; restore every value set however
        the flight ends (success, failure, abort)."""
        await self._within_autopilot_limits(backend)
        reported = reported_parameters(backend.flavor, self.mission)
        read = [f"{name} {value:g}" for name, value in
                zip(reported, await self._read_parameters(backend, reported)) if value is not None]
        if read:
            self.say(f"autopilot parameters: {', '.join(read)}")
        wanted = flight_parameters(backend.flavor, self.mission)
        restore: dict[str, float] = {}
        try:
            for name, value in wanted.items():
                try:
                    before = await backend.get_param(name)
                    if not math.isclose(before, value, rel_tol=1e-6, abs_tol=1e-6):
                        await backend.set_param(name, value)
                        restore[name] = before
                except LinkError as exc:
                    self.say(f"parameter {name} not set for the flight: {exc}")
            if restore:
                self.say("autopilot parameters set for the flight (restored after it): "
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
                    self.say(f"parameter {name} NOT restored to {before:g}: {exc}")
            if restored:
                self.say(f"autopilot parameters restored: {', '.join(restored)}")

    @staticmethod
    async def _read_parameters(backend: VehicleBackend,
                               names: tuple[str, ...]) -> list[float | None]:
        """Each parameter's value, None where the vehicle has none by that name."""
        values = await asyncio.gather(*(backend.get_param(name) for name in names),
                                      return_exceptions=True)
        return [v if isinstance(v, float) else None for v in values]

    async def _within_autopilot_limits(self, backend: VehicleBackend) -> None:
        """Where the autopilot is set slower than the mission's vehicle, fly (and re-time the
        plan) with the autopilot's limits: it would cap the setpoints there anyway."""
        names = tuple(LIMIT_PARAMETERS.get(backend.flavor, LIMIT_PARAMETERS["px4"]))
        names += tuple(TIMING_PARAMETERS.get(backend.flavor, {}))
        values = dict(zip(names, await self._read_parameters(backend, names)))
        values = {k: v for k, v in values.items() if v is not None}
        capped = capped_limits(backend.flavor, self.mission, values)
        if self.plan is None:
            return
        self.mission = self.mission.with_overrides(vehicle=capped) if capped else self.mission
        self.world = dataclasses.replace(self.world, mission=self.mission)
        slower = timing_limits(backend.flavor, self.mission, values)
        if not capped and not slower:
            return
        v, plan = self.mission.vehicle.model_copy(update=slower), self.plan
        spacing = float(np.linalg.norm(np.diff(plan.waypoints, axis=0), axis=1).max())
        timed = time_parameterize(plan.waypoints, v.max_speed_m_s, v.max_climb_m_s,
                                  v.max_descent_m_s, v.max_accel_m_s2,
                                  max_step_m=max(spacing, self.mission.smoothing.resample_step_m))
        self.plan = dataclasses.replace(plan, timed=timed)
        if not capped and abs(timed.duration_s - plan.timed.duration_s) < 0.05:
            return  # nothing a user would notice: the limit does not bind on this path
        said = []
        if capped:
            said.append("its limits: " + ", ".join(f"{k} {v:g}" for k, v in capped.items()))
        if slower:
            said.append("timed with room for the follower: "
                        + ", ".join(f"{k} {v:g}" for k, v in slower.items()))
        before, after = f"{plan.timed.duration_s:.1f}", f"{timed.duration_s:.1f}"
        if before == after:  # capped where the path never reaches the limit
            self.say(f"flying within the {backend.flavor} autopilot's limits; the plan's "
                     f"{after} s is unchanged ({'; '.join(said)})")
        else:
            self.say(f"plan re-timed for the {backend.flavor} autopilot {before} -> {after} s "
                     f"({'; '.join(said)})")

    async def _plan_in_flight(self, start: np.ndarray, goal: np.ndarray) -> PlanResult:
        """Plan while a vehicle is connected: in a child process (see plan_in_process), or
        inline on virtual time, where the vehicle waits for us."""
        if self.clock.is_virtual():
            return plan_path(self.world, start, goal, seed=self.options.seed)
        return await plan_in_process(self.world, start, goal, self.options.seed)

    def _home_floor(self, here: np.ndarray) -> float:
        """The map height the vehicle stands on (home, where it arms): the lowest matter within
        HOME_FLOOR_RADIUS_M, so that near a roof's edge it is the ground below, and a wrong
        roof can only raise the flight, never lower it."""
        hm = self.world.height_map
        footprint = inflation_footprint(HOME_FLOOR_RADIUS_M, hm.resolution_m)
        reach = footprint.shape[0] // 2
        row, col = hm.cell_of(here[:2])
        rows, cols = np.nonzero(footprint)
        rows, cols = rows + int(row) - reach, cols + int(col) - reach
        inside = (rows >= 0) & (rows < hm.rows) & (cols >= 0) & (cols < hm.cols)
        # Every cell within reach; outside the map is open ground.
        floor = float(hm.heights[rows[inside], cols[inside]].min()) if inside.all() else 0.0
        floor = max(floor, 0.0)
        if floor > 0.05:
            self.say(f"the vehicle stands on matter {floor:.1f} m high (a roof in the map): "
                     "its heights above home count from there")
        return floor

    def _start_point(self, here: np.ndarray) -> np.ndarray:
        """The path's first point, checked against where the vehicle is."""
        mission = self.mission
        if mission.start == "vehicle":
            xy = here[:2]
            floor = float(self.world.free.height_at(xy[None])[0])
            start = np.array([xy[0], xy[1], max(floor + 1.0, self.world.free.lo[2] + 1.0)])
            require_apart(self.world, start, self.goal)
            return require_free(self.world, "start (from the vehicle)", start)
        start = np.asarray(mission.start, dtype=np.float64)
        off = float(np.linalg.norm(here[:2] - start[:2]))
        if off > mission.link.start_tolerance_m:
            raise FlightError(
                f"the vehicle is {off:.1f} m from the mission's start ({start[0]:g}, "
                f"{start[1]:g}); tolerance {mission.link.start_tolerance_m:g} m "
                f"(link.start_tolerance_m), or set start: vehicle")
        return start

    def _check_vertical_legs(self, start: np.ndarray) -> None:
        """The take-off climb and the landing descent are flown vertically: they must keep
        the clearance from everything but the ground they leave or land on."""
        for label, point in (("take-off climb at the start", start),
                             ("landing descent at the goal", self.goal)):
            if not column_clear(self.world, point):
                raise FlightError(
                    f"the {label} ({point[0]:g}, {point[1]:g}) passes within the "
                    f"{self.world.free.clearance_m:g} m clearance of nearby matter")

    def _record_from(self, backend: VehicleBackend, role: ModeRole, altitude_m: float) -> None:
        """Record from the first position in the flight's mode at the start's altitude."""
        self.recorder.start_when(lambda st: backend.is_mode(role) and st.position is not None
                                 and st.position[2] >= altitude_m - 0.5)

    def _flight_deadline(self) -> float:
        """Loop time by which the path must be flown: four times its plan, plus a phase."""
        assert self.plan is not None
        return self.clock.deadline(4.0 * self.plan.timed.duration_s + PHASE_S, 60.0)

    async def _landed(self, backend: VehicleBackend, what: str, timeout_s: float) -> None:
        """Until on the ground (the vehicle lands by itself: a lost link is ridden out): the
        recording ends there; then until disarmed."""
        while True:
            try:
                await backend.wait_landed(what, timeout_s)
                break
            except LinkError:
                if not backend.state.link_lost:
                    raise
                outage = await self._ride_out_outage(backend, f"during the {what}",
                                                     "the vehicle lands by itself")
                outage.action = f"kept watching the {what}"
        self.recorder.stop()
        await backend.settle_disarmed(timeout_s / 4)

    async def _leave_safely(self, backend: VehicleBackend) -> None:
        """Cancelled (SIGINT, SIGTERM, SIGHUP in the CLI): leave the vehicle safe before the
        link closes. A mission flies on to its own landing; anything else (offboard, a
        take-off) holds and lands where it is. A second cancellation stops at once."""
        task = asyncio.current_task()
        if task is not None:
            task.uncancel()
        state = backend.state
        self.status("interrupted")
        if state.armed is not True or state.on_ground:
            self.say("interrupted on the ground")
            with contextlib.suppress(FlightError, LinkError):
                await backend.settle_disarmed(10.0)
            return
        if backend.is_mode("mission"):
            self.say("interrupted: the vehicle flies on; the mission's last item lands it")
            return
        self.say("interrupted: hold, then land where the vehicle is")
        try:
            await self._safe(backend.set_mode("hold", PHASE_S))
            await backend.hold_vehicle_time(1.0, PHASE_S)
            await backend.land(PHASE_S)
            await self._landed(backend, "the landing in place", PHASE_S)
        except (FlightError, LinkError) as exc:
            self.say(f"could not land the vehicle: {exc}")

    # --- offboard (the thesis's controller) ---------------------------------------------------

    def _follower(self, plan: PlanResult, flavor: str) -> PathFollower:
        settings = dataclasses.replace(follower_settings(self.mission),
                                       velocity_gain=offboard_velocity_gain(flavor))
        return PathFollower(plan.timed.points, plan.timed.speed_m_s, settings)

    async def _fly_offboard(self, backend: VehicleBackend, start: np.ndarray) -> None:
        assert self.plan is not None
        state = backend.state
        self.status("takeoff")
        await backend.takeoff(float(start[2]), PHASE_S)
        follower = self._follower(self.plan, backend.flavor)
        # Load the compiled kernels before the setpoint stream starts: at a high speedup the
        # first call's delay (0.2 s with an empty numba cache) would leave the stream stale.
        self._follower(self.plan, backend.flavor).update(state.time_s, self.plan.timed.points[0],
                                                         state.yaw_rad)
        try:
            await backend.start_offboard(PHASE_S)
            await self._settle_at(backend, self.plan.timed.points[0])
            # From here (ArduPilot took off in GUIDED already: not from the climb).
            self._record_from(backend, "offboard", float(start[2]))
            self.say(f"following the path in {state.mode}")
            deadline = self._flight_deadline()
            holding = False  # paused, stopped on the path, and held there
            while not self.aborted:
                outage = await self._next_offboard_position(backend)
                if outage is not None:
                    deadline += self.clock.loop_s(outage.duration_s or 0.0)
                    follower.hold(state.time_s, state.position)
                backend.check_alive("in flight")
                if self.aborted:
                    break
                if not self._paused and not backend.is_mode("offboard"):
                    raise FlightError(f"the vehicle left offboard (now {state.mode}): "
                                      "failsafe or pilot override")
                if self._replan is not None:
                    follower = await self._replan_offboard(backend)
                if self._paused:  # brake along the path, then hold on it where it stopped
                    if not holding:
                        follower.brake(state.time_s)
                        if follower.stopped and float(
                                np.linalg.norm(state.velocity)) <= START_SETTLE_M:
                            # On the path, not where the vehicle is: the real PX4 stopped 1 m
                            # off it after braking, then crept 0.7 m further in its hold.
                            backend.hold_at(follower.reference_point)
                            holding = True
                    if holding:
                        await backend.send_velocity(None)
                        follower.hold(state.time_s, state.position)
                        continue
                else:
                    holding = False
                    follower.release(state.time_s)
                assert state.position is not None
                command = follower.update(state.time_s, state.position, state.yaw_rad,
                                          np.asarray(state.velocity))
                await backend.send_velocity(None if command.done else command)
                if not command.done:
                    self.recorder.note_command(command.east_m_s, command.north_m_s,
                                               command.up_m_s)
                self.status("fly", follower.s_ref_m / max(follower.length_m, 1e-9))
                if command.done:
                    break
                if self.clock.left(deadline) <= 0:
                    raise FlightError("the path was not finished within four times its plan")
            if self.aborted:
                await self._abort(backend)
                return
            self.say("goal reached: landing")
            await backend.hold_vehicle_time(1.0, PHASE_S)
            self.status("land")
            await backend.land(PHASE_S)
            await self._landed(backend, "landing", PHASE_S)
        finally:
            await backend.end_offboard()

    async def _settle_at(self, backend: VehicleBackend, point: np.ndarray) -> None:
        """Hold at `point` until the vehicle is within START_SETTLE_M of it and nearly still,
        or START_SETTLE_S have passed (then say how far off it is)."""
        state = backend.state
        if not backend.hold_at(point):
            return
        await backend.send_velocity(None)

        def off_m() -> float:
            return float(np.linalg.norm(np.asarray(state.position) - point))

        def settled() -> bool:
            return (off_m() <= START_SETTLE_M
                    and float(np.linalg.norm(state.velocity)) <= START_SETTLE_M)

        until = state.time_s + START_SETTLE_S
        await backend.wait_until(lambda: settled() or state.time_s >= until,
                                 "the vehicle at the path's start", PHASE_S)
        if not settled():
            self._warn(f"the vehicle is {off_m():.2f} m from the path's start after "
                       f"{START_SETTLE_S:g} s holding there: following from where it is")
        backend.release_hold()

    async def _next_offboard_position(self, backend: VehicleBackend) -> LinkOutage | None:
        """Until a new position. Without one for STALE_POSITION_S the setpoint becomes a hold;
        a lost link is ridden out (hold, wait, resynchronise, take the vehicle back into
        offboard if it failed safe into a hold): the outage, else None."""
        state = backend.state
        seen = state.positions
        stale_at = self.clock.deadline(STALE_POSITION_S, STALE_FLOOR_S)
        give_up = self.clock.deadline(PHASE_S, 60.0)
        held = False
        while state.positions == seen or state.link_lost:  # a position, then the loss timer
            if state.link_lost:
                await backend.send_velocity(None)
                outage = await self._ride_out_outage(
                    backend, "in offboard",
                    "holding (a position setpoint at the stopping point of the last position); "
                    "should they not reach it, the autopilot fails safe by itself (PX4: "
                    "COM_OF_LOSS_T then COM_OBL_RC_ACT; ArduPilot GUIDED stops after "
                    "GUID_TIMEOUT)")
                await self._take_back_offboard(backend, outage)
                return outage
            backend.check_alive("in flight")
            if not held and self.clock.left(stale_at) <= 0:
                await backend.send_velocity(None)
                held = True
            left = self.clock.left(give_up)
            if left <= 0:
                raise FlightError(f"timed out after {PHASE_S:g} s waiting for a position "
                                  "in offboard")
            await state.changed(min(left, self.clock.loop_s(STALE_POSITION_S / 2, 0.01)))
        return None

    async def _ride_out_outage(self, backend: VehicleBackend, where: str,
                               doing: str) -> LinkOutage:
        """The link is lost: say so (line, status), wait up to LINK_RETURN_S for it, then
        read RESYNC_S of fresh telemetry. LinkError if it does not come back."""
        state = backend.state
        now = self.clock.now()
        received = state.received_at if state.received_at is not None else now
        outage = LinkOutage(state.time_s, (now - received) * self.clock.speedup)
        self.outages.append(outage)
        positions_at_loss = state.positions
        lost = (f"link lost {where} at t={outage.start_s:.1f} s (no heartbeat from the vehicle; "
                f"detected {outage.detected_after_s:.1f} s after its last position)")
        self.say(f"{lost}: {doing}")
        self.status("link_lost", 0.0, lost)
        deadline = self.clock.deadline(LINK_RETURN_S, 10.0)
        while True:
            while state.link_lost:
                left = self.clock.left(deadline)
                if left <= 0:
                    outage.action = f"waited {LINK_RETURN_S:g} s; the link did not come back"
                    raise LinkError(f"link to the vehicle lost {where} and not back within "
                                    f"{LINK_RETURN_S:g} s")
                await state.changed(min(left, self.clock.loop_s(0.5, 0.01)))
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
        self.say(f"link back after {outage.duration_s:.1f} s: the vehicle is in {state.mode}, "
                 f"{'armed' if state.armed else 'disarmed'}"
                 f"{', on the ground' if state.on_ground else ''}, at "
                 f"({here[0]:.1f}, {here[1]:.1f}, {here[2]:.1f})")
        return outage

    async def _not_continued(self, backend: VehicleBackend, outage: LinkOutage) -> None:
        """After an outage, the vehicle is in a state the flight does not go on from: say so,
        watch a failsafe landing to its end (for the report), then LinkError (exit 4)."""
        state = backend.state
        if state.armed is True and not state.on_ground:
            outage.action = f"the vehicle had failed safe into {state.mode}: watched it land"
            self.say(f"the vehicle failed safe into {state.mode} during the outage: it is not "
                     "taken back; watching it land")
            with contextlib.suppress(FlightError, LinkError):
                await self._landed(backend, f"the vehicle's own {state.mode}", 4 * PHASE_S)
        else:
            outage.action = f"none: the vehicle was on the ground in {state.mode}"
        self.status("failed", 0.0, f"link lost; {outage.action}")
        raise LinkError(f"link to the vehicle lost in flight for {outage.duration_s:.1f} s; "
                        f"{outage.action}: the flight could not finish")

    async def _take_back_offboard(self, backend: VehicleBackend, outage: LinkOutage) -> None:
        """Resume following: still in offboard, or back into it from a failsafe hold."""
        state = backend.state
        if state.armed is not True or state.on_ground:
            await self._not_continued(backend, outage)
        if backend.is_mode("offboard"):
            outage.action = "held; the vehicle stayed in offboard: following resumed"
        elif backend.is_mode("hold"):
            failsafe = state.mode
            try:  # as at the start: a hold setpoint streamed for a second, then OFFBOARD
                await backend.start_offboard(PHASE_S)
            except (FlightError, LinkError) as exc:
                outage.action = f"the vehicle failed safe into {failsafe}; offboard refused"
                raise LinkError(f"link lost in flight; {outage.action}: {exc}") from None
            outage.action = (f"held; the vehicle had failed safe into {failsafe}: offboard "
                             "re-entered, following resumed")
        else:
            await self._not_continued(backend, outage)
        self.say(f"link outage ridden out: {outage.action}")

    async def _replan_offboard(self, backend: VehicleBackend) -> PathFollower:
        """`goto`: hold, plan from here to the new goal, verify, and follow the new path."""
        goal, self._replan = self._replan, None
        self._paused = True
        await backend.send_velocity(None)
        assert backend.state.position is not None and goal is not None
        here = backend.state.position.copy()
        if not self.segments:
            self.segments.append(PlanSegment.of(0, self.plan, self.goal))
        self.say(f"goto ({goal[0]:g}, {goal[1]:g}, {goal[2]:g}): replanning from "
                 f"({here[0]:.1f}, {here[1]:.1f}, {here[2]:.1f})")
        try:
            self.plan = await self._plan_in_flight(here, goal)
        except (MissionError, FlightError) as exc:
            self.status("fly", error=f"goto refused: {exc}")
            self.say(f"goto refused: {exc}")
            raise FlightError(f"goto refused: {exc}") from None
        finally:
            self._paused = False
        self._announce_plan()
        self.goal = goal
        self.segments.append(PlanSegment.of(len(self.recorder.t_s), self.plan, goal))
        return self._follower(self.plan, backend.flavor)

    # --- mission mode -------------------------------------------------------------------------

    async def _fly_mission(self, backend: VehicleBackend, start: np.ndarray) -> None:
        assert self.plan is not None
        state = backend.state
        items = plan_mission_items(self.plan, self.mission, backend.flavor,
                                   backend.state.home_amsl_m, backend.state.home_floor_m)
        self.status("upload")
        await backend.upload_mission(items)
        self.say(f"mission uploaded and verified: {len(items)} items")
        self.status("takeoff")
        self._record_from(backend, "mission", float(start[2]))
        await backend.start_mission(float(start[2]), PHASE_S)
        self.say("flying the mission")
        land_seq = len(items) - 1  # the final NAV_LAND: current once every waypoint is reached
        deadline = self._flight_deadline()
        while state.mission_seq < land_seq:
            if self.aborted:
                await self._abort(backend)
                return
            if state.link_lost:
                outage = await self._ride_out_outage(
                    backend, "during the mission",
                    "the vehicle flies its mission on by itself; waiting for the link")
                deadline += self.clock.loop_s(outage.duration_s or 0.0)
                if not (backend.is_mode("mission") or self._paused
                        or state.mission_seq >= land_seq):
                    await self._not_continued(backend, outage)
                outage.action = f"kept monitoring the mission (now at item {state.mission_seq})"
                self.say(f"link outage ridden out: {outage.action}")
                continue
            backend.check_alive("in flight")
            if not self._paused and state.on_ground and not backend.is_mode("mission"):
                raise FlightError(f"the vehicle landed in {state.mode} before the mission's end")
            self.status("fly", max(state.mission_seq, 0) / land_seq)
            left = self.clock.left(deadline)
            if left <= 0:
                raise FlightError("the mission was not finished within four times its plan")
            await state.changed(min(left, self.clock.loop_s(0.25, 0.05)))
        self.status("land")
        self.say("last waypoint reached: landing")
        await self._landed(backend, "landing", PHASE_S)

    # --- commands from the ground channel (MQTT) -------------------------------------------------

    async def _commands(self, backend: VehicleBackend) -> None:
        if self.channel is None:
            return
        from ..mqtt import Abort, Goto, Pause, Resume

        mission_mode = self.mission.link.mode == "mission"
        while True:
            command = await self.channel.commands.get()
            self.say(f"command: {command}")
            match command:
                case Abort():
                    self.aborted = True
                    backend.state.notify()
                case Pause():
                    self._paused = True
                    if mission_mode:
                        await self._safe(backend.set_mode("hold", PHASE_S))
                case Resume():
                    self._paused = False
                    if mission_mode:
                        await self._safe(backend.set_mode("mission", PHASE_S))
                case Goto(goal=goal):
                    if mission_mode:
                        self.status("fly", error="goto is supported in offboard mode only")
                        continue
                    try:  # a goal that cannot be flown to is refused here, the flight unchanged
                        self._replan = require_free(self.world, "goto goal", goal)
                    except MissionError as exc:
                        self.status("fly", error=f"goto refused: {exc}")
                        self.say(f"goto refused: {exc}")

    async def _safe(self, operation: object) -> None:
        try:
            await operation  # type: ignore[misc]
        except (LinkError, FlightError) as exc:
            self.status("fly", error=str(exc))
            self.say(f"command failed: {exc}")

    async def _abort(self, backend: VehicleBackend) -> None:
        """Hold, then return to launch and wait for the landing."""
        self.status("abort")
        self.say("abort: hold, then return to launch")
        await self._safe(backend.set_mode("hold", PHASE_S))
        await backend.hold_vehicle_time(1.0, PHASE_S)
        await backend.return_to_launch()
        await self._landed(backend, "return to launch", 4 * PHASE_S)

    # --- report ---------------------------------------------------------------------------------

    def _record(self, backend: VehicleBackend) -> FlightRecord:
        assert self.plan is not None
        return FlightRecord(self.recorder.samples(self.plan.waypoints), backend.state.collisions,
                            backend.energy_used_j(), backend.flavor)

    def _report_failed_flight(self, record: FlightRecord) -> None:
        """Still write the report of what was flown, when something was (for the post-mortem)."""
        if self.plan is None or not len(record.samples.t_s) or self.options.report_dir is None:
            return
        with contextlib.suppress(Exception):  # the flight's own error is the one to report
            self._finish(record)
            self.say(f"report of the failed flight: {self.options.report_dir}")

    def _finish(self, record: FlightRecord) -> FlightOutcome:
        assert self.plan is not None
        planned = self.plan.waypoints
        samples = record.samples
        if len(samples.t_s) == 0:
            raise FlightError("no position samples were recorded during the flight")
        energy_wh, source = battery_or_model_energy_wh(record.energy_j, samples)
        if source == "model":
            self.say(f"the vehicle's battery data are implausible ({record.energy_j / 3600:.2f}"
                     " Wh): energy from the power model")
        segments = self.segments or [PlanSegment.of(0, self.plan, self.goal)]
        report, cross_track = segmented_flight_metrics(
            samples.t_s, samples.position, segments,
            goal_tolerance_m=self.mission.controller.goal_tolerance_m,
            collisions=record.collisions, energy_wh=energy_wh, energy_source=source,
            objective=self.plan.objective)
        samples = dataclasses.replace(samples, cross_track_m=cross_track)
        if self.outages:
            report = dataclasses.replace(
                report, link_outages=tuple(o.to_json_dict() for o in self.outages))
            self.say("link outages: " + "; ".join(
                f"t={o.start_s:.1f} s for "
                f"{'ever' if o.duration_s is None else f'{o.duration_s:.1f} s'}: {o.action}"
                for o in self.outages))
        if self.options.report_dir is not None:
            write_report(self.options.report_dir, report, samples)
            from ..report.plots.flight import plot_flight

            plot_flight(Path(self.options.report_dir) / "flight.png", samples, planned, report,
                        height_map=self.world.height_map,
                        title=f"{self.mission.name}: {self.mission.link.mode} flight")
        self.status("done", 1.0)
        return FlightOutcome(self.plan, report, samples, record.flavor, self.mission.link.mode,
                             self.aborted)


async def fly(world: World, options: FlyOptions, say: Say, progress: Progress | None = None,
              channel: GroundChannel | None = None) -> FlightOutcome:
    """Plan and fly the world's mission. Status, plan and telemetry go to `channel`, or to the
    mission's MQTT broker when it has an mqtt section; commands come from there."""
    mqtt_settings = world.mission.mqtt
    if channel is not None or mqtt_settings is None:
        return await FlightSequencer(world, options, say, channel, progress).run()
    from ..mqtt import MqttBridge

    async with MqttBridge(mqtt_settings) as mqtt:
        return await FlightSequencer(world, options, say, mqtt, progress).run()
