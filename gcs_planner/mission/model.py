"""Mission file model (pydantic v2). Units are in field names; degrees only where MAVLink uses them.

Every validation error becomes one line: `FILE: section.field: what is wrong`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..errors import MissionError

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Fraction = Annotated[float, Field(ge=0, le=1)]
Point3 = tuple[float, float, float]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MapSettings(Section):
    image: Path
    """Top-view image, relative to the mission file."""
    resolution_m: Positive = 1.0
    """Metres per pixel."""
    max_height_m: Positive = 60.0
    """Height of the darkest (invert: true) or brightest (invert: false) pixel."""
    ceiling_m: Positive = 120.0
    """Highest altitude above ground the vehicle may fly (before clearance)."""
    invert: bool = True
    """True: the thesis's convention, white is ground and black the tallest matter."""


class VehicleSettings(Section):
    clearance_m: Positive = 2.0
    max_speed_m_s: Positive = 8.0
    max_climb_m_s: Positive = 3.0
    max_descent_m_s: Positive = 2.0
    max_accel_m_s2: Positive = 3.0
    max_yaw_rate_deg_s: Positive = 90.0


class HomeSettings(Section):
    lat_deg: Annotated[float, Field(ge=-90, le=90)] = -0.3142
    lon_deg: Annotated[float, Field(ge=-180, le=180)] = -78.4437
    alt_m: float = 2500.0
    """Altitude of the map origin's ground above mean sea level."""


class PlannerSettings(Section):
    max_iterations: Annotated[int, Field(gt=0)] = 4500
    time_budget_s: Positive = 1.0
    step_m: Positive = 25.0
    """Steering distance: the longest edge RRT* adds in one iteration."""
    goal_bias: Fraction = 0.05
    radius_m: Positive | None = None
    """Choose-parent / rewire radius (the thesis's cost value); None follows RRT* theory."""
    informed: bool = True
    seed: int = 0


class GaSettings(Section):
    population: Annotated[int, Field(ge=4)] = 40
    generations: Annotated[int, Field(ge=1)] = 60
    crossover_rate: Fraction = 0.8
    mutation_rate: Fraction = 0.3
    mutation_sigma_m: Positive = 4.0
    selection: Literal["roulette", "tournament"] = "roulette"
    tournament_size: Annotated[int, Field(ge=2)] = 3
    elite: Annotated[int, Field(ge=0)] = 2
    weight_length: NonNegative = 1.0
    weight_climb: NonNegative = 0.0
    """Extra cost per metre climbed (energy)."""
    weight_time: NonNegative = 0.0
    """Extra cost per second of flight at the vehicle's speed limits."""
    collision_penalty: Positive = 1000.0
    local_search_iterations: Annotated[int, Field(ge=0)] = 100


class SmoothingSettings(Section):
    resample_step_m: Positive = 1.0
    window_m: Positive = 15.0
    polyorder: Annotated[int, Field(ge=1, le=5)] = 3


class ControllerSettings(Section):
    rate_hz: Positive = 50.0
    k_rho: NonNegative = 0.5
    """Reference speed v_d = v_profile / (1 + k_rho * rho), rho = distance to the path (1/m)."""
    gains: tuple[Positive, Positive, Positive, Positive] = (2.0, 2.0, 2.0, 1.5)
    """Diagonal of K_max for x, y, z, yaw."""
    goal_tolerance_m: Positive = 1.0
    frame: Literal["body", "local"] = "body"
    lead_s: NonNegative = 0.3
    """Feed-forward look-ahead on the path time law: cancels an autopilot velocity lag this long."""
    yaw_mode: Literal["path", "fixed"] = "path"
    """path: face along the path tangent; fixed: hold the yaw the vehicle had at the start."""
    search_window_m: Positive = 20.0
    """Closest path point is searched this far behind and ahead of the vehicle and reference."""
    max_reference_lead_m: Positive = 5.0
    """Farthest the reference may run ahead of the vehicle's closest path point."""


class LinkSettings(Section):
    url: str | None = None
    """MAVSDK-style URL (udpin://, udpout://, tcpin://, tcpout://, serial://); None: built-in SITL."""
    mode: Literal["offboard", "mission"] = "offboard"
    backend: Literal["pymavlink", "mavsdk"] = "pymavlink"
    flavor: Literal["px4", "ardupilot"] = "px4"
    """Flavor of the built-in SITL (a real autopilot is detected from its HEARTBEAT)."""
    heartbeat_timeout_s: Positive = 3.0
    connect_timeout_s: Positive = 20.0
    start_tolerance_m: Positive = 5.0
    system_id: Annotated[int, Field(ge=1, le=255)] = 255
    component_id: Annotated[int, Field(ge=0, le=255)] = 190


