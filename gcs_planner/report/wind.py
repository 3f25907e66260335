"""The wind of a flight, for the report: the wind it was planned in beside the one the autopilot
estimated (ArduPilot's WIND, PX4's WIND_COV), or why there is no estimate; the air-relative
velocities the power model takes; the words the figure and the summary line use. Pure: arrays
and records in, dicts and strings out.

Directions are compass bearings the wind comes FROM (0 north, 90 east), as the mission's
`wind.from_deg` and WIND.direction; velocities are the air's over the ground (east, north:
where it blows to), as core.wind.Wind and WIND_COV's wind_y, wind_x.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.wind import Wind, wind_from_bearing

__all__ = [
    "DRAG_FUSION_PARAMS",
    "WindArrow",
    "WindObservations",
    "air_velocity",
    "drag_fusion_on",
    "estimated_wind",
    "missing_estimate",
    "planned_wind",
    "wind_arrows",
    "wind_entry",
    "wind_label",
    "wind_summary",
]

DRAG_FUSION_PARAMS = ("EK3_DRAG_BCOEF_X", "EK3_DRAG_BCOEF_Y", "EK3_DRAG_MCOEF")
"""ArduPilot EKF3's drag fusion: without it a copter estimates no wind (WIND of speed 0)."""


def _empty() -> np.ndarray:
    return np.zeros(0)


@dataclass(frozen=True, eq=False)
class WindObservations:
    """What the autopilot said of the wind over a flight: its estimates (K of them) and what
    explains their absence."""

    flavor: str
    message: str | None
    """The estimate's message listened for (WIND, WIND_COV); None: the backend reads none."""
    t_s: np.ndarray = field(default_factory=_empty)
    """(K,) vehicle time of each estimate."""
    east_m_s: np.ndarray = field(default_factory=_empty)
    """(K,) the air's velocity east."""
    north_m_s: np.ndarray = field(default_factory=_empty)
    without_estimate: int = 0
    """Messages that carried no estimate (ArduPilot's speed 0 from -180, WIND_COV's NaN)."""
    refused: str | None = None
    """How the vehicle refused the message's interval (None: accepted)."""
    drag_fusion: Mapping[str, float] | None = None
    """ArduPilot's DRAG_FUSION_PARAMS as read (None: not read)."""
    unread: str | None = None
    """Why the backend reads no estimate (message None)."""

    @classmethod
    def of(cls, flavor: str, message: str | None,
           estimates: Sequence[tuple[float, float, float]], *, without_estimate: int = 0,
           refused: str | None = None,
           drag_fusion: Mapping[str, float] | None = None) -> WindObservations:
        """From (vehicle time, east, north) triples, oldest first."""
        values = np.asarray(estimates, dtype=np.float64).reshape(-1, 3)
        return cls(flavor, message, values[:, 0], values[:, 1], values[:, 2],
                   without_estimate, refused, drag_fusion)

    def within(self, first_s: float, last_s: float) -> WindObservations:
        """The estimates from vehicle time first_s to last_s (the recorded flight)."""
        keep = (self.t_s >= first_s) & (self.t_s <= last_s)
        return replace(self, t_s=self.t_s[keep], east_m_s=self.east_m_s[keep],
                       north_m_s=self.north_m_s[keep])

    def latest_at(self, t_s: np.ndarray) -> np.ndarray:
        """(M, 2) the latest estimate (east, north) at each time; NaN before the first."""
        t = np.asarray(t_s, dtype=np.float64)
        out = np.full((len(t), 2), np.nan)
        if len(self.t_s):
            index = np.searchsorted(self.t_s, t, side="right") - 1
            known = index >= 0
            out[known, 0] = self.east_m_s[index[known]]
            out[known, 1] = self.north_m_s[index[known]]
        return out


def drag_fusion_on(params: Mapping[str, float]) -> bool:
    """EKF3 fuses drag (and so estimates the wind) with both ballistic coefficients or a
    momentum drag coefficient set."""
    return (params.get("EK3_DRAG_BCOEF_X", 0.0) > 0 and params.get("EK3_DRAG_BCOEF_Y", 0.0) > 0) \
        or params.get("EK3_DRAG_MCOEF", 0.0) > 0


def planned_wind(wind: Wind, heights_z: np.ndarray | None = None) -> dict | None:
    """The plan's wind (None: calm): speed at full strength, bearing, profile; with the
    heights flown, its mean speed there (a sqrt profile is weaker low down)."""
    if wind.calm:
        return None
    entry: dict = {"speed_m_s": round(wind.speed_m_s, 3), "from_deg": round(wind.from_deg, 2),
                   "profile": wind.profile}
    if wind.profile == "sqrt":
        entry["reference_height_m"] = wind.reference_height_m
    if heights_z is not None and len(heights_z):
        at = wind.at(np.asarray(heights_z, dtype=np.float64))
        entry["mean_speed_flown_m_s"] = round(float(np.hypot(at[:, 0], at[:, 1]).mean()), 3)
    return entry


