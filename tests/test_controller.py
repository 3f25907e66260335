"""Path follower: the law's pieces one by one, then closed loop on the SITL stub's vehicle.

The closed-loop runs integrate sitl_stub.vehicle (first-order velocity lag tau 0.3 s,
acceleration, speed and yaw-rate limits, set to the mission's vehicle limits) at 100 Hz, as
the stub does, while the follower is called at irregular intervals (10-40 ms) with repeated
and out-of-order samples mixed in, like telemetry over a lossy link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
import pytest
from scipy.signal import savgol_filter

from gcs_planner.core.controller import FollowerSettings, PathFollower, VelocityCommand
from gcs_planner.core.geometry import (
    arc_length,
    closest_point_on_polyline,
    resample_polyline,
    vertex_tangents,
)
from gcs_planner.core.timing import time_parameterize
from gcs_planner.mission.model import Mission, VehicleSettings
from gcs_planner.plan.world import follower_settings
from sitl_stub import vehicle as stub

MISSION = Mission(map={"image": "unused.png"}, start=(0, 0, 5), goal=(9, 9, 5))  # defaults
VEHICLE = MISSION.vehicle
SETTINGS = follower_settings(MISSION)
LIMITS = SETTINGS.limits


# -- speed profiles and paths -------------------------------------------------------------


def trapezoid_profile(points: np.ndarray, vehicle: VehicleSettings = VEHICLE) -> np.ndarray:
    """Rest-to-rest profile: speed, climb/descent and lateral-acceleration ceilings, then a
    forward (accelerate) and backward (brake) pass. Lateral and tangential accelerations
    each get max_accel / sqrt(2), so their sum never needs more than max_accel."""
    ds = np.diff(arc_length(points))
    accel = vehicle.max_accel_m_s2 / math.sqrt(2)
    unit = np.diff(points, axis=0) / ds[:, None]
    kappa = np.zeros(len(points))
    kappa[1:-1] = np.arccos(np.clip((unit[1:] * unit[:-1]).sum(1), -1, 1)) / (
        0.5 * (ds[1:] + ds[:-1]))
    tangent = vertex_tangents(points)
    horizontal = np.hypot(tangent[:, 0], tangent[:, 1])
    up = tangent[:, 2]
    with np.errstate(divide="ignore"):
        v = np.minimum.reduce([
            np.sqrt(accel / np.maximum(kappa, 1e-12)),
            vehicle.max_speed_m_s / np.maximum(horizontal, 1e-12),
            np.where(up > 0, vehicle.max_climb_m_s / np.maximum(up, 1e-12), np.inf),
            np.where(up < 0, vehicle.max_descent_m_s / np.maximum(-up, 1e-12), np.inf),
        ])
    v[0] = v[-1] = 0.0
    for i in range(1, len(v)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * accel * ds[i - 1]))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * accel * ds[i]))
    return v


def planner_like_path(seed: int) -> np.ndarray:
    """Random 3D via-points (turns up to 75 deg, climbs and descents), resampled at 1 m and
    Savitzky-Golay smoothed with the ends pinned, as the planner's output looks."""
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.uniform(-1.3, 1.3, 8))
    leg = rng.uniform(15, 40, 8)
    steps = np.column_stack([leg * np.cos(heading), leg * np.sin(heading), rng.uniform(-6, 6, 8)])
    via = np.vstack([[0, 0, 30], np.cumsum(steps, axis=0) + [0, 0, 30]])
    raw = resample_polyline(via, 1.0)
    smooth = savgol_filter(raw, 15, 3, axis=0)
    smooth[0], smooth[-1] = raw[0], raw[-1]
    return resample_polyline(smooth, 1.0)


def _helix() -> np.ndarray:
    turn = np.linspace(0, 4 * np.pi, 400)
    return resample_polyline(np.column_stack([10 * np.cos(turn), 10 * np.sin(turn), 5 + 2 * turn]),
                             1.0)


