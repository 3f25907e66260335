"""Mission file model (pydantic v2). Units are in field names; degrees only where MAVLink uses them.

Every validation error becomes one line: `FILE: section.field: what is wrong`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, TypedDict
from urllib.parse import unquote, urlsplit

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from ..errors import MissionError
from .zones import ZoneSettings

if TYPE_CHECKING:
    from pydantic_core import ErrorDetails

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Fraction = Annotated[float, Field(ge=0, le=1)]
Point3 = tuple[float, float, float]

# Upper limits of the counts whose memory or time grows with them alone (the map-dependent
# sizes are estimated in gcs_planner.plan.world.check_resources). Each is ~1000 x its default.
MAX_RRT_ITERATIONS = 5_000_000
"""RRT* tree: about 100 bytes a node, so at most ~0.5 GB."""
MAX_GUIDANCE_EXPANSIONS = 2_000_000_000
MAX_POPULATION = 100_000
"""GA individuals: a path each, two generations alive (a few KB each: ~0.5 GB at most)."""
MAX_GENERATIONS = 100_000
MAX_LOCAL_SEARCH_ITERATIONS = 100_000
MAX_SEED_ROUTES = 1_000
MISSION_FILE_MAX_BYTES = 1 << 20
"""A mission file is a few hundred bytes; anything over 1 MiB is not one."""


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


DEFAULT_BUILDING_HEIGHT_M = 25.0
"""OSM buildings with neither height nor levels: 25 m, above the 90th percentile of the 170
level counts tagged in central Helsinki's extract (8 levels x 3 m; median 5); a guess too low
flies into a building, one too high only climbs."""


class BoundsSettings(Section):
    """A crop of a large source: WGS84 degrees, or x/y in the source's own CRS."""

    lat_min_deg: Annotated[float, Field(ge=-90, le=90)] | None = None
    lon_min_deg: Annotated[float, Field(ge=-180, le=180)] | None = None
    lat_max_deg: Annotated[float, Field(ge=-90, le=90)] | None = None
    lon_max_deg: Annotated[float, Field(ge=-180, le=180)] | None = None
    x_min: float | None = None
    y_min: float | None = None
    x_max: float | None = None
    y_max: float | None = None

    @model_validator(mode="after")
    def _one_complete_box(self) -> BoundsSettings:
        degrees = (self.lon_min_deg, self.lat_min_deg, self.lon_max_deg, self.lat_max_deg)
        metres = (self.x_min, self.y_min, self.x_max, self.y_max)
        given = [box for box in (degrees, metres) if any(v is not None for v in box)]
        if len(given) != 1 or any(v is None for v in given[0]):
            raise ValueError("give all four of lat_min_deg, lon_min_deg, lat_max_deg, "
                             "lon_max_deg, or all four of x_min, y_min, x_max, y_max")
        x0, y0, x1, y1 = given[0]
        if not (x0 < x1 and y0 < y1):  # type: ignore[operator]
            raise ValueError("each minimum must be below its maximum")
        return self

    @property
    def box(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max); for degrees x is the longitude."""
        if self.lat_min_deg is not None:
            return (self.lon_min_deg, self.lat_min_deg,  # type: ignore[return-value]
                    self.lon_max_deg, self.lat_max_deg)
        return (self.x_min, self.y_min, self.x_max, self.y_max)  # type: ignore[return-value]

    @property
    def in_degrees(self) -> bool:
        return self.lat_min_deg is not None


_SOURCE_ONLY = ("ground", "crs", "bounds", "nodata", "level_height_m",
                "default_building_height_m")
_IMAGE_ONLY = ("max_height_m", "invert")


class MapSettings(Section):
    """The map: a top-view picture (`image`) or a real place's survey data (`source`)."""

    image: Path | None = None
    """Top-view image, relative to the mission file. Exactly one of image and source."""
    source: Path | None = None
    """Survey file of a real place, relative to the mission file, its kind read from its
    contents: a surface raster (GeoTIFF...), a point cloud (LAS/LAZ), OpenStreetMap
    (.osm, .osm.pbf) or CityJSON (docs/real-maps.md)."""
    ground: Path | None = None
    """source: a bare-terrain raster; None: the ground comes from the source (docs/real-maps.md)."""
    crs: str | None = None
    """source: its CRS ("EPSG:28992") where the file has none, and over the file's."""
    bounds: BoundsSettings | None = None
    """source: read only this part of it."""
    resolution_m: Positive | None = None
    """Metres per cell (image: per pixel, default 1; source: default the source's own)."""
    max_height_m: Positive = 60.0
    """image: height of the darkest (invert: true) or brightest (invert: false) pixel."""
    ceiling_m: Positive = 120.0
    """Highest height above the ground below the vehicle may fly (before clearance): the EU's
    and the FAA's 120 m / 400 ft AGL; over terrain it rises and falls with the ground."""
    invert: bool = True
    """image: True is the thesis's convention, white is ground and black the tallest matter."""
    nodata: Literal["fill", "matter"] = "fill"
    """source: cells without data (lidar over water, gaps): filled from the surface around
    them, or made matter up to the ceiling."""
    level_height_m: Positive = 3.0
    """OSM: height of one building level (building:levels, roof:levels, building:min_level)."""
    default_building_height_m: Positive = DEFAULT_BUILDING_HEIGHT_M
    """OSM: height of a building that has neither height nor levels."""

    @model_validator(mode="before")
    @classmethod
    def _image_resolution(cls, data: object) -> object:
        if isinstance(data, dict) and data.get("image") is not None \
                and data.get("resolution_m") is None:
            return {**data, "resolution_m": 1.0}
        return data

    @model_validator(mode="after")
    def _one_map(self) -> MapSettings:
        if (self.image is None) == (self.source is None):
            raise ValueError("give exactly one of image (a top-view picture) and source (a "
                             "survey file)")
        # By value, not fields_set: with_overrides re-validates a full dump of the model.
        fields = type(self).model_fields
        wrong = [k for k in (_SOURCE_ONLY if self.image is not None else _IMAGE_ONLY)
                 if getattr(self, k) != fields[k].default]
        if wrong:
            needs = "source" if self.image is not None else "image"
            raise ValueError(f"{wrong[0]} is a setting of map.{needs}")
        return self

    @field_validator("crs")
    @classmethod
    def _known_crs(cls, value: str | None) -> str | None:
        if value is None:
            return value
        from pyproj import CRS
        from pyproj.exceptions import CRSError

        try:
            CRS.from_user_input(value)
        except CRSError:
            raise ValueError(f"{value!r} is not a CRS pyproj knows (e.g. EPSG:28992)") from None
        return value

    @property
    def file(self) -> Path:
        """The map's file: image or source."""
        return self.image if self.image is not None else self.source  # type: ignore[return-value]


