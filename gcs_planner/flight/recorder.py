"""The flight recorder: one row per position update of the path-following phase."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..core.geometry import closest_point_on_polyline
from ..report.metrics import FlightSamples
from ..report.wind import WindObservations
from .backend import VehicleState

_NO_COMMAND = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class FlightRecord:
    """What was flown: the samples (map frame, vehicle time, cross-track to the plan), the
    collisions the vehicle reported, the energy it used (J), the autopilot flavor and what
    it said of the wind (its estimates: vehicle time, east, north)."""

    samples: FlightSamples
    collisions: int
    energy_j: float
    flavor: str
    wind: WindObservations | None = None


@dataclass
class Recorder:
    """Listens to a VehicleState; records from the first position where `start_when` holds
    (set by `start_when`), until `stop()`."""

    recording: bool = False
    t_s: list[float] = field(default_factory=list)
    position: list[np.ndarray] = field(default_factory=list)
    velocity: list[tuple[float, float, float]] = field(default_factory=list)
    yaw_rad: list[float] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    command: list[tuple[float, float, float]] = field(default_factory=list)
    """The velocity setpoint sent from each position (NaN: none was)."""
    loop_s: list[float] = field(default_factory=list)
    """The event loop's time at each position (made Unix time by `samples`)."""
    _start: Callable[[VehicleState], bool] | None = None

    def start_when(self, condition: Callable[[VehicleState], bool]) -> None:
        """Start at the first position that meets condition (a mode change may be
        acknowledged late, or the acknowledgement lost, while the vehicle already flies)."""
        self._start = condition

    def stop(self) -> None:
        self.recording, self._start = False, None

    def __call__(self, state: VehicleState) -> None:
        if self._start is not None and self._start(state):
            self.recording, self._start = True, None
        if self.recording and state.position is not None:
            self.t_s.append(state.time_s)
            self.position.append(state.position)
            self.velocity.append(state.velocity)
            self.yaw_rad.append(state.yaw_rad)
            self.mode.append(state.mode)
            self.command.append(_NO_COMMAND)
            self.loop_s.append(asyncio.get_running_loop().time())

    def note_command(self, east_m_s: float, north_m_s: float, up_m_s: float) -> None:
        """The setpoint just sent was computed from the last recorded position."""
        if self.recording and self.command:
            self.command[-1] = (east_m_s, north_m_s, up_m_s)

    def samples(self, planned: np.ndarray) -> FlightSamples:
        """The samples against `planned`; called on the loop that recorded them."""
        t = np.asarray(self.t_s, dtype=np.float64)
        unix_now = time.time() - asyncio.get_running_loop().time()
        p = np.asarray(self.position, dtype=np.float64).reshape(-1, 3)
        cross = closest_point_on_polyline(planned, p).distance_m if len(p) else np.zeros(0)
        return FlightSamples(t, p, np.asarray(self.velocity, dtype=np.float64).reshape(-1, 3),
                             np.asarray(self.yaw_rad, dtype=np.float64), list(self.mode), cross,
                             np.asarray(self.command, dtype=np.float64).reshape(-1, 3),
                             unix_now + np.asarray(self.loop_s, dtype=np.float64))
