"""Offboard (PX4) / GUIDED (ArduPilot) setpoints: SET_POSITION_TARGET_LOCAL_NED and a streamer.

Conventions are MAVLink's: NED, body frame forward-right-down, yaw clockwise from north, yaw rate
positive turning right (clockwise seen from above). Local positions are relative to the vehicle's
own local origin (LOCAL_POSITION_NED), not to the mission's map origin.
PX4 leaves OFFBOARD when setpoints fall under 2 Hz and ArduPilot stops 3 s after the last one,
so `OffboardStreamer` re-sends the latest setpoint at `rate_hz` (>= 10 Hz of vehicle time:
`conn.clock` turns the period into loop seconds) and sends each update at once.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .clock import PERIOD_FLOOR_S, LoopSeconds, VehicleSeconds
from .connection import MavlinkConnection, Message, cancel_tasks

IGNORE_POSITION = 0b000000000111
IGNORE_VELOCITY = 0b000000111000
IGNORE_ACCELERATION = 0b000111000000
IGNORE_YAW = 0b010000000000
IGNORE_YAW_RATE = 0b100000000000
TYPE_MASK_VELOCITY_YAW_RATE = IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW  # 1479
TYPE_MASK_VELOCITY = (
    TYPE_MASK_VELOCITY_YAW_RATE | IGNORE_YAW_RATE
)  # 3527, ArduPilot's "velocity only"
TYPE_MASK_POSITION_YAW = IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW_RATE  # 2552
TYPE_MASK_POSITION = TYPE_MASK_POSITION_YAW | IGNORE_YAW  # 3576


@dataclass(frozen=True)
class VelocityNed:
    """Velocity in MAV_FRAME_LOCAL_NED; yaw_rate_rad_s None leaves the yaw to the autopilot."""

    north_m_s: float
    east_m_s: float
    down_m_s: float
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class VelocityBody:
    """Velocity in MAV_FRAME_BODY_NED (forward, right, down of the vehicle's heading)."""

    forward_m_s: float
    right_m_s: float
    down_m_s: float
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class PositionNed:
    """Position hold target in MAV_FRAME_LOCAL_NED; yaw_rad None keeps the autopilot's choice."""

    north_m: float
    east_m: float
    down_m: float
    yaw_rad: float | None = None


Setpoint = VelocityNed | VelocityBody | PositionNed


def setpoint_message(
    setpoint: Setpoint, target_system: int, target_component: int, time_boot_ms: int
) -> Message:
    """The SET_POSITION_TARGET_LOCAL_NED message for a setpoint."""
    position = velocity = (0.0, 0.0, 0.0)
    yaw = yaw_rate = 0.0
    if isinstance(setpoint, PositionNed):
        frame = mavlink.MAV_FRAME_LOCAL_NED
        position = (setpoint.north_m, setpoint.east_m, setpoint.down_m)
        mask = TYPE_MASK_POSITION if setpoint.yaw_rad is None else TYPE_MASK_POSITION_YAW
        yaw = setpoint.yaw_rad or 0.0
    else:
        if isinstance(setpoint, VelocityBody):
            frame = mavlink.MAV_FRAME_BODY_NED
            velocity = (setpoint.forward_m_s, setpoint.right_m_s, setpoint.down_m_s)
        else:
            frame = mavlink.MAV_FRAME_LOCAL_NED
            velocity = (setpoint.north_m_s, setpoint.east_m_s, setpoint.down_m_s)
        rate = setpoint.yaw_rate_rad_s
        mask = TYPE_MASK_VELOCITY if rate is None else TYPE_MASK_VELOCITY_YAW_RATE
        yaw_rate = 0.0 if rate is None else rate
    if not all(math.isfinite(v) for v in (*position, *velocity, yaw, yaw_rate)):
        raise ValueError(f"setpoint must be finite: {setpoint}")
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms,
        target_system,
        target_component,
        frame,
        mask,
        *position,
        *velocity,
        0.0,
        0.0,
        0.0,
        yaw,
        yaw_rate,
    )


class OffboardStreamer:
    """Keeps the latest setpoint flowing: `update` sends at once, a task re-sends every 1/rate_hz.

    `async with OffboardStreamer(conn, rate_hz=20, initial=VelocityNed(0, 0, 0, 0)) as stream:`
    """

    def __init__(
        self, conn: MavlinkConnection, rate_hz: float = 20.0, initial: Setpoint | None = None
    ) -> None:
        if rate_hz < 10:
            raise ValueError("stream setpoints at 10 Hz or more")
        self.conn = conn
        self.rate_hz = rate_hz
        self.latest: Setpoint | None = initial
        self.sent = 0
        self._last_sent = LoopSeconds(-math.inf)
        self._task: asyncio.Task[None] | None = None

    def update(self, setpoint: Setpoint) -> None:
        """Make `setpoint` the one streamed, and send it now."""
        self.latest = setpoint
        self._send()

    def _send(self) -> None:
        if self.latest is None:
            return
        system, component = self.conn.require_target()
        self.conn.send(setpoint_message(self.latest, system, component, self.conn.time_boot_ms()))
        self.sent += 1
        self._last_sent = self.conn.clock.now()

    async def _run(self) -> None:
        clock = self.conn.clock
        period = clock.loop_s(VehicleSeconds(1.0 / self.rate_hz), PERIOD_FLOOR_S)
        while True:
            wait = clock.left(LoopSeconds(self._last_sent + period))
            if wait <= 0:
                self._send()
                wait = period
            await asyncio.sleep(wait)  # until the next re-send is due

    async def start(self) -> OffboardStreamer:
        if self._task is None:
            self._send()
            self._task = asyncio.create_task(self._run(), name="offboard-streamer")
        return self

    async def stop(self) -> None:
        await cancel_tasks(self._task)
        self._task = None

    async def __aenter__(self) -> OffboardStreamer:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()