class VehicleSettings(Section):
    """The multirotor's size and limits."""

    clearance_m: Positive = 2.0
    """Radius kept free around the vehicle: matter, ground and ceiling are inflated by it."""
    max_speed_m_s: Positive = 8.0
    """Horizontal speed limit."""
    max_climb_m_s: Positive = 3.0
    """Vertical speed limit going up."""
    max_descent_m_s: Positive = 2.0
    """Vertical speed limit going down."""
    max_accel_m_s2: Positive = 3.0
    """Acceleration limit, any direction."""
    max_yaw_rate_deg_s: Positive = 90.0
    """Yaw rate limit."""
    max_airspeed_m_s: Positive = 10.0
    """Fastest airspeed the vehicle holds at its tilt limit (its wind resistance): ArduPilot's
    Copter SITL 10.3 m/s at ANGLE_MAX 30 degrees, PX4's SIH about 9.8 at 45 (docs/wind.md)."""


class WindSettings(Section):
    """A steady wind to plan and time the flight in (docs/wind.md)."""

    speed_m_s: NonNegative
    """Mean speed at the reference height and above (all heights: uniform)."""
    from_deg: Annotated[float, Field(ge=0, le=360)]
    """Compass bearing it blows from: 0 north, 90 east."""
    profile: Literal["uniform", "sqrt"] = "uniform"
    """How it grows with height above the take-off: the same everywhere, or times
    sqrt(height / reference_height_m) below the reference height (ArduPilot SITL's
    SIM_WIND_T 0, its default)."""
    reference_height_m: Positive = 60.0
    """sqrt profile: full strength from this height up (ArduPilot's SIM_WIND_T_ALT)."""


