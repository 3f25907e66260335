"""The flight sequencer: plan -> connect -> preflight -> start check -> fence -> fly (offboard
or mission) -> land -> report, with the MQTT commands (abort, pause, resume, goto) on the way.

This module holds the order; each phase lives in its own (offboard.py, mission_mode.py,
landing.py, outage.py, ground_commands.py, parameters.py, outcome.py) and takes the flight's
context (context.py). All is written once for both vehicle backends (`VehicleBackend`: our
pymavlink link or MAVSDK): a backend only says things to the autopilot its own way. The map
frame is anchored at the mission's home; map z is the altitude above home. Durations are
vehicle seconds (the backends' clock turns them into loop seconds for a sped-up SITL).
"""

from __future__ import annotations

import asyncio
import math
import random
from pathlib import Path

import numpy as np

from ..errors import FlightError, LinkError
from ..link.clock import VehicleClock
from ..link.commands import fence_altitude_params
from ..plan.mission_items import FENCE_CEILING_MARGIN_M, mission_fence, zones_left_out_note
from ..plan.world import World, column_clear, home_floor_m, require_apart, require_free
from .backend import VehicleBackend, VehicleState
from .channel import GroundChannel
from .context import PHASE_S, FlightContext, Progress, Say, plan_in_thread
from .ground_commands import ON_THE_GROUND, obey_commands, refuse_unread
from .landing import leave_safely
from .mission_mode import fly_mission
from .offboard import fly_offboard
from .options import FlyOptions
from .outcome import FlightOutcome, finish, flight_record, report_failed_flight
from .parameters import flight_parameters_set
from .replanning import goal_field_for
from .vehicles import open_backend

PREFLIGHT_S = 60.0
"""Vehicle-time budget for a position, home and a fix (ArduPilot's estimator takes ~30 s)."""
LISTEN_S = 3.0
"""Vehicle seconds listened for other ground stations before the first change to the vehicle
(three of their heartbeats at 1 Hz)."""
LISTEN_READY_S = 1.5
"""Vehicle seconds listened at least after the vehicle is ready: ArduPilot's and the stub's
HEARTBEAT (mode, armed) comes at 1 Hz, and another station's first command may wait for the
same readiness (ArduPilot refuses GUIDED before its estimator has a position)."""
LISTEN_JITTER_S = 1.5
"""Up to this many vehicle seconds more, at random (see _listen_for_other_stations)."""


