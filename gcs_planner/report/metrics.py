"""Flight report (thesis chapter 4): metrics from arrays, plus thin writers.

`flight_metrics` is pure. `write_report` writes DIR/report.json and DIR/flight.csv;
`read_flight_csv` reads the CSV back. `candidates_table` formats the candidates flown in
turn: each route's length, climb and planned time against its flown traverse time.

Frames: positions and velocities are map-frame ENU metres (x east, y north, z up); the CSV's
`yaw_deg` is the map-frame yaw, counter-clockwise from east (MAVLink's heading is
`90 - yaw_deg`).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..core.energy import PowerModel
from ..core.geometry import arc_length, closest_point_on_polyline, point_at
from ..errors import GcsPlannerError
from ..geo import Home, map_to_global

if TYPE_CHECKING:
    from ..plan.pipeline import Candidate
    from .wind import WindObservations

__all__ = [
    "CANDIDATE_ORDER",
    "FLIGHT_CSV_COLUMNS",
    "THESIS_TIMES_S",
    "FlightReport",
    "FlightSamples",
    "PlanSegment",
    "battery_or_model_energy_wh",
    "candidates_table",
    "energy_entry",
    "energy_wh_from_battery",
    "flight_metrics",
    "read_flight_csv",
    "segmented_flight_metrics",
    "write_report",
]

FLIGHT_CSV_COLUMNS = ("t_s", "x", "y", "z", "vx", "vy", "vz", "yaw_deg", "mode", "cross_track_m",
                      "cmd_vx", "cmd_vy", "cmd_vz", "lat_deg", "lon_deg", "alt_amsl_m",
                      "time_unix_s", "wind_east_m_s", "wind_north_m_s")
"""cmd_v*: the velocity setpoint sent from that position (offboard; empty where none was);
lat_deg, lon_deg, alt_amsl_m: the position on Earth (WGS84; altitude above mean sea level);
time_unix_s: the ground station's clock when the sample arrived (Unix seconds: tracks of
different agents compare instant by instant; empty where unknown); wind_east_m_s,
wind_north_m_s: the autopilot's latest wind estimate (the air's velocity; empty before its
first or without one). New columns go at the end: readers index the older ones."""
_OLDER_CSV_HEADERS = (FLIGHT_CSV_COLUMNS[:-2], FLIGHT_CSV_COLUMNS[:-3])
"""Headers of files written before the wind columns, and before time_unix_s."""
CANDIDATE_ORDER = ("mutation", "evolution", "reproduction")
THESIS_TIMES_S: dict[str, dict[str, float]] = {
    "env1": {"mutation": 48.0, "evolution": 65.0, "reproduction": 53.0},
    "env2": {"mutation": 62.0, "evolution": 58.0, "reproduction": 53.0},
    "env3": {"mutation": 45.0, "evolution": 55.0, "reproduction": 49.0},
    "env4": {"mutation": 77.0, "evolution": 68.0, "reproduction": 66.0},
}
"""Traverse times the thesis reports in its controller (section 4.3.1), seconds."""


@dataclass(frozen=True)
class FlightReport:
    """What one flight achieved. JSON keys are the field names (report.json)."""

    reached_goal: bool
    collisions: int
    traverse_time_s: float
    """From the first sample to the first one within tolerance of the goal (else the last)."""
    flown_length_m: float
    """Length of the flown track over the traverse."""
    planned_length_m: float
    max_cross_track_m: float
    """Largest distance from the vehicle to the closest point of the planned path."""
    rms_cross_track_m: float
    """Root mean square of that distance over the traverse's position samples."""
    energy_wh: float | None
    """Electrical energy used (None: unknown)."""
    goal_error_m: float
    """Closest the vehicle came to the goal."""
    mean_speed_m_s: float
    samples: int
    planned_duration_s: float | None = None
    """Duration of the time-parameterised plan, when known."""
    time_ratio: float | None = None
    """traverse_time_s / planned_duration_s (the offboard target is <= 1.15)."""
    traverse_samples: int = 0
    """The first this many samples are the traverse (the rest: the landing at the goal); every
    figure above and the flight figure's statistics cover these."""
    energy_source: str | None = None
    """"battery" (the vehicle's own count or V x I), "model" (its battery data were missing or
    implausible: core.energy.PowerModel over the recorded velocities), None."""
    objective: str | None = None
    """The plan's planner.objective (length, time or energy), when known."""
    min_clearance_m: float | None = None
    """Least distance from the flown traverse to matter on the map's grid (as the plan's
    min_clearance_m: HeightMap.distance on a dense resampling); None: not measured."""
    source_clearance_m: float | None = None
    """On a real map: the same against the survey itself (maps.clearance: footprints, lidar
    points, raster pixels at their own resolution); None: a picture map, or not measurable."""
    segments: tuple[dict, ...] = ()
    """After a `goto` replanned mid-flight: each plan flown, judged against itself (its
    samples, time, planned and flown length, cross-track, goal); the figures above are then
    their sums (times, lengths), maxima and pooled RMS. Empty for a flight of one plan."""
    link_outages: tuple[dict, ...] = ()
    """Each loss of the vehicle's link in flight: start_s, detected_after_s, duration_s,
    mode_after, action (flight.context.LinkOutage)."""
    landing: dict | None = None
    """The final landing, judged apart from the plans (whose figures above stop where it
    began): first_sample, from [x, y, z], touchdown [x, y, z], drift_m (the largest horizontal
    distance from where it began)."""
    flight: dict | None = None
    """What was flown: mission, mission_file, mode, autopilot (the link URL or "built-in
    SITL"), flavor, backend, ending (goal, abort, interrupted), started_utc, tool_version."""
    wind: dict | None = None
    """The wind planned beside the autopilot's estimate (report.wind.wind_entry): planned
    (speed_m_s, from_deg, profile; None: calm), estimated (source message, samples,
    mean_speed_m_s, max_speed_m_s, from_deg; None: no estimate) and estimate_missing (why)."""
    energy: dict | None = None
    """Each energy figure with its source (energy_entry): flight (energy_wh), traverse (the
    power model over the flown traverse) and plan (the power model over the plan)."""

    def to_json_dict(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class FlightSamples:
    """One row per position update, M rows: the content of flight.csv."""

    t_s: np.ndarray
    """(M,) vehicle time, s."""
    position: np.ndarray
    """(M, 3) map-frame ENU position, m."""
    velocity: np.ndarray
    """(M, 3) map-frame ENU velocity, m/s."""
    yaw_rad: np.ndarray
    """(M,) map-frame yaw, counter-clockwise from east."""
    mode: Sequence[str]
    """(M,) flight mode name at each sample."""
    cross_track_m: np.ndarray
    """(M,) distance to the closest point of the planned path."""
    command: np.ndarray | None = None
    """(M, 3) map-frame ENU velocity setpoint sent from each sample, NaN where none was (the
    follower's command in offboard; None: no commands recorded)."""
    time_unix_s: np.ndarray | None = None
    """(M,) the ground station's clock when each sample arrived, Unix seconds (on a virtual
    loop: the run's start plus its virtual time); None: unknown."""

    def __post_init__(self) -> None:
        count = len(self.t_s)
        shapes = {
            "position": (np.shape(self.position), (count, 3)),
            "velocity": (np.shape(self.velocity), (count, 3)),
            "yaw_rad": (np.shape(self.yaw_rad), (count,)),
            "mode": ((len(self.mode),), (count,)),
            "cross_track_m": (np.shape(self.cross_track_m), (count,)),
            "command": (np.shape(self.command) if self.command is not None else (count, 3),
                        (count, 3)),
            "time_unix_s": (np.shape(self.time_unix_s) if self.time_unix_s is not None
                            else (count,), (count,)),
        }
        for name, (shape, expected) in shapes.items():
            if tuple(shape) != expected:
                raise ValueError(f"FlightSamples.{name} has shape {shape}, expected {expected}")


def energy_wh_from_battery(t_s: np.ndarray, voltage_v: np.ndarray, current_a: np.ndarray) -> float:
    """Energy (Wh) from battery voltage and current samples: trapezoid integral of V * I.

    (When the vehicle reports BATTERY_STATUS.energy_consumed, in hJ, use
    (last - first) / 36 instead.)
    """
    t = np.asarray(t_s, dtype=np.float64)
    power = np.asarray(voltage_v, dtype=np.float64) * np.asarray(current_a, dtype=np.float64)
    if t.shape != power.shape:
        raise ValueError("battery samples must have one time per voltage and current")
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)) / 3600.0)