class HomeSettings(Section):
    """Where the map origin is on Earth (anchors MAVLink global coordinates)."""

    lat_deg: Annotated[float, Field(ge=-90, le=90)] = -0.3142
    """WGS84 latitude of the map origin (x = y = 0); the default is ESPE, Sangolqui."""
    lon_deg: Annotated[float, Field(ge=-180, le=180)] = -78.4437
    """WGS84 longitude of the map origin."""
    alt_m: float = 2500.0
    """Altitude of the map origin's ground above mean sea level."""


class GeoPoint(Section):
    """A point on Earth: WGS84 degrees, and metres above the ground there."""

    lat_deg: Annotated[float, Field(ge=-90, le=90)]
    lon_deg: Annotated[float, Field(ge=-180, le=180)]
    height_m: float
    """Above the ground under the point (not above the map's datum)."""


class PlannerSettings(Section):
    objective: Literal["length", "time", "energy"] = "length"
    """What the plan minimises: path length (the thesis), flight time at the speed limits, or
    energy (the power model's: hover and drag for the time flown, plus climbing)."""
    guidance: bool = True
    """Start from the global any-angle route (layered Lazy Theta*); off: RRT* alone."""
    guidance_expansions: Annotated[int, Field(gt=0, le=MAX_GUIDANCE_EXPANSIONS)] = 2_000_000
    """Node expansions the global search may spend (deterministic, unlike a clock)."""
    routes: Annotated[int, Field(ge=1, le=6)] = 3
    """Candidates: the best route of up to this many distinct homotopy classes."""
    max_iterations: Annotated[int, Field(gt=0, le=MAX_RRT_ITERATIONS)] = 4500
    """RRT* iterations (the thesis used about 4500); it keeps improving after the first solution."""
    time_budget_s: Positive = 1.0
    """RRT*'s wall-clock budget: a safety cap (hitting it breaks seed determinism), or, with
    anytime, the time RRT* spends."""
    anytime: bool = False
    """RRT* iterates past max_iterations until time_budget_s (results then vary by machine)."""
    step_m: Positive | None = None
    """Steering distance: the longest edge RRT* adds; None: a tenth of the map's diagonal."""
    goal_bias: Fraction = 0.05
    """Probability of sampling the goal itself."""
    path_bias: Fraction = 0.3
    """Probability of sampling around the guidance route (a Gaussian of two cells about it)."""
    radius_m: Positive | None = None
    """Choose-parent / rewire radius (the thesis's cost value); None follows RRT* theory."""
    informed: bool = True
    """Sample inside the ellipsoid that can still improve the best solution once one exists."""
    seed: Annotated[int, Field(ge=0)] = 0
    """Random seed; the same seed gives the same plan."""


