"""The stub's world: the height map it checks collisions against, the geodetic anchor, and the
mission YAML reader (the stub reads the file itself: it imports nothing from gcs_planner).

Map frame: ENU metres, x east = col * res, y north = (rows - 1 - row) * res; pixel (row, col) is
the cell centred there. Matter fills each cell from 0 up to its height; outside the image there
is open ground (height 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEFAULT_HOME = (-0.3142, -78.4437, 2500.0)


class SitlError(Exception):
    """Bad input or a failed start, with a one-line message. `exit_code`: 2 input, 4 link."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclass(frozen=True)
class HeightGrid:
    """Heights (rows, cols) float32 in image-row order, metres per cell."""

    heights: np.ndarray
    resolution_m: float

    def height_at(self, x: float, y: float) -> float:
        """Top of the matter in the cell containing (x, y); 0 outside the map."""
        rows, cols = self.heights.shape
        col = math.floor(x / self.resolution_m + 0.5)
        row = rows - 1 - math.floor(y / self.resolution_m + 0.5)
        if 0 <= row < rows and 0 <= col < cols:
            return float(self.heights[row, col])
        return 0.0


FLAT = HeightGrid(np.zeros((1, 1), dtype=np.float32), 1.0)


class GeoFrame:
    """Map ENU <-> WGS84 around an origin (lat, lon, alt AMSL) with pymap3d.

    `to_global` runs at telemetry rates, and pymap3d's iterative ECEF -> geodetic costs about
    0.3 ms: it is evaluated exactly at reference points, with pymap3d's Jacobian there for
    points within `RELINEARISE_M` (the neglected second-order terms are below 0.1 mm, far
    under MAVLink's 1e-7 degree resolution). A few references are kept (vehicle, home, ...).
    """

    RELINEARISE_M = 25.0
    REFERENCES = 8

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        import pymap3d  # geodesy is only needed once the stub runs

        self.lat_deg, self.lon_deg, self.alt_m = float(lat_deg), float(lon_deg), float(alt_m)
        self._pm = pymap3d
        self._refs: list[tuple[tuple[float, float, float], np.ndarray, np.ndarray]] = []

    def exact_global(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of an ENU point, straight from pymap3d."""
        lat, lon, alt = self._pm.enu2geodetic(x, y, z, self.lat_deg, self.lon_deg, self.alt_m)
        return float(lat), float(lon), float(alt)

    def to_global(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of an ENU point."""
        for ref, g, jac in self._refs:  # noqa: B007 (g, jac: used after the break)
            if abs(x - ref[0]) + abs(y - ref[1]) + abs(z - ref[2]) <= self.RELINEARISE_M:
                break
        else:
            ref, g, jac = (x, y, z), np.array(self.exact_global(x, y, z)), np.zeros((3, 3))
            for axis in range(3):
                step = [x, y, z]
                step[axis] += 1.0
                jac[:, axis] = np.array(self.exact_global(*step)) - g
            self._refs.insert(0, (ref, g, jac))
            del self._refs[self.REFERENCES:]
        dx, dy, dz = x - ref[0], y - ref[1], z - ref[2]
        return (float(g[0] + jac[0, 0] * dx + jac[0, 1] * dy + jac[0, 2] * dz),
                float(g[1] + jac[1, 0] * dx + jac[1, 1] * dy + jac[1, 2] * dz),
                float(g[2] + jac[2, 0] * dx + jac[2, 1] * dy + jac[2, 2] * dz))

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """ENU metres of a geodetic point (altitude AMSL)."""
        e, n, u = self._pm.geodetic2enu(lat_deg, lon_deg, alt_m,
                                        self.lat_deg, self.lon_deg, self.alt_m)
        return float(e), float(n), float(u)


@dataclass(frozen=True)
class MissionWorld:
    """What the stub takes from a mission file."""

    grid: HeightGrid
    home: tuple[float, float, float]
    flavor: str | None
    start_xy: tuple[float, float] | None
    vehicle_limits: dict[str, float]


def _section(data: dict, name: str, path: Path) -> dict:
    value = data.get(name) or {}
    if not isinstance(value, dict):
        raise SitlError(f"{path}: {name}: expected a mapping")
    return value


def _number(section: dict, key: str, default: float, where: str) -> float:
    value = section.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SitlError(f"{where}.{key}: expected a number, got {value!r}")
    return float(value)


def load_height_grid(image: Path, resolution_m: float, max_height_m: float,
                     invert: bool) -> HeightGrid:
    """Height = (1 - grey/255) * max (invert) or grey/255 * max; grey = OpenCV BGR2GRAY."""
    import cv2

    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SitlError(f"{image}: cannot read the map image")
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
    heights = (1.0 - grey) * max_height_m if invert else grey * max_height_m
    return HeightGrid(heights.astype(np.float32), resolution_m)


VEHICLE_KEYS = ("max_speed_m_s", "max_climb_m_s", "max_descent_m_s", "max_accel_m_s2",
                "max_yaw_rate_deg_s")


def load_heights(path: Path) -> HeightGrid:
    """A real map's grid as gcs-planner writes it: .npz with `heights` (rows, cols, image row
    order, map metres) and `resolution_m`."""
    try:
        with np.load(path) as data:
            heights = np.asarray(data["heights"], dtype=np.float32)
            resolution = float(data["resolution_m"])
    except (OSError, KeyError, ValueError) as exc:
        raise SitlError(f"--heights {path}: not a map grid ({exc})") from None
    if heights.ndim != 2 or not (resolution > 0 and math.isfinite(resolution)):
        raise SitlError(f"--heights {path}: expected 2-D heights and a positive resolution_m")
    return HeightGrid(heights, resolution)


def load_mission_world(path: Path, heights: Path | None = None) -> MissionWorld:
    """Read the map, home, flavor, start and vehicle limits of a mission YAML; a real map's grid
    comes from `heights` (the stub reads picture maps only)."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise SitlError(f"{path}: cannot read mission file ({exc.strerror})") from None
    except yaml.YAMLError:
        raise SitlError(f"{path}: not valid YAML") from None
    if not isinstance(data, dict):
        raise SitlError(f"{path}: expected a mapping of sections at the top level")
    map_section = _section(data, "map", path)
    if heights is not None:
        grid = load_heights(heights)
    elif "source" in map_section:
        raise SitlError(f"{path}: map.source: a real map; give its grid with --heights "
                        "(gcs-planner fly does)")
    elif "image" not in map_section:
        raise SitlError(f"{path}: map.image: required field missing")
    else:
        image = Path(str(map_section["image"]))
        image = image if image.is_absolute() else Path(path).parent / image
        resolution = _number(map_section, "resolution_m", 1.0, f"{path}: map")
        max_height = _number(map_section, "max_height_m", 60.0, f"{path}: map")
        if resolution <= 0 or max_height <= 0:
            raise SitlError(f"{path}: map.resolution_m and map.max_height_m must be positive")
        grid = load_height_grid(image, resolution, max_height,
                                bool(map_section.get("invert", True)))

    home_section = _section(data, "home", path)
    home = (
        _number(home_section, "lat_deg", DEFAULT_HOME[0], f"{path}: home"),
        _number(home_section, "lon_deg", DEFAULT_HOME[1], f"{path}: home"),
        _number(home_section, "alt_m", DEFAULT_HOME[2], f"{path}: home"),
    )
    if not (-90 <= home[0] <= 90 and -180 <= home[1] <= 180):
        raise SitlError(f"{path}: home: latitude or longitude out of range")
    flavor = _section(data, "link", path).get("flavor")
    if flavor is not None and flavor not in ("px4", "ardupilot"):
        raise SitlError(f"{path}: link.flavor: expected px4 or ardupilot, got {flavor!r}")
    start = data.get("start")
    start_xy = None
    if isinstance(start, (list, tuple)) and len(start) == 3:
        try:
            start_xy = (float(start[0]), float(start[1]))
        except (TypeError, ValueError):
            raise SitlError(f"{path}: start: expected [x, y, z] in metres") from None
    vehicle_section = _section(data, "vehicle", path)
    limits = {k: _number(vehicle_section, k, 0.0, f"{path}: vehicle")
              for k in VEHICLE_KEYS if k in vehicle_section}
    return MissionWorld(grid, home, flavor, start_xy, limits)