PATHS = {
    "straight": resample_polyline(np.array([[0, 0, 10], [60, 30, 18.0]]), 1.0),
    "L-turn": resample_polyline(np.array([[0, 0, 10], [40, 0, 10], [40, 40, 10.0]]), 1.0),
    "helix": _helix(),
    "planner-like": planner_like_path(3),
    "planner-like-2": planner_like_path(11),
}


def _profile(points: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    if source == "trapezoid":
        return points, trapezoid_profile(points)
    timed = time_parameterize(points, VEHICLE.max_speed_m_s, VEHICLE.max_climb_m_s,
                              VEHICLE.max_descent_m_s, VEHICLE.max_accel_m_s2)
    return timed.points, timed.speed_m_s


# -- the loop, closed on the stub's vehicle model ------------------------------------------


@dataclass
class Flight:
    done: bool
    traverse_time_s: float
    duration_s: float
    max_cross_track_m: float
    goal_error_m: float
    final_yaw_error_rad: float

    @property
    def time_ratio(self) -> float:
        return self.traverse_time_s / self.duration_s


VEHICLE_PARAMS = stub.with_limits(
    stub.VehicleParams(),
    max_speed_m_s=VEHICLE.max_speed_m_s,
    max_climb_m_s=VEHICLE.max_climb_m_s,
    max_descent_m_s=VEHICLE.max_descent_m_s,
    max_accel_m_s2=VEHICLE.max_accel_m_s2,
    max_yaw_rate_rad_s=LIMITS.max_yaw_rate_rad_s,
)


def _stub_command(command: VelocityCommand, frame: str, yaw_rad: float) -> stub.Command:
    """The setpoint as the autopilot applies it: a body velocity is rotated by J(psi) with
    the heading at the time it arrives."""
    if frame == "body":
        velocity = stub.body_to_enu(command.forward_m_s, command.left_m_s, command.up_m_s,
                                    yaw_rad)
    else:
        velocity = (command.east_m_s, command.north_m_s, command.up_m_s)
    return stub.Command(velocity_enu=tuple(float(v) for v in velocity),
                        yaw_rate_rad_s=command.yaw_rate_rad_s)


def fly(points: np.ndarray, speed: np.ndarray, settings: FollowerSettings = SETTINGS, *,
        frame: str = "body", seed: int = 0, start_offset=(0.0, 0.0, 0.0),
        params: stub.VehicleParams = VEHICLE_PARAMS, disturbed: bool = True,
        wind: stub.WindModel | None = None) -> Flight:
    """Fly the follower on the stub's vehicle until done (or 3x the plan's duration + 20 s).

    With wind, the vehicle starts as after a hover: its autopilot has learnt the mean wind.
    """
    rng = np.random.default_rng(seed)
    follower = PathFollower(points, speed, settings)
    state = stub.VehicleState(position_enu=points[0] + np.asarray(start_offset), yaw_rad=0.3,
                              on_ground=False)
    if wind is not None:
        state.wind_estimate_enu = np.array(wind.mean_enu, dtype=float)
    physics_dt = 0.01
    t, next_update = 0.0, 0.0
    history: list[tuple[float, np.ndarray, float]] = []
    flown = []
    command = follower.update(0.0, state.position_enu, state.yaw_rad)
    setpoint = _stub_command(command, frame, state.yaw_rad)
    while t < 3 * follower.duration_s + 20 and not command.done:
        if t >= next_update:
            sample = (t, state.position_enu.copy(), state.yaw_rad)
            history.append(sample)
            flown.append(sample[1])
            command = follower.update(*sample)
            if disturbed and rng.random() < 0.1:  # duplicated message
                assert follower.update(*sample) == command
            if disturbed and rng.random() < 0.05 and len(history) > 3:  # late, reordered one
                assert follower.update(*history[-3]) == command
            setpoint = _stub_command(command, frame, state.yaw_rad)
            next_update = t + rng.uniform(0.010, 0.040)
        gust = None if wind is None else wind.sample(physics_dt)
        state = stub.step(state, setpoint, physics_dt, params, gust, ground_z=-math.inf)
        t += physics_dt
    cross_track = closest_point_on_polyline(points, np.array(flown)).distance_m
    tangent = points[-1] - points[-2]
    return Flight(
        done=command.done,
        traverse_time_s=t,
        duration_s=follower.duration_s,
        max_cross_track_m=float(cross_track.max()),
        goal_error_m=float(np.linalg.norm(state.position_enu - points[-1])),
        final_yaw_error_rad=abs(math.remainder(
            state.yaw_rad - math.atan2(tangent[1], tangent[0]), math.tau)),
    )


# -- closed loop ----------------------------------------------------------------------------


@pytest.mark.parametrize("source", ["trapezoid", "time_parameterize"])
@pytest.mark.parametrize("name", list(PATHS))
def test_closed_loop_meets_the_targets(name: str, source: str) -> None:
    points, speed = _profile(PATHS[name], source)
    flight = fly(points, speed, seed=len(name))
    assert flight.done
    assert flight.max_cross_track_m <= 1.0
    assert flight.time_ratio <= 1.15
    assert flight.goal_error_m <= SETTINGS.goal_tolerance_m
    assert flight.final_yaw_error_rad < math.radians(10)  # it faces along the path


@pytest.mark.parametrize("frame", ["body", "local"])
@pytest.mark.parametrize("yaw_mode", ["path", "fixed"])
def test_closed_loop_in_either_frame_and_yaw_mode(frame: str, yaw_mode: str) -> None:
    points, speed = _profile(PATHS["planner-like"], "time_parameterize")
    settings = replace(SETTINGS, yaw_mode=yaw_mode)
    flight = fly(points, speed, settings, frame=frame)
    assert flight.done and flight.max_cross_track_m <= 1.0 and flight.time_ratio <= 1.15


def test_closed_loop_in_steady_wind_with_gusts() -> None:
    points, speed = _profile(PATHS["planner-like"], "time_parameterize")
    flight = fly(points, speed, wind=stub.WindModel(mean_enu=(3.0, -2.0, 0.0), gust_m_s=0.5))
    assert flight.done and flight.max_cross_track_m <= 1.0 and flight.time_ratio <= 1.15


def test_closed_loop_from_off_the_path_joins_it_and_finishes() -> None:
    points, speed = _profile(PATHS["L-turn"], "trapezoid")
    flight = fly(points, speed, start_offset=(-2.0, 3.0, -1.5))
    assert flight.done and flight.goal_error_m <= SETTINGS.goal_tolerance_m
    assert flight.time_ratio <= 1.3


def test_lag_compensation_is_what_meets_the_targets() -> None:
    # Negative control: without the feed-forward lead the same flights are measurably worse
    # (the harness can tell), and with a strong k_rho the time target is missed.
    points, speed = _profile(PATHS["helix"], "trapezoid")
    with_lead = fly(points, speed)
    without = fly(points, speed, replace(SETTINGS, lead_s=0.0))
    assert without.time_ratio > with_lead.time_ratio + 0.05
    assert without.max_cross_track_m > 2 * with_lead.max_cross_track_m
    timid = fly(points, speed, replace(SETTINGS, lead_s=0.0, k_rho=2.0))
    assert timid.done and timid.time_ratio > 1.15


# -- the law's pieces -------------------------------------------------------------------------


def _line(length_m: float = 50.0, speed_m_s: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    points = resample_polyline(np.array([[0, 0, 10], [length_m, 0, 10]], dtype=float), 1.0)
    return points, np.full(len(points), speed_m_s)


def test_first_command_is_zero_then_it_accelerates_along_the_tangent() -> None:
    points, speed = _line()
    follower = PathFollower(points, speed, SETTINGS)
    first = follower.update(10.0, points[0], 0.0)
    assert (first.east_m_s, first.north_m_s, first.up_m_s) == (0.0, 0.0, 0.0)
    command = first
    for k in range(1, 100):
        command = follower.update(10.0 + 0.02 * k, points[0] + [0.05 * k, 0, 0], 0.0)
    assert command.east_m_s > 4.0
    assert abs(command.north_m_s) < 1e-9 and abs(command.up_m_s) < 1e-9


def test_reference_speed_is_slowed_by_the_distance_to_the_path() -> None:
    points, speed = _line(speed_m_s=5.0)
    advanced = {}
    for rho in (0.0, 2.0):
        follower = PathFollower(points, speed, SETTINGS)
        for k in range(51):  # 1 s; the vehicle moves with the reference, rho off the path
            follower.update(0.02 * k, [follower.s_ref_m, rho, 10.0], 0.0)
        advanced[rho] = follower.s_ref_m
    assert advanced[0.0] == pytest.approx(5.0, rel=1e-6)
    assert advanced[2.0] == pytest.approx(5.0 / (1 + SETTINGS.k_rho * 2.0), rel=1e-6)


def test_command_is_saturated_to_the_limits_keeping_its_direction() -> None:
    points = resample_polyline(np.array([[0, 0, 0], [30, 40, 25.0]]), 1.0)  # 3D diagonal
    follower = PathFollower(points, np.full(len(points), 30.0), SETTINGS)
    command = follower.update(0.0, points[0], 0.0)
    for k in range(1, 200):
        command = follower.update(0.02 * k, points[0], 0.0)  # vehicle never moves
    velocity = np.array([command.east_m_s, command.north_m_s, command.up_m_s])
    assert math.hypot(*velocity[:2]) <= LIMITS.max_horizontal_m_s + 1e-9
    assert velocity[2] <= LIMITS.max_climb_m_s + 1e-9
    assert max(math.hypot(*velocity[:2]) / LIMITS.max_horizontal_m_s,
               velocity[2] / LIMITS.max_climb_m_s) == pytest.approx(1.0)
    direction = velocity / np.linalg.norm(velocity)
    ideal = (points[-1] - points[0]) / np.linalg.norm(points[-1] - points[0])
    assert direction @ ideal > 0.999
    # A stalled vehicle holds the reference back.
    assert follower.s_ref_m <= SETTINGS.max_reference_lead_m + 1e-9


def _cruise(follower: PathFollower, offset: np.ndarray, speed_m_s: float,
            velocity: np.ndarray | None = None) -> VelocityCommand:
    """Fly 2 s (no command-rate limit left) with the vehicle `offset` from the reference."""
    command = follower.update(0.0, follower.points[0] + offset, 0.0, velocity)
    for k in range(1, 101):
        at = np.array([follower.s_ref_m, 0.0, 10.0]) + offset
        command = follower.update(0.02 * k, at, 0.0, velocity)
    return command


def test_at_the_speed_limit_the_correction_across_the_path_is_kept() -> None:
    """A plan cruising at the top speed: the part along the path gives way, not the one
    across it (scaling the whole command would shrink the correction with it)."""
    top = 4.0
    points, speed = _line(100.0, 2 * top)  # the profile asks twice the limit
    # k_rho 0: the reference keeps its speed off the path.
    settings = replace(SETTINGS, k_rho=0.0, limits=replace(LIMITS, max_horizontal_m_s=top))
    command = _cruise(PathFollower(points, speed, settings), np.array([0.0, 1.0, 0.0]), top)
    gain = SETTINGS.gains[1]
    assert command.north_m_s == pytest.approx(-gain * 1.0 / 2.0, rel=0.02)  # K e / (1 + |e|)
    assert math.hypot(command.east_m_s, command.north_m_s) == pytest.approx(top)


def test_velocity_gain_boosts_the_command_by_the_vehicles_velocity_error() -> None:
    points, speed = _line(100.0, 4.0)
    plain = _cruise(PathFollower(points, speed, SETTINGS), np.zeros(3), 4.0)
    boosted = _cruise(PathFollower(points, speed, replace(SETTINGS, velocity_gain=1.0)),
                      np.zeros(3), 4.0, velocity=np.array([3.0, 0.0, 0.0]))
    assert boosted.east_m_s == pytest.approx(plain.east_m_s + (plain.east_m_s - 3.0), rel=0.02)
    # Without a measured velocity, no boost.
    unmeasured = _cruise(PathFollower(points, speed, replace(SETTINGS, velocity_gain=1.0)),
                         np.zeros(3), 4.0)
    assert unmeasured.east_m_s == pytest.approx(plain.east_m_s)


def test_a_hold_neither_advances_the_reference_nor_resumes_from_the_old_command() -> None:
    points, speed = _line(100.0, 5.0)
    follower = PathFollower(points, speed, SETTINGS)
    for k in range(100):  # 2 s along the path with the reference
        before = follower.update(0.02 * k, [follower.s_ref_m, 0.0, 10.0], 0.0)
    assert before.east_m_s > 4.0
    s_ref = follower.s_ref_m
    # Held 10 s; the vehicle stopped 1 m past the reference.
    follower.hold(12.0, np.array([s_ref + 1.0, 0.0, 10.0]))
    resumed = follower.update(12.02, [s_ref + 1.0, 0.0, 10.0], 0.0)
    assert s_ref + 1.0 <= follower.s_ref_m <= s_ref + 1.2  # from the vehicle, not 10 s on
    step = 1.5 * LIMITS.max_accel_m_s2 * 0.02
    assert math.hypot(resumed.east_m_s, resumed.north_m_s) <= step + 1e-9  # from rest
    # Never moved back: a hold behind the reference leaves it where it was.
    follower.hold(13.0, np.array([0.0, 0.0, 10.0]))
    assert follower.s_ref_m >= s_ref + 1.0


def test_after_a_hold_the_reference_speeds_up_from_rest_as_the_time_law_does() -> None:
    """Not at the time law's cruise speed at once, nor at the vehicle's acceleration where the
    plan was timed gentler: the reference would run ahead of a vehicle starting from rest, and
    the law pull it across any bend between them."""
    points, _ = _line(400.0, 5.0)
    a = 1.0  # the plan's own acceleration, below the vehicle's
    assert LIMITS.max_accel_m_s2 > 2 * a
    s_m = arc_length(points)
    speed = np.minimum(5.0, np.sqrt(2 * a * np.minimum(s_m, s_m[-1] - s_m)))
    follower = PathFollower(points, speed, SETTINGS)
    t = 0.0
    for _ in range(1000):  # 20 s: at cruise
        follower.update(t, [follower.s_ref_m, 0.0, 10.0], 0.0)
        t += 0.02
    follower.hold(t + 5.0, np.array([follower.s_ref_m, 0.0, 10.0]))
    t0, s0 = t + 5.0, follower.s_ref_m
    ramp_s = 5.0 / a
    t = t0
    while t < t0 + ramp_s + 2.0:
        t += 0.02
        follower.update(t, [follower.s_ref_m, 0.0, 10.0], 0.0)
        assert follower.s_ref_m - s0 <= 0.5 * a * (t - t0) ** 2 + 0.15, t - t0
    # Then at cruise again: 2 s at 5 m/s after the ramp.
    s1 = follower.s_ref_m
    for _ in range(100):
        t += 0.02
        follower.update(t, [follower.s_ref_m, 0.0, 10.0], 0.0)
    assert follower.s_ref_m - s1 == pytest.approx(10.0, abs=0.2)


def test_a_brake_stops_the_vehicle_on_the_path_through_a_bend() -> None:
    """Braked as it enters a 90 degree arc at cruise, the vehicle comes to rest on the path
    (its straight-ahead stopping point lies metres off it), about a braking distance on."""
    arc = [[60 + 15 * math.sin(a), 15 - 15 * math.cos(a), 10] for a in np.linspace(0, 1.57, 40)]
    points = resample_polyline(np.array([[0, 0, 10], *arc, [75, 60, 10]], dtype=float), 0.5)
    s_m = arc_length(points)  # 6 m/s: 2.4 m/s^2 across the arc; speeding up and braking at 2
    speed = np.minimum(6.0, np.sqrt(4.0 * np.minimum(s_m, s_m[-1] - s_m)))
    follower = PathFollower(points, speed, SETTINGS)
    state = stub.VehicleState(position_enu=points[0].copy(), on_ground=False)
    t, setpoint, braked_at = 0.0, None, None
    flown = []
    while t < 60.0:
        if round(t / 0.02, 6) % 1 == 0 or setpoint is None:  # 50 Hz of positions
            command = follower.update(t, state.position_enu, state.yaw_rad,
                                      state.velocity_enu)
            setpoint = _stub_command(command, "local", state.yaw_rad)
            if braked_at is None and follower.s_ref_m >= 60.0:
                follower.brake(t)
                braked_at = state.position_enu.copy(), state.velocity_enu.copy()
            if braked_at is not None:
                flown.append(state.position_enu.copy())
                if follower.stopped and np.linalg.norm(state.velocity_enu) < 0.05:
                    break
        state = stub.step(state, setpoint, 0.01, VEHICLE_PARAMS, None, ground_z=-math.inf)
        t = round(t + 0.01, 6)
    assert braked_at is not None and follower.stopped
    where, velocity = braked_at
    v = float(np.linalg.norm(velocity))
    assert v > 5.5
    off_path = closest_point_on_polyline(points, np.array(flown)).distance_m
    assert off_path.max() < 0.3, off_path.max()
    straight = where + velocity * v / (2 * LIMITS.max_accel_m_s2)
    assert closest_point_on_polyline(points, straight[None]).distance_m[0] > 0.8
    # ... and never reversed along the path once stopped
    assert follower.s_ref_m < 60.0 + v * v / (2 * LIMITS.max_accel_m_s2) + 2.0


def test_repeated_out_of_order_and_invalid_updates() -> None:
    points, speed = _line()
    follower = PathFollower(points, speed, SETTINGS)
    for k in range(20):
        command = follower.update(0.02 * k, [0.1 * k, 0.2, 10.0], 0.0)
    s_ref = follower.s_ref_m
    again = follower.update(0.02 * 19, [0.1 * 19, 0.2, 10.0], 0.0)
    assert again == command and follower.s_ref_m == s_ref  # dt = 0: same answer, no advance
    assert follower.update(0.1, [0.0, 0.0, 10.0], 0.0) is again  # older: ignored
    assert follower.update(float("nan"), [0.0, 0.0, 10.0], 0.0) is again
    assert follower.update(0.5, [np.nan, 0.0, 10.0], 0.0) is again
    assert follower.s_ref_m == s_ref
    later = follower.update(0.02 * 25, [0.1 * 25, 0.2, 10.0], 0.0)
    assert later.s_ref_m > s_ref


def test_done_needs_the_reference_at_the_end_and_the_vehicle_within_tolerance() -> None:
    points, speed = _line(length_m=10.0, speed_m_s=5.0)
    follower = PathFollower(points, speed, SETTINGS)
    goal = points[-1]
    assert not follower.update(0.0, goal, 0.0).done  # at the goal, reference at the start
    assert not follower.update(1.0, goal, 0.0).done
    far = follower.update(10.0, goal + [0, 2.0, 0], 0.0)  # reference at the end, vehicle not
    assert not far.done and far.s_ref_m == pytest.approx(follower.length_m)
    assert far.north_m_s < 0  # pulled back towards the goal
    done = follower.update(10.5, goal + [0, 0.5, 0], 0.0)
    assert done.done and follower.done
    assert (done.east_m_s, done.north_m_s, done.up_m_s, done.yaw_rate_rad_s) == (0, 0, 0, 0)
    assert follower.update(11.0, goal + [0, 3.0, 0], 0.0).done  # latched


def test_yaw_follows_the_path_heading_the_short_way_round() -> None:
    north = resample_polyline(np.array([[0, 0, 10], [0, 30, 10.0]]), 1.0)
    follower = PathFollower(north, np.full(len(north), 3.0), SETTINGS)
    command = follower.update(0.0, north[0], 0.0)  # facing east, path heads north
    assert command.yaw_ref_rad == pytest.approx(math.pi / 2)
    assert command.yaw_rate_rad_s > 0 and command.yaw_rate_ned_rad_s < 0
    west = resample_polyline(np.array([[0, 0, 10], [-30, -1, 10.0]]), 1.0)  # heading ~ -pi
    follower = PathFollower(west, np.full(len(west), 3.0), SETTINGS)
    assert follower.update(0.0, west[0], 3.0).yaw_rate_rad_s > 0  # 3.0 -> -3.1: turn left
    fixed = PathFollower(north, np.full(len(north), 3.0), replace(SETTINGS, yaw_mode="fixed"))
    hold = fixed.update(0.0, north[0], 0.7)
    assert hold.yaw_ref_rad == pytest.approx(0.7) and hold.yaw_rate_rad_s == pytest.approx(0.0)


def test_vertical_path_holds_the_yaw_and_climbs() -> None:
    up = resample_polyline(np.array([[5, 5, 2], [5, 5, 20.0]]), 1.0)
    follower = PathFollower(up, np.full(len(up), 2.0), SETTINGS)
    command = follower.update(0.0, up[0], -1.0)
    for k in range(1, 100):
        command = follower.update(0.02 * k, up[0] + [0, 0, 0.04 * k], -1.0)
    assert command.yaw_ref_rad == pytest.approx(-1.0) and command.up_m_s > 1.5
    assert math.hypot(command.east_m_s, command.north_m_s) < 1e-9


def test_body_and_local_velocities_are_the_same_vector() -> None:
    points = resample_polyline(np.array([[0, 0, 10], [20, 15, 14.0]]), 1.0)
    follower = PathFollower(points, np.full(len(points), 4.0), SETTINGS)
    yaw = 2.2
    for k in range(30):
        command = follower.update(0.02 * k, points[0] + [0.3, -0.4, 0.2], yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    east = c * command.forward_m_s - s * command.left_m_s  # J(psi) u
    north = s * command.forward_m_s + c * command.left_m_s
    assert (east, north) == pytest.approx((command.east_m_s, command.north_m_s))
    assert command.ned == pytest.approx((command.north_m_s, command.east_m_s, -command.up_m_s))
    assert command.body_frd == pytest.approx((command.forward_m_s, command.right_m_s,
                                              -command.up_m_s))
    assert command.right_m_s == -command.left_m_s


def test_bad_paths_are_refused() -> None:
    with pytest.raises(ValueError):
        PathFollower(np.zeros((1, 3)), np.zeros(1), SETTINGS)
    with pytest.raises(ValueError):
        PathFollower(np.zeros((5, 3)), np.zeros(5), SETTINGS)  # zero length
    points, speed = _line()
    with pytest.raises(ValueError):
        PathFollower(points, speed[:-1], SETTINGS)
    with pytest.raises(ValueError):
        PathFollower(points, -speed, SETTINGS)


def test_follower_settings_are_the_missions_controller_tuning_and_vehicle_limits() -> None:
    mission = MISSION.with_overrides(
        controller={"k_rho": 1.5, "yaw_mode": "fixed", "gains": (1.0, 2.0, 3.0, 4.0)},
        vehicle={"max_speed_m_s": 5.0, "max_descent_m_s": 1.5, "max_yaw_rate_deg_s": 45.0})
    settings = follower_settings(mission)
    for field in fields(FollowerSettings):
        if field.name not in ("limits", "velocity_gain"):  # the flight sets it per autopilot
            assert getattr(settings, field.name) == getattr(mission.controller, field.name)
    assert settings.velocity_gain == 0.0
    assert (settings.k_rho, settings.yaw_mode, settings.gains) == (1.5, "fixed", (1, 2, 3, 4))
    limits = settings.limits
    assert (limits.max_horizontal_m_s, limits.max_descent_m_s) == (5.0, 1.5)
    assert (limits.max_climb_m_s, limits.max_accel_m_s2) == (VEHICLE.max_climb_m_s,
                                                             VEHICLE.max_accel_m_s2)
    assert limits.max_yaw_rate_rad_s == pytest.approx(math.pi / 4)