def battery_or_model_energy_wh(battery_j: float, samples: FlightSamples,
                               air_velocity: np.ndarray | None = None) -> tuple[float, str]:
    """The energy the vehicle's battery data give, or, when they are missing or implausible
    (not positive: PX4's SIH reports a negative energy), the power model's over the samples
    (on `air_velocity`, the samples' velocities less the wind, if given; else the ground
    velocities); with the source: "battery" or "model"."""
    if math.isfinite(battery_j) and battery_j > 0.0:
        return battery_j / 3600.0, "battery"
    velocity = samples.velocity if air_velocity is None else air_velocity
    return PowerModel().energy_j(samples.t_s, velocity) / 3600.0, "model"


def energy_entry(flight_wh: float, flight_source: str, traverse_wh: float, air: str,
                 plan_wh: float, plan_air: str) -> dict:
    """report.json's `energy`: each figure (Wh) with its source, "battery" (the vehicle's
    own count or V x I) or "model" (core.energy.PowerModel), and for the model's the wind its
    airspeed was taken in (air: "WIND estimate", "WIND_COV estimate", "planned wind", "calm").
    flight: energy_wh (the battery's, else the model over every recorded sample); traverse:
    the model over the flown traverse; plan: the model over the plan at its speed limits in
    its wind (core.objective.path_energy_j)."""
    def model(wh: float, wind: str) -> dict:
        return {"wh": round(wh, 4), "source": "model", "air": wind}

    flight = ({"wh": round(flight_wh, 4), "source": "battery"} if flight_source == "battery"
              else model(flight_wh, air))
    return {"flight": flight, "traverse": model(traverse_wh, air), "plan": model(plan_wh, plan_air)}