class MqttSettings(Section):
    url: str = "mqtt://127.0.0.1:1883"
    prefix: str = "gcs"
    vehicle: str = "uav1"
    telemetry_hz: Positive = 5.0


class Mission(Section):
    name: str = ""
    map: MapSettings
    vehicle: VehicleSettings = VehicleSettings()
    start: Point3 | Literal["vehicle"]
    """Map-frame metres, or `vehicle`: plan from where the vehicle is at connect time."""
    goal: Point3
    home: HomeSettings = HomeSettings()
    planner: PlannerSettings = PlannerSettings()
    ga: GaSettings = GaSettings()
    smoothing: SmoothingSettings = SmoothingSettings()
    controller: ControllerSettings = ControllerSettings()
    link: LinkSettings = LinkSettings()
    mqtt: MqttSettings | None = None

    @field_validator("start", mode="before")
    @classmethod
    def _start_form(cls, value: object) -> object:
        if isinstance(value, str) and value != "vehicle":
            raise ValueError("must be [x, y, z] in metres or 'vehicle'")
    """Broker: mqtt://[user[:password]@]host[:port] (port 1883), or mqtts:// for TLS (8883)."""
        return value
    """Leading topic levels (may contain '/'): topics are PREFIX/VEHICLE/{telemetry,status,...}."""

    """This vehicle's topic level (one level, no '/')."""
    @model_validator(mode="after")
    """Telemetry publishing rate; only the latest sample is sent, never a backlog."""
    keepalive_s: Annotated[int, Field(ge=1, le=65535)] = 10
    """MQTT keepalive and acknowledgement timeout; a silent broker is dropped after about 2x it."""
    reconnect_min_s: Positive = 0.5
    """First reconnection delay; it doubles after each failed attempt."""
    reconnect_max_s: Positive = 10.0
    """Longest reconnection delay."""

    @field_validator("url")
    @classmethod
    def _broker_url(cls, value: str) -> str:
        from ..mqtt.address import parse_broker_url

        parse_broker_url(value)
        return value

    @field_validator("prefix")
    @classmethod
    def _topic_prefix(cls, value: str) -> str:
        from ..mqtt.address import check_topic_levels

        return check_topic_levels(value, several=True)

    @field_validator("vehicle")
    @classmethod
    def _topic_vehicle(cls, value: str) -> str:
        from ..mqtt.address import check_topic_levels

        if not value:
            raise ValueError("must not be empty")
        return check_topic_levels(value, several=False)

    @model_validator(mode="after")
    def _backoff_order(self) -> "MqttSettings":
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be at least reconnect_min_s")
        return self
    def _ceiling_above_clearance(self) -> "Mission":
        if self.map.ceiling_m <= 2 * self.vehicle.clearance_m:
            raise ValueError("map.ceiling_m must exceed twice vehicle.clearance_m")
        return self

    def with_overrides(self, **sections: dict) -> "Mission":
        """A copy with some fields of some sections replaced, validated again."""
        data = self.model_dump()
        for section, fields in sections.items():
            if isinstance(data.get(section), dict):
                data[section].update(fields)
            else:
                data[section] = fields
        return Mission.model_validate(data)


def _describe(error: dict) -> str:
    # Union branches add their type names ("tuple[float, ...]") to loc: keep field names only.
    loc = ".".join(str(p) for p in error["loc"] if isinstance(p, int) or str(p).isidentifier())
    msg = error["msg"].removeprefix("Value error, ")
    if error["type"] == "extra_forbidden":
        msg = "unknown key"
    elif error["type"] == "missing":
        msg = "required field missing"
    return f"{loc}: {msg}" if loc else msg


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; image path resolved against the file's folder."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise MissionError(f"{path}: cannot read mission file ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise MissionError(f"{path}: not valid YAML{where}") from None
    if not isinstance(data, dict):
        raise MissionError(f"{path}: expected a mapping of sections at the top level")
    if isinstance(data.get("map"), dict) and "image" in data["map"]:
        image = Path(str(data["map"]["image"]))
        data["map"]["image"] = image if image.is_absolute() else (path.parent / image)
    data.setdefault("name", path.stem)
    try:
        return Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionError(f"{path}: {_describe(exc.errors()[0])}") from None