class FlightSequencer:
    """Sequences one `fly` (see the module docstring)."""

    def __init__(self, world: World, options: FlyOptions, say: Say,
                 channel: GroundChannel | None = None, progress: Progress | None = None) -> None:
        self.ctx = FlightContext(world, options, say, channel, progress,
                                 VehicleClock(options.speedup),
                                 goal=np.asarray(world.mission.goal, dtype=np.float64))
        self._holding: asyncio.Task[None] | None = None

    async def run(self) -> FlightOutcome:
        try:
            return await self._run()
        except Exception as exc:
            self.ctx.status("failed", 0.0, str(exc))
            raise

    async def _run(self) -> FlightOutcome:
        ctx = self.ctx
        mission = ctx.mission
        if ctx.options.plan is not None:
            ctx.plan = ctx.options.plan
            ctx.announce_plan()
        elif mission.start != "vehicle":
            ctx.status("plan")
            ctx.plan = await plan_in_thread(ctx.world, np.asarray(mission.start), ctx.goal,
                                            ctx.options.seed, ctx.plan_progress)
            ctx.announce_plan()
        ctx.status("connect")
        async with open_backend(mission, ctx.options, ctx.clock, ctx.say) as backend:
            backend.state.listeners.append(ctx.recorder)
            backend.watch_foreign_commands(ctx.warn, lambda line: self._on_commander(backend,
                                                                                   line))
            if ctx.channel is not None:
                backend.state.listeners.append(self._publish_telemetry)
            commands = asyncio.create_task(obey_commands(ctx, backend))
            try:
                await self._fly(backend)
            except (FlightError, LinkError) as exc:
                report_failed_flight(ctx, flight_record(ctx, backend))
                refuse_unread(ctx, f"the flight failed: {exc}")
                raise
            except asyncio.CancelledError:  # the ground station is being stopped
                await leave_safely(ctx, backend)
                report_failed_flight(ctx, flight_record(ctx, backend))
                refuse_unread(ctx, "the ground station was stopped")
                raise
            finally:
                commands.cancel()
            await backend.read_wind_settings()
            record = flight_record(ctx, backend)
        refuse_unread(ctx, "the flight has ended")
        return finish(ctx, record)

    async def _fly(self, backend: VehicleBackend) -> None:
        ctx = self.ctx
        mission = ctx.mission
        # Position at a rate the controller can use, capped in wall time when sped up.
        await backend.request_telemetry(
            min(mission.controller.rate_hz, max(10.0, 400.0 / ctx.clock.speedup)))
        ctx.status("preflight")
        here = await backend.preflight(max(PREFLIGHT_S, mission.link.connect_timeout_s))
        backend.state.home_floor_m = self._home_floor(here)
        start = ctx.start = self._start_point(here)
        if ctx.plan is None:
            ctx.status("plan")
            ctx.plan = await ctx.plan_in_flight(start, ctx.goal)
            ctx.announce_plan()
        self._check_vertical_legs(start)
        if ctx.channel is not None:  # a zone or goto may come: its replan's field, ready
            await goal_field_for(ctx, ctx.world, ctx.goal)
        await self._listen_for_other_stations(backend)
        ctx.status("fence")
        hm = ctx.world.height_map
        # A cap above home at the map's highest ceiling (the fence has one altitude; a
        # per-cell ceiling below it is kept by the verified plan).
        if (left_out := zones_left_out_note(ctx.world.zones)) is not None:
            ctx.say(left_out)
        await backend.upload_fence(
            mission_fence(mission, hm.x_max, hm.y_max, ctx.world.zones),
            fence_altitude_params(backend.flavor, hm.ceiling_m + FENCE_CEILING_MARGIN_M
                                  - backend.state.home_floor_m))  # a cap above home
        if ctx.aborted:
            ctx.status("abort")
            ctx.say("aborted before the take-off: the vehicle stays on the ground")
            return
        async with flight_parameters_set(ctx, backend):
            if ctx.mission.link.mode == "mission":
                await fly_mission(ctx, backend, start)
            else:
                await fly_offboard(ctx, backend, start)

    async def _listen_for_other_stations(self, backend: VehicleBackend) -> None:
        """Before anything on the vehicle is changed (fence, parameters, arming): listen at
        least LISTEN_S of vehicle time since connecting and LISTEN_READY_S since the vehicle
        was ready, and a random 0..LISTEN_JITTER_S more, for another ground station commanding
        the vehicle (link/watch.py); FlightError if one does, else claim the vehicle (our
        heartbeat says so from now on). The jitter breaks the tie of two agents started
        together: the first to end its listening claims, the other hears the claim within
        its own and refuses. Claims crossing on the link (ends within the link's latency):
        each hears the other's before arming, both refuse (the safe side)."""
        if not backend.watches_stations:
            return
        ctx = self.ctx
        seed = ctx.options.seed or 0  # on virtual time a flight stays deterministic
        rng = random.Random(seed) if ctx.clock.is_virtual() else random.SystemRandom()
        listen_s = max(LISTEN_READY_S, LISTEN_S - backend.listened_s()) + \
            rng.uniform(0.0, LISTEN_JITTER_S)
        until = backend.state.time_s + listen_s
        await backend.wait_until(lambda: backend.foreign_commander() is not None
                                 or backend.state.time_s >= until,
                                 "the listening for other ground stations", listen_s + 30.0)
        backend.refuse_if_commanded()
        backend.claim_vehicle()

    def _on_commander(self, backend: VehicleBackend, line: str) -> None:
        """Another ground station commands the vehicle: on the ground the take-off is refused
        (before arming); in flight warn and hold where the vehicle is (offboard: braking on the
        verified path; mission mode: the autopilot's hold) until a resume."""
        ctx = self.ctx
        if ctx.phase[0] in ON_THE_GROUND:
            ctx.say(line)  # the listening, or the check before arming, refuses
            return
        if ctx.phase[0] not in ("takeoff", "fly", "paused") or ctx.aborted or ctx.interrupted:
            ctx.warn(line)  # landing, aborting: what the flight does is already a stop
            return
        ctx.warn(f"{line}; holding (resume to fly on)")
        if ctx.paused:
            return
        ctx.paused = True
        backend.state.notify()
        if ctx.mission.link.mode == "mission":
            self._holding = asyncio.create_task(ctx.safe(backend.set_mode("hold", PHASE_S)))

    def _home_floor(self, here: np.ndarray) -> float:
        floor = home_floor_m(self.ctx.world.height_map, here[:2])
        if floor > 0.05:
            self.ctx.say(f"the vehicle stands on matter {floor:.1f} m high (a roof in the map): "
                         "its heights above home count from there")
        return floor

    def _start_point(self, here: np.ndarray) -> np.ndarray:
        """The path's first point, checked against where the vehicle is."""
        world, mission, goal = self.ctx.world, self.ctx.mission, self.ctx.goal
        if mission.start == "vehicle":
            xy = here[:2]
            floor = float(world.free.height_at(xy[None])[0])
            start = np.array([xy[0], xy[1], max(floor + 1.0, world.free.lo[2] + 1.0)])
            require_apart(world, start, goal)
            return require_free(world, "start (from the vehicle)", start)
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
        world = self.ctx.world
        for label, point in (("take-off climb at the start", start),
                             ("landing descent at the goal", self.ctx.goal)):
            if not column_clear(world, point):
                raise FlightError(
                    f"the {label} ({point[0]:g}, {point[1]:g}) passes within the "
                    f"{world.free.clearance_m:g} m clearance of nearby matter")

    def _publish_telemetry(self, state: VehicleState) -> None:
        from ..mqtt.protocol import telemetry_sample

        channel = self.ctx.channel
        assert channel is not None and state.position is not None
        lat, lon, alt = state.lat_lon_alt
        channel.publish_telemetry(telemetry_sample(
            position_m=state.position.tolist(), velocity_m_s=state.velocity,
            yaw_deg=math.degrees(state.yaw_rad), lat_deg=lat, lon_deg=lon, alt_m=alt,
            battery_remaining=state.battery_remaining,
            battery_voltage_v=state.battery_voltage_v, mode=state.mode,
            armed=bool(state.armed)))


async def fly(world: World, options: FlyOptions, say: Say, progress: Progress | None = None,
              channel: GroundChannel | None = None) -> FlightOutcome:
    """Plan and fly the world's mission. Status, plan and telemetry go to `channel`, or to the
    mission's MQTT broker when it has an mqtt section; commands come from there."""
    if world.place is not None and options.connect is None and world.mission.link.url is None:
        import tempfile

        from .vehicles import sitl_on_a_real_map

        with tempfile.TemporaryDirectory(prefix="gcs-planner-map-") as directory:
            options = sitl_on_a_real_map(world, options, Path(directory))
            return await _fly(world, options, say, progress, channel)
    return await _fly(world, options, say, progress, channel)


async def _fly(world: World, options: FlyOptions, say: Say, progress: Progress | None,
               channel: GroundChannel | None) -> FlightOutcome:
    mqtt_settings = world.mission.mqtt
    if channel is not None or mqtt_settings is None:
        return await FlightSequencer(world, options, say, channel, progress).run()
    from ..mqtt import MqttBridge

    async with MqttBridge(mqtt_settings) as mqtt:
        return await FlightSequencer(world, options, say, mqtt, progress).run()