def flight_metrics(
    t_s: np.ndarray,
    flown: np.ndarray,
    planned: np.ndarray,
    *,
    goal: Sequence[float],
    goal_tolerance_m: float,
    collisions: int = 0,
    energy_wh: float | None = None,
    energy_source: str | None = None,
    battery: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    planned_duration_s: float | None = None,
    objective: str | None = None,
) -> FlightReport:
    """Metrics of one flight from its position samples (the path-following phase).

    t_s (M,) and flown (M, 3) are the vehicle's samples, planned (N, 3) the path it was
    given. The traverse ends at the first sample within goal_tolerance_m of the goal (or at
    the last sample if none is): time, flown length and cross-track statistics cover the
    traverse. Energy is `energy_wh` if given, else integrated from `battery` =
    (t_s, voltage_v, current_a), else None.
    """
    t = np.asarray(t_s, dtype=np.float64)
    flown = np.asarray(flown, dtype=np.float64)
    planned = np.asarray(planned, dtype=np.float64)
    if t.ndim != 1 or len(t) == 0 or flown.shape != (len(t), 3):
        raise ValueError(f"need M >= 1 samples: t_s (M,) and flown (M, 3), got {t.shape}, "
                         f"{flown.shape}")
    goal_distance = np.linalg.norm(flown - np.asarray(goal, dtype=np.float64), axis=1)
    arrived = np.flatnonzero(goal_distance <= goal_tolerance_m)
    end = int(arrived[0]) if len(arrived) else len(t) - 1
    traverse = flown[: end + 1]
    traverse_time = float(t[end] - t[0])
    flown_length = float(arc_length(traverse)[-1])
    cross_track = closest_point_on_polyline(planned, traverse).distance_m
    if energy_wh is None and battery is not None:
        energy_wh, energy_source = energy_wh_from_battery(*battery), "battery"
    ratio = None  # only for a goal reached: a flight cut short took no comparable time
    if len(arrived) and planned_duration_s is not None and planned_duration_s > 0:
        ratio = traverse_time / planned_duration_s
    return FlightReport(
        reached_goal=bool(len(arrived)),
        collisions=int(collisions),
        traverse_time_s=traverse_time,
        flown_length_m=flown_length,
        planned_length_m=float(arc_length(planned)[-1]),
        max_cross_track_m=float(cross_track.max()),
        rms_cross_track_m=float(np.sqrt(np.mean(cross_track**2))),
        energy_wh=None if energy_wh is None else float(energy_wh),
        goal_error_m=float(goal_distance.min()),
        mean_speed_m_s=flown_length / traverse_time if traverse_time > 0 else 0.0,
        samples=int(len(t)),
        planned_duration_s=None if planned_duration_s is None else float(planned_duration_s),
        time_ratio=ratio,
        traverse_samples=end + 1,
        energy_source=None if energy_wh is None else energy_source,
        objective=objective,
    )


