"""What every part of the autopilot shares: the clock, the true vehicle, arming and mode, home,
parameters, the links, and the STATUSTEXT log. The parts (navigation, modes, failsafes,
telemetry, handlers) read and write it; only the Autopilot advances the clock and the vehicle.

Times are simulated seconds since boot (`t`). Frames: the map's ENU (x east, y north, z up) is
the local frame, anchored at the map origin (`geo`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .flavors import FLAVORS
from .mission import Item
from .params import ParamStore
from .vehicle import VehicleParams, VehicleState, WindModel
from .world import DEFAULT_HOME, FLAT, GeoFrame, HeightGrid

Send = Callable[[Any, Any], None]
"""send(message, destination): destination None = every link, a link, or an origin (a peer)."""

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1


@dataclass(frozen=True)
class AutopilotSettings:
    """Everything the autopilot needs to boot."""

    flavor: str = "px4"
    system_id: int = 1
    origin: tuple[float, float, float] = DEFAULT_HOME
    """Map origin (lat_deg, lon_deg, alt_m AMSL): anchors local frame and geodesy."""
    grid: HeightGrid = FLAT
    spawn_enu: tuple[float, float, float | None] = (0.0, 0.0, None)
    """Where the vehicle boots (z None: on whatever is below)."""
    vehicle: VehicleParams = VehicleParams()
    physics_hz: float = 100.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """(speed m/s, from compass degrees, turbulence m/s), set as the flavor's simulator
    parameters at boot (explicit params win)."""
    gust_m_s: float = 0.0
    seed: int = 0
    estimator_delay_s: float | None = None
    """None: the flavor's (PX4 5 s, ArduPilot 10 s)."""
    params: dict[str, float] = field(default_factory=dict)
    """Parameter values at boot (names of the flavor)."""


@dataclass
class LinkState:
    """One link's telemetry schedule and when a ground station last spoke on it."""

    intervals: dict[int, float]
    due: dict[int, float]
    heartbeat_due: float = 0.0
    gcs_heartbeat_t: float | None = None
    """When a ground station last beat on this link, on the ground stations' clock (gcs_now)."""


@dataclass(frozen=True)
class StatusText:
    t: float
    severity: int
    text: str