class GaSettings(Section):
    population: Annotated[int, Field(ge=4, le=MAX_POPULATION)] = 40
    """Individuals per generation (seed paths first, then perturbations of them)."""
    generations: Annotated[int, Field(ge=1, le=MAX_GENERATIONS)] = 60
    """Generations after the initial population."""
    crossover_rate: Fraction = 0.8
    """Probability a child comes from crossover ("evolution") rather than a copy."""
    mutation_rate: Fraction = 0.3
    """Probability a child then gets one mutation (move, insert or delete a via point)."""
    mutation_sigma_m: Positive = 4.0
    """Standard deviation of Gaussian via-point moves and of the initial perturbations."""
    selection: Literal["roulette", "tournament"] = "roulette"
    """Parent selection: fitness-proportional roulette wheel (thesis eq. 10) or tournament."""
    tournament_size: Annotated[int, Field(ge=2)] = 3
    """Entrants per tournament (selection: tournament)."""
    elite: Annotated[int, Field(ge=0)] = 2
    """Best individuals copied unchanged into the next generation."""
    collision_penalty: Positive = 1000.0
    """Cost added per path segment that fails the clearance check."""
    local_search_iterations: Annotated[int, Field(ge=0, le=MAX_LOCAL_SEARCH_ITERATIONS)] = 100
    """Gradient-descent sweeps refining each route (thesis eq. 12)."""
    seed_routes: Annotated[int, Field(ge=0, le=MAX_SEED_ROUTES)] = 4
    """Distinct RRT* tree routes to the goal seeded into the population besides the best path."""

    @model_validator(mode="after")
    def _counts_fit_the_population(self) -> GaSettings:
        for name in ("tournament_size", "elite"):
            if getattr(self, name) > self.population:
                raise ValueError(f"{name} must be at most population ({self.population})")
        return self


class SmoothingSettings(Section):
    resample_step_m: Positive = 1.0
    """Spacing of the smoothed path's points (each segment split into equal pieces)."""
    window_m: Positive = 15.0
    """Savitzky-Golay window length along the path."""
    polyorder: Annotated[int, Field(ge=1, le=5)] = 3
    """Savitzky-Golay polynomial order."""
    margin_m: NonNegative = 0.5
    """Extra clearance planned with, so smoothing can round corners (0 if only bare clearance
    fits)."""


class ControllerSettings(Section):
    rate_hz: Positive = 50.0
    """Position telemetry asked for (the follower runs on every position: its rate)."""
    k_rho: NonNegative = 0.5
    """Reference speed v_d = v_profile / (1 + k_rho * rho), rho = distance to the path (1/m)."""
    gains: tuple[Positive, Positive, Positive, Positive] = (2.0, 2.0, 2.0, 1.5)
    """Diagonal of K_max for x, y, z, yaw."""
    goal_tolerance_m: Positive = 1.0
    """The goal counts as reached within this distance (the traverse ends there)."""
    frame: Literal["body", "local"] = "local"
    """Velocity setpoint frame: local NED, or body (the thesis's J(psi)^-1, rotated by the yaw
    measured here while the autopilot rotates by its own, later one: it tracks worse, see
    docs/autopilots.md#px4-offboard)."""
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
    """MAVSDK-style URL (udpin://, udpout://, tcpin://, tcpout://, serial://); None: built-in
    SITL."""
    mode: Literal["offboard", "mission"] = "offboard"
    """offboard: stream the path follower's setpoints; mission: upload the path as a mission."""
    backend: Literal["pymavlink", "mavsdk"] = "pymavlink"
    """MAVLink client: our pymavlink link, or MAVSDK v4 (the same flight either way)."""
    flavor: Literal["px4", "ardupilot"] = "px4"
    """Flavor of the built-in SITL (a real autopilot is detected from its HEARTBEAT) and of the
    mission `plan --qgc / --wpl` writes."""
    heartbeat_timeout_s: Positive = 3.0
    """The link counts as lost after this long (vehicle time) without the vehicle's HEARTBEAT."""
    heartbeat_interval_s: Positive = 1.0
    """Period of our GCS HEARTBEAT, in vehicle time (divide by the SITL speedup for wall time)."""
    connect_timeout_s: Positive = 20.0
    """How long to wait for the vehicle's first HEARTBEAT (wall clock)."""
    start_tolerance_m: Positive = 5.0
    """The vehicle must stand this close (horizontally) to `start`, or nothing is flown."""
    system_id: Annotated[int, Field(ge=1, le=255)] = 255
    """Our MAVLink system id (ground stations use 255 by convention; give each ground station
    on one vehicle its own). Both backends send with it (MAVSDK: its Configuration's)."""
    component_id: Annotated[int, Field(ge=1, le=255)] = 190
    """Our MAVLink component id (190: MAV_COMP_ID_MISSIONPLANNER, a ground station; 0 is
    everyone's). Before arming the pymavlink backend listens for another ground station
    commanding the vehicle and refuses to take off (docs/flying.md); the MAVSDK backend sends
    with these ids (MAVSDK's Configuration) but does not look for other stations: not
    implemented there (MAVSDK answers and filters the acks and mission messages itself)."""
    signing_key_file: Path | None = None
    """MAVLink 2 signing: file holding the 32-byte key (64 hex digits or 32 raw bytes),
    readable by its owner only (relative to the mission file; `fly --signing-key-file`
    overrides). Everything sent is signed; unsigned or badly signed input is dropped. The key
    itself never goes in a mission file or on a command line. None: unsigned link."""
    mission_timeout_s: Positive = 1.5
    """Mission protocol: wait per step before resending (MAVLink guide default 1.5 s)."""
    mission_retries: Annotated[int, Field(ge=0)] = 5
    """Mission protocol: resends per step before the transfer fails."""
    arm_timeout_s: Positive = 60.0
    """Keep retrying arming this long while the vehicle is not ready (ArduPilot's estimator)."""
    setpoint_rate_hz: Annotated[float, Field(ge=10)] = 20.0
    """Offboard setpoint re-send rate in vehicle time (PX4 fails safe under 2 Hz)."""

    @model_validator(mode="after")
    def _signing_needs_our_link(self) -> LinkSettings:
        if self.signing_key_file is not None and self.backend != "pymavlink":
            raise ValueError("signing_key_file: MAVLink signing needs backend pymavlink "
                             "(MAVSDK's Python API cannot sign)")
        return self