@dataclass(frozen=True, eq=False)
class PlanSegment:
    """One plan of a flight: followed from sample `first_sample` until the next segment's
    first sample (a `goto` replanned there) or the end."""

    first_sample: int
    planned: np.ndarray
    """(N, 3) the plan's waypoints."""
    goal: Sequence[float]
    planned_duration_s: float | None = None
    planned_t_s: np.ndarray | None = None
    """(N,) the plan's time at each waypoint, when known: an interrupted segment is judged
    against the time planned to where the vehicle left it."""
    purpose: str = "traverse"
    """traverse (to the mission's goal or a goto's), or return (an abort's, to the start):
    a flight that ends on a return did not reach its goal."""
    reason: str = "start"
    """Why this plan was flown: start, "zone crane-3", "clear_zone crane-3", goto, abort."""
    at_s: float | None = None
    """Vehicle time the plan took over (None: the first)."""
    latency_s: float | None = None
    """Wall seconds from the command's arrival to the plan's first setpoint (in motion)."""
    extra_m: float | None = None
    """How much longer the path is than the rest of the one it replaced."""

    @classmethod
    def of(cls, first_sample: int, plan, goal: Iterable[float], purpose: str = "traverse",
           reason: str = "start", at_s: float | None = None, latency_s: float | None = None,
           extra_m: float | None = None) -> PlanSegment:
        """The segment of a PlanResult followed from first_sample towards goal."""
        timed = plan.timed
        t_s = timed.t_s if len(timed.t_s) == len(plan.waypoints) else None
        return cls(first_sample, plan.waypoints, tuple(goal), timed.duration_s, t_s, purpose,
                   reason, at_s, latency_s, extra_m)


