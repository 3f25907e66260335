"""What the stub is told, as a typed value: `SitlSettings` holds the command line's options
(same names and defaults as `python -m sitl_stub`), checks them as the parser does and builds
the server's `SitlConfig` (`to_config`, the one builder the CLI and in-process stubs share).

    config = SitlSettings(flavor="ardupilot", mission=Path("missions/env2.yaml"),
                          wind=(8.0, 90.0, 2.0), link_outages=((40.0, 10.0, False),)).to_config()

`sitl_stub.cli` turns parsed arguments into settings and settings into a command line. Light:
the heavy modules are imported by `to_config` only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from .server import SitlConfig

Flavor = Literal["px4", "ardupilot"]
GcsLoss = Literal["rtl", "land", "hold", "none"]
OffboardLoss = Literal["hold", "rtl", "land", "disarm"]

MAX_WIND_M_S = 100.0
DEFAULT_URL = "udpin://127.0.0.1:14540"
FLAVORS: tuple[Flavor, ...] = ("px4", "ardupilot")
GCS_LOSS_ACTIONS: tuple[GcsLoss, ...] = ("rtl", "land", "hold", "none")
GCS_LOSS_PARAMS = {
    "px4": ("NAV_DLL_ACT", {"none": 0, "hold": 1, "rtl": 2, "land": 3}),
    "ardupilot": ("FS_GCS_ENABLE", {"none": 0, "rtl": 1, "land": 5}),
}
OFFBOARD_LOSS: dict[OffboardLoss, int] = {"hold": 5, "rtl": 3, "land": 4,
                                          "disarm": 7}  # PX4 COM_OBL_RC_ACT
MAX_SPEEDUP = 50.0
"""Fastest simulated time that stub and agent keep up with on 2 cores under load (measured:
docs/sitl-stub.md#speedup)."""
MAX_NUMBER = 1e12
"""Largest rate, latency, delay or capacity the command line takes."""


@dataclass(frozen=True)
class SitlSettings:
    """The stub's command-line options as values; each field's flag is in parentheses.

    Construction checks what the parser checks (SitlError, one line, exit 2); the rest (URLs,
    the mission file, the spawn inside the map, the signing key file) is checked by
    `to_config`."""

    urls: tuple[str, ...] = (DEFAULT_URL,)
    """(--mavlink, repeatable) udpin://, udpout:// or tcpin:// HOST:PORT; () for none (a stub
    in process with only an in-memory link)."""
    flavor: Flavor | None = None
    """(--flavor) None: the mission's link.flavor, else px4."""
    home: tuple[float, float, float] | None = None
    """(--home) map origin (lat_deg, lon_deg, alt_m AMSL); None: the mission's, else a default."""
    mission: Path | None = None
    """(--mission) mission YAML: its map (collisions), home, flavor, start, limits."""
    heights: Path | None = None
    """(--heights) a real map's grid (.npz: heights, resolution_m): replaces the mission's map."""
    spawn: tuple[float, float] | tuple[float, float, float] | None = None
    """(--spawn) boot position in map metres; None: on the ground under the mission's start."""
    speedup: float = 1.0
    """(--speedup) simulated time runs this many times faster than wall time (<= MAX_SPEEDUP)."""
    seed: int = 0
    """(--seed) seed of faults and gusts."""
    loss: float = 0.0
    """(--loss) packet loss probability, each way."""
    duplicate: float = 0.0
    """(--duplicate) packet duplication probability, each way."""
    reorder: float = 0.0
    """(--reorder) probability that a packet is swapped with the next, each way."""
    latency_ms: float = 0.0
    """(--latency-ms) one-way latency in simulated milliseconds."""
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """(--wind SPEED,FROM_DEG[,TURB]) mean wind in m/s from a compass bearing (where it comes
    from) and its turbulence in m/s, set as the flavor's simulator parameters (ArduPilot
    SIM_WIND_SPD / _DIR / _TURB, PX4 SIH_WIND_N / _E)."""
    gust_m_s: float = 0.0
    """(--gust STD) slow gusts' standard deviation in m/s (3 s correlation)."""
    log: Path | None = None
    """(--log) write the true state as CSV there."""
    log_hz: float = 20.0
    """(--log-hz) CSV rows per simulated second."""
    physics_hz: float = 100.0
    """(--physics-hz) physics rate in simulated Hz (>= 100, checked by the server)."""
    system_id: int = 1
    """(--sysid) MAVLink system id, 1..255."""
    estimator_delay_s: float | None = None
    """(--estimator-delay) seconds until the position estimate is ready (None: px4 5,
    ardupilot 10)."""
    gcs_loss: GcsLoss | None = None
    """(--gcs-loss) action when GCS heartbeats stop; sets NAV_DLL_ACT or FS_GCS_ENABLE."""
    offboard_loss: OffboardLoss | None = None
    """(--offboard-loss) px4 only: action when offboard setpoints stop (COM_OBL_RC_ACT)."""
    params: Mapping[str, float] = field(default_factory=dict)
    """(--param NAME=VALUE, repeatable) parameters set at boot."""
    signing_key_file: Path | None = None
    """(--signing-key-file) MAVLink 2 signing key file (64 hex digits or 32 raw bytes)."""
    battery_wh: float | None = None
    """(--battery-wh) battery capacity in Wh (None: the vehicle's, 75 Wh)."""
    link_outages: tuple[tuple[float, float, bool], ...] = ()
    """(--link-outage START:SECONDS[:down], repeatable) (start, duration, downlink only) in
    simulated seconds: every link drops everything both ways then (or only what the vehicle
    sends)."""

    def __post_init__(self) -> None:
        problem = self._problem()
        if problem is not None:
            from .world import SitlError

            raise SitlError(problem)

    def _problem(self) -> str | None:
        """The first option the parser would refuse (in its order), as `--flag VALUE: expected
        ...`."""
        if isinstance(self.urls, str) or not all(isinstance(u, str) for u in self.urls):
            return f"--mavlink {self.urls!r}: expected a tuple of URLs"
        if self.flavor is not None and self.flavor not in FLAVORS:
            return f"--flavor {self.flavor}: expected px4 or ardupilot"
        if self.home is not None:
            if len(self.home) != 3 or not _finite(self.home):
                return f"--home {_text(self.home)}: expected LAT,LON,ALT"
            if not (-90.0 <= self.home[0] <= 90.0 and -180.0 <= self.home[1] <= 180.0):
                return (f"--home {_text(self.home)}: latitude must be within -90..90 and "
                        "longitude within -180..180 degrees")
        if self.spawn is not None and (len(self.spawn) not in (2, 3) or not _finite(self.spawn)):
            return f"--spawn {_text(self.spawn)}: expected X,Y[,Z]"
        if not 0.0 < self.speedup <= MAX_SPEEDUP:
            return (f"--speedup {self.speedup:g}: expected a positive number up to "
                    f"{MAX_SPEEDUP:g} (the fastest the stub keeps up with)")
        for name, value in (("loss", self.loss), ("duplicate", self.duplicate),
                            ("reorder", self.reorder)):
            if not 0.0 <= value <= 1.0:
                return f"--{name} {value:g}: expected a probability 0..1"
        if not 0.0 <= self.latency_ms <= MAX_NUMBER:
            return f"--latency-ms {self.latency_ms:g}: expected a number >= 0"
        if len(self.wind) != 3 or not _finite(self.wind) or self.wind[0] < 0 or \
                self.wind[2] < 0 or self.wind[0] > MAX_WIND_M_S:
            return (f"--wind {_text(self.wind)}: expected SPEED,FROM_DEG[,TURB] (speed "
                    f"0..{MAX_WIND_M_S:g} m/s, turbulence >= 0)")
        if not (math.isfinite(self.gust_m_s) and self.gust_m_s >= 0):
            return f"--gust {self.gust_m_s:g}: expected a number >= 0"
        for name, value in (("log-hz", self.log_hz), ("physics-hz", self.physics_hz)):
            if not 0.0 < value <= MAX_NUMBER:
                return f"--{name} {value:g}: expected a positive number"
        if not 1 <= self.system_id <= 255:
            return f"--sysid {self.system_id}: expected 1..255"
        if self.estimator_delay_s is not None and not 0.0 <= self.estimator_delay_s <= MAX_NUMBER:
            return f"--estimator-delay {self.estimator_delay_s:g}: expected a number >= 0"
        if self.gcs_loss is not None and self.gcs_loss not in GCS_LOSS_ACTIONS:
            return f"--gcs-loss {self.gcs_loss}: expected one of {', '.join(GCS_LOSS_ACTIONS)}"
        if self.offboard_loss is not None and self.offboard_loss not in OFFBOARD_LOSS:
            return (f"--offboard-loss {self.offboard_loss}: expected one of "
                    f"{', '.join(OFFBOARD_LOSS)}")
        for name in self.params:
            if not name or "=" in name:
                return f"--param {name!r}: expected NAME=VALUE"
        if self.battery_wh is not None and not 0.0 < self.battery_wh <= MAX_NUMBER:
            return f"--battery-wh {self.battery_wh:g}: expected a positive number"
        for start, length, _down in self.link_outages:
            if not (math.isfinite(start + length) and start >= 0 and length > 0):
                return (f"--link-outage {start:g}:{length:g}: expected START:SECONDS[:down] "
                        "(simulated seconds)")
        return None

    def to_config(self) -> SitlConfig:
        """The server's config: the mission file read (flavor, map), the spawn checked against
        its map, --gcs-loss / --offboard-loss turned into parameters, the key file read.
        SitlError (one line) on bad input."""
        from .server import SitlConfig
        from .transport import FaultSettings, read_key_file
        from .world import SitlError, load_mission_world

        flavor: str | None = self.flavor
        world = load_mission_world(self.mission, self.heights) \
            if self.mission is not None else None
        if flavor is None and world is not None:
            flavor = world.flavor
        if self.spawn is not None and world is not None:
            rows, cols = world.grid.heights.shape
            x_max = (cols - 1) * world.grid.resolution_m
            y_max = (rows - 1) * world.grid.resolution_m
            x, y = self.spawn[:2]
            if not (0.0 <= x <= x_max and 0.0 <= y <= y_max):
                raise SitlError(f"--spawn {x:g},{y:g}: outside the map (x 0..{x_max:g} m, "
                                f"y 0..{y_max:g} m)")
        flavor = flavor or "px4"
        params = dict(self.params)
        if self.gcs_loss is not None:
            name, values = GCS_LOSS_PARAMS[flavor]
            if self.gcs_loss not in values:
                raise SitlError(f"--gcs-loss {self.gcs_loss}: not available on {flavor}")
            params[name] = values[self.gcs_loss]
        if self.offboard_loss is not None:
            if flavor != "px4":
                raise SitlError("--offboard-loss applies to the px4 flavor only")
            params["COM_OBL_RC_ACT"] = OFFBOARD_LOSS[self.offboard_loss]
        signing_key = None if self.signing_key_file is None \
            else read_key_file(self.signing_key_file)
        return SitlConfig(
            urls=self.urls, flavor=flavor, home=self.home, mission=self.mission,
            heights=self.heights,
            spawn=self.spawn, speedup=self.speedup, seed=self.seed,
            faults=FaultSettings(self.loss, self.duplicate, self.reorder, self.latency_ms),
            wind=self.wind, gust_m_s=self.gust_m_s, log=self.log, log_hz=self.log_hz,
            physics_hz=self.physics_hz, system_id=self.system_id,
            estimator_delay_s=self.estimator_delay_s, params=params, signing_key=signing_key,
            battery_wh=self.battery_wh, link_outages=self.link_outages)


def _finite(values: tuple[float, ...]) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _text(values: tuple[object, ...]) -> str:
    return ",".join(f"{v:g}" if isinstance(v, (int, float)) else repr(v) for v in values)