MQTT_DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}


@dataclass(frozen=True)
class BrokerAddress:
    """Where the MQTT broker is and whom to log in as (the password is never in a URL)."""

    host: str
    port: int
    tls: bool
    username: str | None = None

    @property
    def display(self) -> str:
        scheme = "mqtts" if self.tls else "mqtt"
        user = f"{self.username}@" if self.username else ""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{scheme}://{user}{host}:{self.port}"


MQTT_PASSWORD_ENV = "GCS_PLANNER_MQTT_PASSWORD"
"""Environment variable holding the broker password when no password file is given."""


def parse_broker_url(url: str) -> BrokerAddress:
    """`mqtt://[user@]host[:port]` (1883) or `mqtts://...` (TLS, 8883), else ValueError.

    A password in the URL is refused (it would sit in clear in a mission file or in the
    process list); error messages never repeat the URL.
    """
    try:
        parts = urlsplit(url.strip())
        port = parts.port
    except ValueError:
        raise ValueError("port must be a number in 1..65535") from None
    if parts.scheme not in MQTT_DEFAULT_PORTS:
        raise ValueError("expected mqtt://host[:port] or mqtts://host[:port]")
    if not parts.hostname:
        raise ValueError("no broker host")
    if parts.password is not None:
        raise ValueError(f"no password in the URL (it would be readable in clear): give "
                         f"mqtt.password_file / --mqtt-password-file, or set {MQTT_PASSWORD_ENV}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError("a broker URL has no path, query or fragment")
    if port == 0:
        raise ValueError("port must be a number in 1..65535")
    return BrokerAddress(
        host=parts.hostname,
        port=port or MQTT_DEFAULT_PORTS[parts.scheme],
        tls=parts.scheme == "mqtts",
        username=unquote(parts.username) if parts.username else None,
    )


def check_topic_levels(value: str, *, several: bool) -> str:
    """A topic fragment we publish under: no wildcards or empty levels; one level unless several."""
    if any(c in value for c in "+#\0"):
        raise ValueError(f"{value!r}: MQTT wildcards (+ #) and NUL are not allowed in topic names")
    if not several and "/" in value:
        raise ValueError(f"{value!r}: must be a single topic level (no '/')")
    if value and "" in value.split("/"):
        raise ValueError(f"{value!r}: empty topic level (leading, trailing or double '/')")
    return value


class MqttSettings(Section):
    url: str = "mqtt://127.0.0.1:1883"
    """Broker: mqtt://[user@]host[:port] (port 1883), or mqtts:// for TLS (8883); no password."""
    password_file: Path | None = None
    """File holding the password of the URL's user (private to its owner; one line), relative
    to the mission file; None: the GCS_PLANNER_MQTT_PASSWORD environment variable, if set."""
    ca_file: Path | None = None
    """mqtts: PEM certificates of the CA(s) the broker's certificate must chain to; None: the
    system's trusted CAs."""
    cert_file: Path | None = None
    """mqtts: PEM client certificate presented to the broker (with key_file, or a key inside)."""
    key_file: Path | None = None
    """mqtts: PEM private key of cert_file, unencrypted, private to its owner."""
    prefix: str = "gcs"
    """Leading topic levels (may contain '/'): topics are PREFIX/VEHICLE/{telemetry,status,...}."""
    vehicle: str = "uav1"
    """This vehicle's topic level (one level, no '/')."""
    telemetry_hz: Positive = 5.0
    """Telemetry publishing rate; only the latest sample is sent, never a backlog."""
    keepalive_s: Annotated[int, Field(ge=1, le=65535)] = 10
    """MQTT keepalive and acknowledgement timeout; a silent broker is dropped after about 2x it."""
    reconnect_min_s: Positive = 0.5
    """First reconnection delay; it doubles after each failed attempt."""
    reconnect_max_s: Positive = 10.0
    """Longest reconnection delay."""

    @property
    def address(self) -> BrokerAddress:
        return parse_broker_url(self.url)

    @field_validator("url")
    @classmethod
    def _broker_url(cls, value: str) -> str:
        parse_broker_url(value)
        return value

    @field_validator("prefix")
    @classmethod
    def _topic_prefix(cls, value: str) -> str:
        return check_topic_levels(value, several=True)

    @field_validator("vehicle")
    @classmethod
    def _topic_vehicle(cls, value: str) -> str:
        if not value:
            raise ValueError("must not be empty")
        return check_topic_levels(value, several=False)

    @model_validator(mode="after")
    def _backoff_order(self) -> MqttSettings:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be at least reconnect_min_s")
        tls_files = [n for n in ("ca_file", "cert_file", "key_file") if getattr(self, n)]
        if tls_files and not self.address.tls:
            raise ValueError(f"{tls_files[0]} needs TLS: use an mqtts:// URL")
        if self.key_file is not None and self.cert_file is None:
            raise ValueError("key_file needs cert_file")
        return self

    def file_fields(self) -> MqttFiles:
        """The file settings given (password and TLS files), by field name."""
        files: MqttFiles = {}
        for name in MQTT_FILE_FIELDS:
            if (path := getattr(self, name)) is not None:
                files[name] = path
        return files


MqttFileField = Literal["password_file", "ca_file", "cert_file", "key_file"]
MQTT_FILE_FIELDS: tuple[MqttFileField, ...] = ("password_file", "ca_file", "cert_file", "key_file")


class MqttFiles(TypedDict, total=False):
    """The mqtt section's file fields that are given: broker_login's keyword arguments."""

    password_file: Path
    ca_file: Path
    cert_file: Path
    key_file: Path


class Mission(Section):
    name: str = ""
    """Shown in reports; defaults to the file's stem."""
    map: MapSettings
    vehicle: VehicleSettings = VehicleSettings()
    start: Point3 | GeoPoint | Literal["vehicle"]
    """Map-frame metres, {lat_deg, lon_deg, height_m} on a georeferenced map, or `vehicle`:
    plan from where the vehicle is at connect time."""
    goal: Point3 | GeoPoint
    """Map-frame metres, or {lat_deg, lon_deg, height_m}: where the flight ends."""
    home: HomeSettings = HomeSettings()
    """Picture maps: where the map's origin is on Earth. Real maps place themselves: only
    alt_m may be given (the flat ground of an OSM map)."""
    planner: PlannerSettings = PlannerSettings()
    ga: GaSettings = GaSettings()
    smoothing: SmoothingSettings = SmoothingSettings()
    controller: ControllerSettings = ControllerSettings()
    link: LinkSettings = LinkSettings()
    mqtt: MqttSettings | None = None
    """MQTT telemetry bridge; absent: no MQTT."""
    wind: WindSettings | Literal["autopilot"] | None = None
    """The wind planned with (absent: calm air); `autopilot`: the autopilot's estimate,
    hovering over the start after take-off, planned again in it (offboard; docs/wind.md)."""
    zones: tuple[ZoneSettings, ...] = ()
    """Keep-out volumes planned around with the vehicle's clearance; those from the ground up
    with no ceiling are also uploaded to the autopilot as exclusion fences (docs/zones.md)."""
    _source: str | None = PrivateAttr(default=None)

    @property
    def source(self) -> str:
        """Where this mission came from, for error messages: its file, else its name."""
        return self._source or self.name or "mission"

    @field_validator("start", mode="before")
    @classmethod
    def _start_form(cls, value: object) -> object:
        if isinstance(value, str) and value != "vehicle":
            raise ValueError("must be [x, y, z] in metres, {lat_deg, lon_deg, height_m} or "
                             "'vehicle'")
        return value

    @model_validator(mode="after")
    def _coordinates_need_a_place(self) -> Mission:
        geo = [name for name in ("start", "goal") if isinstance(getattr(self, name), GeoPoint)]
        if geo and self.map.source is None and self.home == HomeSettings():
            raise ValueError(f"{geo[0]}: lat_deg/lon_deg need a map placed on Earth: a "
                             "map.source, or home for a picture map")
        placed = self.map.source is not None or self.home != HomeSettings()
        for k, zone in enumerate(self.zones):
            if zone.geographic and not placed:
                raise ValueError(f"zones[{k}]: WGS84 corners need a map placed on Earth: a "
                                 "map.source, or home for a picture map")
        ids = [zone.id for zone in self.zones]
        if len(set(ids)) != len(ids):
            twice = next(i for i in ids if ids.count(i) > 1)
            raise ValueError(f"zones: id {twice!r} is given twice")
        return self

    @model_validator(mode="after")
    def _autopilot_wind_in_offboard(self) -> Mission:
        if self.wind == "autopilot" and self.link.mode == "mission":
            raise ValueError("wind: autopilot needs link.mode offboard (a mission is uploaded "
                             "before take-off); give wind: {speed_m_s, from_deg} instead")
        return self

    @model_validator(mode="after")
    def _ceiling_above_clearance(self) -> Mission:
        if self.map.ceiling_m <= 2 * self.vehicle.clearance_m:
            raise ValueError("map.ceiling_m must exceed twice vehicle.clearance_m")
        return self

    @property
    def start_m(self) -> Point3 | None:
        """The start in map metres (None: 'vehicle'), once plan.world has placed the mission."""
        if self.start == "vehicle":
            return None
        if isinstance(self.start, GeoPoint):
            raise MissionError(f"{self.source}: start: not placed on the map yet")
        return self.start

    @property
    def goal_m(self) -> Point3:
        """The goal in map metres, once plan.world has placed the mission."""
        if isinstance(self.goal, GeoPoint):
            raise MissionError(f"{self.source}: goal: not placed on the map yet")
        return self.goal

    def with_overrides(self, **sections: dict) -> Mission:
        """A copy with some fields of some sections replaced, validated again (MissionError)."""
        data = self.model_dump()
        for section, fields in sections.items():
            if isinstance(data.get(section), dict):
                data[section].update(fields)
            else:
                data[section] = fields
        try:
            mission = Mission.model_validate(data)
        except ValidationError as exc:
            raise MissionError(f"{self.source}: {_first_error(exc)}") from None
        mission._source = self._source
        return mission


_POINT_ERRORS = {"tuple_type", "too_long", "too_short", "missing", "literal_error",
                 "model_type", "model_attributes_type"}


def _describe(error: ErrorDetails) -> str:
    # Union branches add their type names ("tuple[float, ...]", "WindSettings") to loc: keep
    # field names only (snake_case).
    parts = [p for p in error["loc"]
             if isinstance(p, int) or (str(p).isidentifier() and not str(p)[:1].isupper())]
    loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in parts).lstrip(".")
    msg = error["msg"].removeprefix("Value error, ")
    kind = error["type"]
    if kind == "extra_forbidden":
        msg = "unknown key"
    elif parts and parts[0] in ("start", "goal") and kind in _POINT_ERRORS:
        loc = str(parts[0])
        msg = ("must be [x, y, z] in metres, {lat_deg, lon_deg, height_m}"
               + (" or 'vehicle'" if loc == "start" else ""))
    elif kind == "missing":
        msg = "required field missing"
    elif kind == "model_type":
        msg = "must be a mapping of fields" + (" or 'autopilot'" if loc == "wind" else "")
    elif kind == "path_type":
        msg = "must be a file path"
    return f"{loc}: {msg}" if loc else msg