def segmented_flight_metrics(
    t_s: np.ndarray,
    flown: np.ndarray,
    segments: Sequence[PlanSegment],
    *,
    goal_tolerance_m: float,
    collisions: int = 0,
    energy_wh: float | None = None,
    energy_source: str | None = None,
    objective: str | None = None,
) -> tuple[FlightReport, np.ndarray]:
    """flight_metrics of a flight of several plans (a `goto` replanned mid-flight): each
    segment against its own plan and goal; an interrupted one against its plan up to where
    the vehicle left it (the closest plan point to its last sample). The whole: time, flown
    and planned length and planned duration summed, cross-track max and pooled RMS, the goal
    that of the last plan. Also returns each sample's cross-track to its own segment's plan.
    One segment: flight_metrics itself."""
    t = np.asarray(t_s, dtype=np.float64)
    flown = np.asarray(flown, dtype=np.float64)
    ends = [s.first_sample - 1 for s in segments[1:]] + [len(t) - 1]  # last sample of each
    parts: list[FlightReport] = []
    cross = np.zeros(len(t))
    summary: list[dict] = []
    for k, (segment, end) in enumerate(zip(segments, ends, strict=True)):
        begin = min(segment.first_sample, len(t) - 1)
        end = max(min(end, len(t) - 1), begin)
        last = k == len(segments) - 1
        planned = np.asarray(segment.planned, dtype=np.float64)
        duration = segment.planned_duration_s
        if not last:  # interrupted: the plan up to where the vehicle left it
            left = closest_point_on_polyline(planned, flown[end]).s_m[0]
            s = arc_length(planned)
            cut = int(np.searchsorted(s, left))
            planned = np.vstack([planned[:cut], point_at(planned, s, left)])
            if segment.planned_t_s is not None:
                duration = float(np.interp(left, s, segment.planned_t_s))
        part = flight_metrics(t[begin:end + 1], flown[begin:end + 1], planned,
                              goal=segment.goal, goal_tolerance_m=goal_tolerance_m,
                              planned_duration_s=duration)
        cross[begin:end + 1] = closest_point_on_polyline(planned, flown[begin:end + 1]).distance_m
        parts.append(part)
        summary.append({"first_sample": begin, "goal": [round(float(v), 3) for v in segment.goal],
                        "purpose": segment.purpose, "interrupted": not last,
                        "reason": segment.reason,
                        "at_s": None if segment.at_s is None else round(segment.at_s, 3),
                        "latency_s": None if segment.latency_s is None
                        else round(segment.latency_s, 4),
                        "extra_m": None if segment.extra_m is None else round(segment.extra_m, 2),
                        **{key: part.to_json_dict()[key] for key in (
                            "reached_goal", "traverse_time_s", "planned_duration_s",
                            "flown_length_m", "planned_length_m", "max_cross_track_m",
                            "rms_cross_track_m", "traverse_samples")}})
    whole = flight_metrics(t, flown, segments[-1].planned, goal=segments[-1].goal,
                           goal_tolerance_m=goal_tolerance_m, collisions=collisions,
                           energy_wh=energy_wh, energy_source=energy_source,
                           planned_duration_s=segments[-1].planned_duration_s,
                           objective=objective)
    if len(segments) == 1:
        return whole, cross
    final = parts[-1]
    reached = final.reached_goal and segments[-1].purpose != "return"
    traverse = [p.traverse_samples for p in parts]
    time_s = sum(p.traverse_time_s for p in parts)
    planned_s = sum(p.planned_duration_s or 0.0 for p in parts)
    sq = sum(p.rms_cross_track_m ** 2 * n for p, n in zip(parts, traverse, strict=True))
    flown_m = sum(p.flown_length_m for p in parts)
    report = FlightReport(
        reached_goal=reached, collisions=int(collisions), traverse_time_s=time_s,
        flown_length_m=flown_m,
        planned_length_m=sum(p.planned_length_m for p in parts),
        max_cross_track_m=max(p.max_cross_track_m for p in parts),
        rms_cross_track_m=math.sqrt(sq / max(sum(traverse), 1)),
        energy_wh=whole.energy_wh, goal_error_m=final.goal_error_m,
        mean_speed_m_s=flown_m / time_s if time_s > 0 else 0.0, samples=int(len(t)),
        planned_duration_s=planned_s or None,
        time_ratio=time_s / planned_s if planned_s > 0 and reached else None,
        traverse_samples=segments[-1].first_sample + final.traverse_samples,
        energy_source=whole.energy_source, objective=objective, segments=tuple(summary))
    return report, cross


def landing_metrics(flown: np.ndarray, first_sample: int) -> dict:
    """The landing from `first_sample` to the last sample: where it began and touched down,
    and how far it drifted sideways."""
    part = np.asarray(flown, dtype=np.float64)[first_sample:]
    drift = np.linalg.norm(part[:, :2] - part[0, :2], axis=1)
    return {"first_sample": int(first_sample),
            "from": [round(float(v), 3) for v in part[0]],
            "touchdown": [round(float(v), 3) for v in part[-1]],
            "drift_m": round(float(drift.max()), 3)}