def estimated_wind(observed: WindObservations) -> dict | None:
    """The estimates' summary (None: none): the message, how many, the mean and largest
    speed, and the bearing the mean wind comes from (of the mean vector: bearings do not
    average)."""
    if not len(observed.t_s):
        return None
    speeds = np.hypot(observed.east_m_s, observed.north_m_s)
    mean = Wind(float(observed.east_m_s.mean()), float(observed.north_m_s.mean()))
    return {"source": observed.message, "samples": int(len(speeds)),
            "mean_speed_m_s": round(float(speeds.mean()), 3),
            "max_speed_m_s": round(float(speeds.max()), 3),
            "from_deg": round(mean.from_deg, 2),
            "first_s": round(float(observed.t_s[0]), 3),
            "last_s": round(float(observed.t_s[-1]), 3)}


def _named(flavor: str) -> str:
    return {"ardupilot": "ArduPilot", "px4": "PX4"}.get(flavor, f"the {flavor} autopilot")


def missing_estimate(observed: WindObservations) -> str | None:
    """Why there is no estimate, in one line (None: there is one)."""
    if len(observed.t_s):
        return None
    if observed.message is None:
        return observed.unread or "the wind estimate was not read"
    who, message = _named(observed.flavor), observed.message
    if observed.without_estimate:
        if message == "WIND_COV":
            return f"{who} sent WIND_COV without an estimate (NaN)"
        params = observed.drag_fusion
        if params is None:
            return (f"{who} reported no estimate (WIND speed 0 from -180); EKF3 drag fusion "
                    f"({'/'.join(DRAG_FUSION_PARAMS)}) could not be read")
        if not drag_fusion_on(params):
            return f"{who} reported no estimate: EKF3 drag fusion is off (EK3_DRAG_BCOEF_X/Y)"
        values = ", ".join(f"{name} {params[name]:g}" for name in DRAG_FUSION_PARAMS
                           if name in params)
        return (f"{who} sent only WIND of speed 0 from -180 (no estimate, or exactly calm) "
                f"though EKF3 drag fusion is configured ({values})")
    if observed.refused is not None:
        return f"{who} refused {message} ({observed.refused}) and sent none"
    return f"{who} sends no {message}"


def wind_entry(planned: Wind, observed: WindObservations,
               heights_z: np.ndarray | None = None) -> dict:
    """report.json's `wind`: planned (or None: calm), estimated (or None) and, without an
    estimate, estimate_missing: why."""
    return {"planned": planned_wind(planned, heights_z), "estimated": estimated_wind(observed),
            "estimate_missing": missing_estimate(observed)}


def air_velocity(t_s: np.ndarray, position: np.ndarray, velocity: np.ndarray, planned: Wind,
                 observed: WindObservations) -> tuple[np.ndarray, str]:
    """(M, 3) the velocities relative to the air (ground velocity less the wind) and which
    wind: the estimate where there is one (interpolated in time, held before the first and
    after the last), else the planned wind at each height, else none ("calm")."""
    air = np.array(velocity, dtype=np.float64).reshape(-1, 3)
    if len(observed.t_s):
        t = np.asarray(t_s, dtype=np.float64)
        air[:, 0] -= np.interp(t, observed.t_s, observed.east_m_s)
        air[:, 1] -= np.interp(t, observed.t_s, observed.north_m_s)
        return air, f"{observed.message} estimate"
    if planned.calm:
        return air, "calm"
    air[:, :2] -= planned.at(np.asarray(position, dtype=np.float64).reshape(-1, 3)[:, 2])
    return air, "planned wind"


def wind_label(speed_m_s: float, from_deg: float, what: str) -> str:
    """"wind 8.0 m/s from 90° (planned)"."""
    return f"wind {speed_m_s:.1f} m/s from {from_deg % 360.0:.0f}° ({what})"


@dataclass(frozen=True)
class WindArrow:
    """One wind to draw: its label and the air's velocity (east, north, m/s)."""

    label: str
    east_m_s: float
    north_m_s: float
    kind: str
    """planned or estimated."""


def wind_arrows(entry: Mapping | None) -> list[WindArrow]:
    """The winds of report.json's `wind` entry to draw: the planned one and the estimate's
    mean (none for a calm plan without an estimate)."""
    arrows = []
    planned = (entry or {}).get("planned")
    if planned:
        what = "planned"
        flown = planned.get("mean_speed_flown_m_s")
        if planned["profile"] != "uniform" and flown is not None:  # weaker low down
            what += f", {flown:.1f} m/s as flown"
        arrows.append(WindArrow(wind_label(planned["speed_m_s"], planned["from_deg"], what),
                                *wind_from_bearing(planned["speed_m_s"], planned["from_deg"]),
                                "planned"))
    estimated = (entry or {}).get("estimated")
    if estimated:
        speed, bearing = estimated["mean_speed_m_s"], estimated["from_deg"]
        arrows.append(WindArrow(wind_label(speed, bearing, f"{estimated['source']} estimate"),
                                *wind_from_bearing(speed, bearing), "estimated"))
    return arrows


def wind_summary(entry: Mapping | None) -> str | None:
    """A few words for the fly summary line (None: calm and nothing estimated)."""
    if not entry or (entry.get("planned") is None and entry.get("estimated") is None):
        return None
    planned, estimated = entry.get("planned"), entry.get("estimated")
    words = ("wind calm planned" if planned is None else
             f"wind {planned['speed_m_s']:.1f} m/s from {planned['from_deg']:.0f} planned")
    if estimated is None:
        return f"{words}, no estimate"
    return (f"{words}, {estimated['mean_speed_m_s']:.1f} m/s from "
            f"{estimated['from_deg']:.0f} estimated ({estimated['source']})")