def _first_error(exc: ValidationError) -> str:
    # dict.fromkeys: a union reports one mistake once per branch; say it once. A mapping given
    # where a union also takes a keyword (wind: autopilot) is wrong in its fields, not there.
    errors = exc.errors()
    fields = {e["loc"][0] for e in errors if e["type"] != "literal_error" and e["loc"]}

    def keyword_branch(e: ErrorDetails) -> bool:
        return e["type"] == "literal_error" and len(e["loc"]) == 2 and e["loc"][0] in fields

    errors = [e for e in errors if not keyword_branch(e)] or errors
    found = list(dict.fromkeys(_describe(e) for e in errors))
    more = f" (and {len(found) - 1} more)" if len(found) > 1 else ""
    return f"{found[0]}{more}"


class _UniqueKeyLoader(yaml.SafeLoader):
    """Safe YAML, except that a key given twice is an error rather than a silent override."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if not isinstance(key, (str, int, float, bool)):
                continue  # unhashable keys are left for the model to reject
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep)


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; image path resolved against the file's folder."""
    path = Path(path)
    try:
        if path.exists() and not path.is_file():  # /dev/zero, a FIFO, a directory
            raise MissionError(f"{path}: not a regular file (expected a YAML mission file)")
        with path.open("rb") as file:
            raw = file.read(MISSION_FILE_MAX_BYTES + 1)
        if len(raw) > MISSION_FILE_MAX_BYTES:
            raise MissionError(f"{path}: over {MISSION_FILE_MAX_BYTES >> 20} MiB, the limit for "
                               "a mission file (expected a YAML mission file)")
        text = raw.decode("utf-8")
    except OSError as exc:
        raise MissionError(f"{path}: cannot read mission file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise MissionError(f"{path}: not a text file (expected YAML)") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(exc, "problem", None)
        detail = f": {problem}" if problem else ""
        raise MissionError(f"{path}: not valid YAML{where}{detail}") from None
    if not isinstance(data, dict):
        raise MissionError(f"{path}: expected a mapping of sections at the top level")
    for section, keys in (("map", ("image", "source", "ground")), ("mqtt", MQTT_FILE_FIELDS),
                          ("link", ("signing_key_file",))):
        fields = data.get(section)
        for key in keys:
            if isinstance(fields, dict) and isinstance(fields.get(key), str):
                given = Path(fields[key])
                fields[key] = given if given.is_absolute() else (path.parent / given)
    data.setdefault("name", path.stem)
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionError(f"{path}: {_first_error(exc)}") from None
    mission._source = str(path)
    return mission