class AutopilotCore:
    """The shared state of one vehicle and its autopilot."""

    def __init__(self, settings: AutopilotSettings, send: Send) -> None:
        self.flavor = FLAVORS[settings.flavor]
        self.sysid = settings.system_id
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=COMPONENT_ID)
        self.send = send
        self.geo = GeoFrame(*settings.origin)
        self.grid = settings.grid
        self.dt = 1.0 / settings.physics_hz
        self.t = 0.0
        self.base_vehicle = settings.vehicle
        speed, from_deg, turbulence = settings.wind
        wind = self.flavor.wind_params(speed, from_deg, turbulence) if speed or turbulence \
            else {}
        self.turbulence_m_s = turbulence  # the stub's own, where the flavor's has none
        self.params = ParamStore(self.flavor, {**self.flavor.params_from_vehicle(settings.vehicle),
                                               **wind, **settings.params})
        self.vparams = self.flavor.vehicle_limits(self.params, settings.vehicle)
        self.wind = WindModel(gust_m_s=settings.gust_m_s, seed=settings.seed)
        self.wind.set_field(self.flavor.wind(self.params, turbulence))
        x, y, z = settings.spawn_enu
        z = self.grid.height_at(x, y) if z is None else z
        self.vehicle = VehicleState(position_enu=np.array((x, y, z), dtype=float))
        self.vehicle.on_ground = z <= self.grid.height_at(x, y) + 1e-6
        self.wind_now = np.zeros(3)
        self.estimator_delay_s = (self.flavor.estimator_delay_s if settings.estimator_delay_s
                                  is None else settings.estimator_delay_s)
        self.estimator_ready = False
        self.armed = False
        self.mode = self.flavor.boot_mode
        self.failsafe: str | None = None
        self.fence_breached = False
        self.collisions = 0
        self.statustexts: list[StatusText] = []
        self.home_enu: tuple[float, float, float] | None = None
        # The flight since arming, for auto-disarm and the mission's end.
        self.flew_since_arm = False
        self.ground_since = 0.0
        self.landing_done = False
        self.links: dict[Any, LinkState] = {}
        self.gcs_clock: Callable[[], float] | None = None
        """The clock ground stations beat in (seconds); None: simulated time. A sped-up stub
        measures heartbeat gaps in wall time: a ground station beats in wall time (MAVSDK at
        1 Hz whatever the speedup), so in simulated time its gaps would grow with the speedup."""
        self._global_now: tuple[float, float, float] | None = None

    @property
    def behaviour(self) -> str:
        return self.flavor.behaviour(self.mode)

    def begin_step(self) -> None:
        """Forget what was computed for the previous physics step."""
        self._global_now = None

    def update_limits(self) -> None:
        """The vehicle's limits after a parameter change."""
        self.vparams = self.flavor.vehicle_limits(self.params, self.base_vehicle)
        self.wind.set_field(self.flavor.wind(self.params, self.turbulence_m_s))

    def gcs_now(self) -> float:
        """Now on the ground stations' clock (see gcs_clock)."""
        return self.t if self.gcs_clock is None else self.gcs_clock()

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (PX4: only to links with a recent GCS heartbeat) and keep it."""
        self.statustexts.append(StatusText(self.t, severity, text))
        del self.statustexts[:-100]
        msg = self.mav.statustext_encode(severity, text.encode()[:50])
        window = self.flavor.statustext_window_s
        now = self.gcs_now() if window is not None else 0.0
        for link, state in self.links.items():
            if window is None or (state.gcs_heartbeat_t is not None and
                                  now - state.gcs_heartbeat_t <= window):
                self.send(msg, link)

    # -- where things are -----------------------------------------------------------------
    def here(self) -> tuple[float, float, float]:
        x, y, z = (float(v) for v in self.vehicle.position_enu)
        return x, y, z

    def terrain(self) -> float:
        x, y, _ = self.vehicle.position_enu
        return self.grid.height_at(x, y)

    def home_z(self) -> float:
        if self.home_enu is not None:
            return self.home_enu[2]
        return float(self.vehicle.position_enu[2])

    def home_amsl(self) -> float:
        hx, hy, hz = self.home_enu if self.home_enu is not None else (0.0, 0.0, 0.0)
        return self.geo.to_global(hx, hy, hz)[2]

    def home_item(self) -> Item:
        """Home as a mission item (ArduPilot's seq 0: lat, lon and altitude 0 until home is
        set, as its SITL answers right after boot)."""
        lat = lon = alt = 0.0
        if self.home_enu is not None:
            lat, lon, alt = self.geo.to_global(*self.home_enu)
        return Item(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
                    0.0, 0.0, 0.0, 0.0, lat, lon, alt)

    def global_now(self) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) of the vehicle, once per physics step."""
        if self._global_now is None:
            x, y, z = self.vehicle.position_enu
            self._global_now = self.geo.to_global(float(x), float(y), float(z))
        return self._global_now

    def item_position(self, item: Item) -> tuple[float, float, float]:
        """ENU point of a mission item (or global setpoint); here where it gives none."""
        x, y, z = self.here()
        if not item.is_global:
            return x, y, z
        lat, lon = (item.x, item.y) if (item.x or item.y) else self.geo.to_global(x, y, z)[:2]
        frame = item.frame
        if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return self.geo.to_enu(lat, lon, item.z)
        if frame in (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                     mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            e, n, _ = self.geo.to_enu(lat, lon, self.geo.alt_m)
            return e, n, self.grid.height_at(e, n) + item.z
        return self.geo.to_enu(lat, lon, self.home_amsl() + item.z)
