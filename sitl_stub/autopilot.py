"""The autopilot: one simulated vehicle and the parts that fly it, per flavor. No sockets and
no asyncio: it is driven by `handle(message, origin)` and `advance(until_s)` and emits
messages through `send`.

Times are simulated seconds since boot (`t`). Physics runs at a fixed step; telemetry,
timeouts and failsafes are all scheduled on the same clock, so `--speedup` scales everything.

The parts share one `AutopilotCore` (core.py): `Guidance` and `MissionExecutor`
(navigation.py) decide where to fly, `Modes` (modes.py) arm and switch modes, `Failsafes`
(failsafes.py) react to losses, `Telemetry` (telemetry.py) reports, `Handlers` (handlers.py)
take the ground stations' messages; the flavor (flavors.py) carries what differs between
PX4 and ArduPilot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .core import AutopilotCore, AutopilotSettings, Send, StatusText
from .failsafes import Failsafes
from .flavors import LAND, MISSION, OFFBOARD, RTL, TAKEOFF
from .handlers import Handlers
from .mission import MissionServer
from .modes import Modes
from .navigation import Guidance, MissionExecutor
from .params import ParamStore
from .telemetry import Telemetry
from .vehicle import (
    MOTORS_OFF,
    Command,
    GaussMarkov,
    VehicleParams,
    VehicleState,
    step,
)


class Autopilot:
    """One simulated vehicle and its autopilot; see the module docstring."""

    def __init__(self, settings: AutopilotSettings, send: Send) -> None:
        self.core = core = AutopilotCore(settings, send)
        error = core.flavor.velocity_estimate_error
        self.velocity_error = None if error is None else GaussMarkov(
            error[0], error[1], seed=settings.seed + 1, high_pass_s=error[2])
        self.steps = 0
        self.guidance = Guidance(core)
        self.missions = MissionServer(core.flavor, core.mav, send, core.home_item,
                                      self._mission_changed)
        self.mission = MissionExecutor(core, self.guidance, self.missions)
        self.telemetry = Telemetry(core, self.guidance, self.mission)
        self.modes = Modes(core, self.guidance, self.mission, self.telemetry)
        self.failsafes = Failsafes(core, self.guidance, self.modes)
        self.handlers = Handlers(core, self.guidance, self.mission, self.missions,
                                 self.telemetry, self.modes, self.failsafes)
        self.step_listeners: list[Callable[[Autopilot], None]] = []

    # -- what the server, the CSV log and the tests read --------------------------------
    @property
    def t(self) -> float:
        return self.core.t

    @property
    def state(self) -> VehicleState:
        """The true state of the vehicle."""
        return self.core.vehicle

    @property
    def mode(self) -> str:
        return self.core.mode

    @property
    def armed(self) -> bool:
        return self.core.armed

    @property
    def collisions(self) -> int:
        return self.core.collisions

    @property
    def mission_seq(self) -> int:
        return self.mission.seq

    @property
    def vparams(self) -> VehicleParams:
        return self.core.vparams

    @property
    def params(self) -> ParamStore:
        return self.core.params

    @property
    def statustexts(self) -> list[StatusText]:
        return self.core.statustexts

    @property
    def last_gcs_heartbeat_s(self) -> float | None:
        """Simulated time of the last ground-station HEARTBEAT (None: never had one)."""
        return self.failsafes.gcs_heartbeat_t

    # -- driving it ---------------------------------------------------------------------
    def statustext(self, severity: int, text: str) -> None:
        self.core.statustext(severity, text)

    def add_link(self, link: Any) -> None:
        self.telemetry.add_link(link)

    def remove_link(self, link: Any) -> None:
        self.core.links.pop(link, None)

    def handle(self, msg: Any, origin: Any) -> None:
        """Process one message from a ground station (origin: the peer it came from)."""
        self.handlers.handle(msg, origin)

    def advance(self, until_s: float) -> None:
        """Run physics steps (and everything scheduled) up to simulated time `until_s`."""
        core = self.core
        while core.t + core.dt <= until_s + 1e-9:
            self._step()

    def next_event_s(self) -> float:
        return self.core.t + self.core.dt

    # -- one physics step ---------------------------------------------------------------
    def _step(self) -> None:
        core = self.core
        self.steps += 1
        core.begin_step()
        self.telemetry.begin_step()
        prev = core.vehicle
        px, py, pz = prev.position_enu
        core.wind_now = core.wind.sample(core.dt, pz - core.home_z())
        ground = core.grid.height_at(px, py)
        command = self._command()
        error = None
        if self.velocity_error is not None:
            error = self.velocity_error.sample(core.dt)
        new = step(prev, command, core.dt, core.vparams, core.wind_now, ground, error)
        core.t = self.steps * core.dt
        nx, ny, nz = new.position_enu
        if nz < core.grid.height_at(nx, ny) - 1e-6:
            # Stopped at the wall; counted (and the flight ended) only while flying.
            core.vehicle = replace(prev, velocity_enu=np.zeros(3), yaw_rate_rad_s=0.0)
            if core.armed:
                self._collision(nx, ny, nz)
        else:
            core.vehicle = new
        self._logic(prev)
        for listener in self.step_listeners:
            listener(self)
        self.telemetry.send_due()
        self.missions.update(core.t)

    def _command(self) -> Command:
        """What the vehicle is told to do this step."""
        if not self.core.armed:
            return MOTORS_OFF
        behaviour, g = self.core.behaviour, self.guidance
        if self.core.mode in self.core.flavor.sticks_low_modes:
            return Command(velocity_enu=(0.0, 0.0, -self.core.flavor.sticks_low_descent_m_s))
        if behaviour == MISSION:
            return self.mission.command()
        if behaviour == OFFBOARD:
            return g.offboard_command()
        if behaviour == TAKEOFF:
            return g.takeoff_command()
        if behaviour == RTL:
            return g.rtl_command(g.rtl_leg())
        if behaviour == LAND:
            return g.land_command(g.land_leg())
        return g.hold_command()

    def _collision(self, x: float, y: float, z: float) -> None:
        core = self.core
        core.collisions += 1
        core.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                        f"Collision at x={x:.1f} y={y:.1f} z={z:.1f} m (#{core.collisions})")
        self.modes.disarm("collision")

    def _logic(self, prev: VehicleState) -> None:
        """Readiness, the flight's phases, failsafes and auto-disarm after a step."""
        core = self.core
        if not core.estimator_ready and core.t >= core.estimator_delay_s:
            core.estimator_ready = True
            if core.home_enu is None:
                self.telemetry.set_home(core.here())
            if core.flavor.estimator_ready_text is not None:
                core.statustext(mavlink.MAV_SEVERITY_INFO, core.flavor.estimator_ready_text)
        self.mission.repeat_reached()
        if not core.armed:
            return
        st = core.vehicle
        if not st.on_ground and st.position_enu[2] > core.terrain() + 0.3:
            core.flew_since_arm = True
            core.landing_done = False
        if st.on_ground and not prev.on_ground:
            core.ground_since = core.t
            if core.behaviour in (LAND, RTL) or self.guidance.land is not None:
                self.mission.touchdown()
        self.guidance.finish_takeoff()
        self.failsafes.update()
        if core.armed and st.on_ground:
            self.modes.auto_disarm()

    def _mission_changed(self, mission_type: int) -> None:
        if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            self.failsafes.fence_changed(self.missions.items(mission_type))
        self.modes.mission_changed(mission_type)
