"""What a flight comes to: its record (samples, collisions, energy), the report judged against
each plan flown, the report files and figure; also for a flight that failed part way (the
post-mortem)."""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.energy import PowerModel
from ..core.objective import path_energy_j
from ..errors import FlightError, GcsPlannerError
from ..plan.pipeline import PlanResult, measure_clearance
from ..plan.place import measure_source_clearance
from ..plan.world import ground_z
from ..report.metrics import (
    FlightReport,
    FlightSamples,
    PlanSegment,
    battery_or_model_energy_wh,
    energy_entry,
    landing_metrics,
    segmented_flight_metrics,
    write_report,
)
from ..report.wind import WindObservations, air_velocity, wind_entry
from .backend import VehicleBackend
from .context import FlightContext
from .recorder import FlightRecord


@dataclass
class FlightOutcome:
    plan: PlanResult
    report: FlightReport
    samples: FlightSamples
    flavor: str
    mode: str
    aborted: bool = False


def flight_record(ctx: FlightContext, backend: VehicleBackend) -> FlightRecord:
    return FlightRecord(ctx.recorder.samples(ctx.require_plan().waypoints),
                        backend.state.collisions, backend.energy_used_j(), backend.flavor,
                        backend.wind_observations())


def planned_energy_wh(ctx: FlightContext, waypoints: np.ndarray) -> float:
    """The power model's energy over a plan at the vehicle's speed limits (as flown: within
    the autopilot's) in the plan's wind."""
    v = ctx.mission.vehicle
    return path_energy_j(waypoints, v.max_speed_m_s, v.max_climb_m_s, v.max_descent_m_s,
                         max_airspeed_m_s=v.max_airspeed_m_s,
                         wind=ctx.require_plan().wind) / 3600.0


def flight_facts(ctx: FlightContext, record: FlightRecord) -> dict[str, str]:
    """What was flown, for the report: mission, mode, autopilot (where `fly` connected) and its
    flavor, backend, ending, when, by which version."""
    from .. import __version__

    mission = ctx.mission
    ending = ("interrupted" if ctx.interrupted else "abort" if ctx.aborted else "goal")
    autopilot = ctx.options.connect or mission.link.url or "built-in SITL"
    return {"mission": mission.name, "mission_file": str(mission.source), "mode": mission.link.mode,
            "autopilot": autopilot, "flavor": record.flavor, "backend": mission.link.backend,
            "ending": ending,
            "started_utc": ctx.started_utc, "tool_version": __version__}


def track_clearances(ctx: FlightContext,
                     track: np.ndarray) -> tuple[float | None, float | None]:
    """The flown traverse's least distance to matter, as the plan's is measured: on the grid
    and, on a real map, against the source itself (None: not measured)."""
    if len(track) == 0:
        return None, None
    world = ctx.world
    on_grid = measure_clearance(world, track)
    if world.place is None:
        return on_grid, None
    try:
        return on_grid, measure_source_clearance(world.place, track, ctx.mission.source)
    except GcsPlannerError as exc:  # the survey file moved or changed since planning
        ctx.say(f"the flown track's clearance against the source was not measured: {exc}")
        return on_grid, None


def report_failed_flight(ctx: FlightContext, record: FlightRecord) -> None:
    """Still write the report of what was flown, when something was (for the post-mortem)."""
    if ctx.plan is None or not len(record.samples.t_s) or ctx.options.report_dir is None:
        return
    with contextlib.suppress(Exception):  # the flight's own error is the one to report
        finish(ctx, record)
        ctx.say(f"report of the failed flight: {ctx.options.report_dir}")


def finish(ctx: FlightContext, record: FlightRecord) -> FlightOutcome:
    plan, mission = ctx.require_plan(), ctx.mission
    samples = record.samples
    if len(samples.t_s) == 0:
        raise FlightError("no position samples were recorded during the flight")
    # The estimates of the recorded flight (the path following and the landing).
    observed = (record.wind or WindObservations(record.flavor, None)).within(
        float(samples.t_s[0]), float(samples.t_s[-1]))
    air, air_source = air_velocity(samples.t_s, samples.position, samples.velocity, plan.wind,
                                   observed)
    energy_wh, source = battery_or_model_energy_wh(record.energy_j, samples, air)
    if source == "model":
        ctx.say(f"the vehicle's battery data are implausible ({record.energy_j / 3600:.2f}"
                " Wh): energy from the power model")
    segments = ctx.segments or [PlanSegment.of(0, plan, ctx.goal)]
    def judge(count: int) -> tuple[FlightReport, np.ndarray]:
        return segmented_flight_metrics(
            samples.t_s[:count], samples.position[:count], segments,
            goal_tolerance_m=mission.controller.goal_tolerance_m,
            collisions=record.collisions, energy_wh=energy_wh, energy_source=source,
            objective=plan.objective)

    # The plans are judged up to the goal, or, not reached, up to the final landing; the
    # landing on its own (a descent judged against a plan's track is not a cross-track).
    total = len(samples.t_s)
    report, cross_track = judge(total)
    landing_from = report.traverse_samples if report.reached_goal else ctx.landing_from
    if not report.reached_goal and landing_from is not None and \
            segments[-1].first_sample < landing_from < total:
        report, cross_track = judge(landing_from)
        cross_track = np.concatenate([cross_track, np.full(total - landing_from, np.nan)])
    if landing_from is not None and 0 < landing_from < total:
        report = dataclasses.replace(report, landing=landing_metrics(samples.position,
                                                                     landing_from))
    grid_clearance, source_clearance = track_clearances(
        ctx, samples.position[:report.traverse_samples])
    traverse = report.traverse_samples
    first_plan = np.asarray(segments[0].planned, dtype=np.float64)
    energy = energy_entry(energy_wh, source,
                          PowerModel().energy_j(samples.t_s[:traverse], air[:traverse]) / 3600.0,
                          air_source, planned_energy_wh(ctx, first_plan),
                          "calm" if plan.wind.calm else "planned wind")
    report = dataclasses.replace(report, flight=flight_facts(ctx, record),
                                 min_clearance_m=grid_clearance,
                                 source_clearance_m=source_clearance,
                                 wind=wind_entry(plan.wind, observed, samples.position[:, 2]),
                                 energy=energy)
    samples = dataclasses.replace(samples, cross_track_m=cross_track)
    if ctx.outages:
        report = dataclasses.replace(
            report, link_outages=tuple(o.to_json_dict() for o in ctx.outages))
        ctx.say("link outages: " + "; ".join(
            f"t={o.start_s:.1f} s for "
            f"{'ever' if o.duration_s is None else f'{o.duration_s:.1f} s'}: {o.action}"
            for o in ctx.outages))
    if ctx.options.report_dir is not None:
        write_report(ctx.options.report_dir, report, samples, ctx.mission.home, observed)
        from ..report.plots.flight import plot_flight  # matplotlib: only when a report is due

        # The zones the flight ended with: a zone or clear_zone in flight replaced ctx.world.
        world = ctx.world
        plot_flight(Path(ctx.options.report_dir) / "flight.png", samples, plan.waypoints,
                    report, height_map=world.bare_height_map,
                    title=f"{mission.name}: {mission.link.mode} flight", zones=world.zones,
                    segments=ctx.segments, ground=ground_z(world))
    ctx.status("done", 1.0)
    return FlightOutcome(plan, report, samples, record.flavor, mission.link.mode, ctx.aborted)