def write_report(directory: str | Path, report: FlightReport, samples: FlightSamples,
                 home: Home, wind: WindObservations | None = None) -> Path:
    """Write DIR/report.json and DIR/flight.csv (creating DIR); returns DIR. `home` anchors
    the map frame (geo.py): the CSV's lat/lon/AMSL columns; `wind` the autopilot's estimates
    (the wind columns; empty without)."""
    directory = Path(directory)
    lat, lon, alt = map_to_global(np.asarray(samples.position, dtype=np.float64).reshape(-1, 3),
                                  home)
    estimate = (wind.latest_at(samples.t_s) if wind is not None
                else np.full((len(samples.t_s), 2), np.nan))
    try:
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "report.json").write_text(json.dumps(report.to_json_dict(), indent=2) + "\n")
        with open(directory / "flight.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(FLIGHT_CSV_COLUMNS)
            yaw_deg = np.degrees(np.asarray(samples.yaw_rad, dtype=np.float64))
            command = (samples.command if samples.command is not None
                       else np.full((len(samples.t_s), 3), np.nan))
            unix_s = (samples.time_unix_s if samples.time_unix_s is not None
                      else np.full(len(samples.t_s), np.nan))
            for k in range(len(samples.t_s)):
                writer.writerow([
                    f"{samples.t_s[k]:.3f}",
                    *(f"{v:.3f}" for v in samples.position[k]),
                    *(f"{v:.3f}" for v in samples.velocity[k]),
                    f"{yaw_deg[k]:.2f}",
                    samples.mode[k],
                    f"{samples.cross_track_m[k]:.3f}",
                    *("" if math.isnan(v) else f"{v:.3f}" for v in command[k]),
                    f"{lat[k]:.8f}", f"{lon[k]:.8f}", f"{alt[k] + home.alt_m:.3f}",
                    "" if math.isnan(unix_s[k]) else f"{unix_s[k]:.3f}",
                    *("" if math.isnan(v) else f"{v:.3f}" for v in estimate[k]),
                ])
    except OSError as exc:
        raise GcsPlannerError(f"cannot write report to {directory}: {exc.strerror}") from None
    return directory


def read_flight_csv(path: str | Path) -> FlightSamples:
    """Read a flight.csv written by write_report."""
    path = Path(path)
    try:
        with open(path, newline="") as handle:
            rows = list(csv.reader(handle))
    except OSError as exc:
        raise GcsPlannerError(f"cannot read {path}: {exc.strerror}") from None
    # Older files lack the columns added since (at the end).
    if not rows or tuple(rows[0]) not in (FLIGHT_CSV_COLUMNS, *_OLDER_CSV_HEADERS):
        raise GcsPlannerError(f"{path}: not a flight.csv (header {rows[0] if rows else 'missing'})")
    body = rows[1:]
    dated = "time_unix_s" in rows[0]
    try:
        numbers = np.array([[float(r[i]) for i in (0, 1, 2, 3, 4, 5, 6, 7, 9)]
                            + [float(r[i] or "nan") for i in (10, 11, 12)]
                            + [float(r[16] or "nan") if dated else math.nan] for r in body],
                           dtype=np.float64).reshape(-1, 13)
    except (ValueError, IndexError):
        raise GcsPlannerError(f"{path}: malformed row") from None
    return FlightSamples(
        t_s=numbers[:, 0],
        position=numbers[:, 1:4],
        velocity=numbers[:, 4:7],
        yaw_rad=np.radians(numbers[:, 7]),
        mode=[r[8] for r in body],
        cross_track_m=numbers[:, 8],
        command=numbers[:, 9:12],
        time_unix_s=numbers[:, 12] if dated else None,
    )


def candidates_table(
    rows: Iterable[tuple[str, Candidate, FlightReport]],
    reference: Mapping[str, Mapping[str, float]] | None = None,
) -> str:
    """One line per flown candidate: its route's length, climb and planned flight time (the
    speed profile's), and the traverse time flown. A time marked * did not reach the goal.

    rows: (environment, candidate, report). With `reference` (e.g. THESIS_TIMES_S) a note per
    environment gives the thesis's times per GA operator (its candidates were one per
    operator, ours are the best route of each homotopy class, so they are not matched cell
    by cell).
    """
    header = ["environment", "candidate", "origin", "length_m", "climb_m", "planned_s",
              "flown_s"]
    table = [header]
    missed = False
    environments: list[str] = []
    for environment, candidate, report in rows:
        flown = f"{report.traverse_time_s:.1f}" + ("" if report.reached_goal else "*")
        missed |= not report.reached_goal
        table.append([environment, candidate.name, candidate.origin, f"{candidate.length_m:.1f}",
                      f"{candidate.climb_m:.1f}", f"{candidate.duration_s:.1f}", flown])
        if environment not in environments:
            environments.append(environment)
    widths = [max(len(row[i]) for row in table) for i in range(len(header))]
    lines = ["  ".join(cell.ljust(w) if i < 3 else cell.rjust(w)
                       for i, (cell, w) in enumerate(zip(row, widths, strict=True)))
             for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    notes = []
    if missed:
        notes.append("* goal not reached")
    for environment in environments:
        known = (reference or {}).get(environment)
        if known:
            names = [c for c in CANDIDATE_ORDER if c in known]
            notes.append(f"thesis, {environment} ({' / '.join(names)}): "
                         + " / ".join(f"{known[c]:g}" for c in names) + " s")
    return "\n".join([*lines, *notes]) + "\n"
