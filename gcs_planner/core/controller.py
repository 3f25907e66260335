"""Path-following controller (thesis 3.1.4, DESIGN.md layer 5). Pure: no I/O, no clocks.

Kinematic model h = [x, y, z, psi] (map frame ENU, psi counter-clockwise from east), body
velocities u = [u_l forward, u_m left, u_n up, omega yaw rate], h_dot = J(psi) u.

A reference point moves along the path. Its progress follows the path's own time law (the
speed profile integrated over arc length) slowed by the distance rho from the vehicle to
the closest path point, so its speed is v_d = v_profile(s) / (1 + k_rho * rho). Its
velocity is v_d along the path tangent, which is eq. 18 (the unit tangent is
(cos a cos b, cos a sin b, sin a), a = elevation, b = heading). The law is
u = J^-1 (h_dot_d + K(h~)), h~ = h_ref - h, K(h~) = K_max h~ / (1 + |h~|): the position
part uses the norm of the position error (so the correction keeps its direction), the yaw
part its own wrapped error. The result is saturated to the vehicle's limits by shortening
its part along the path first (keeping the correction across it), and its change per update
is limited to 1.5 x the acceleration limit (the first command is therefore zero: the vehicle
starts at rest).

Two additions to the thesis's law, both because the velocity a real autopilot achieves lags
its setpoint (first order, tau ~0.3 s):
- The feed-forward velocity is read `lead_s` ahead on the time law, which cancels a
  first-order lag of that time constant (the vehicle's velocity then matches the
  reference's instead of trailing it by tau).
- The reference never runs more than `max_reference_lead_m` ahead of the vehicle's closest
  path point, so a stalled or paused vehicle does not leave it behind.
- Optionally (`velocity_gain`, for PX4), the command is boosted by the vehicle's measured
  velocity error, u += k_v (u - v): PX4's velocity loop is a PI against drag whose integral
  unwinds over seconds after a brake, so it follows a changing setpoint too slowly.

The follower is event-driven: each `update(t_s, position, yaw)` advances the reference by
the vehicle-time difference since the last accepted update. A repeated timestamp (dt = 0)
recomputes the command without advancing; an older timestamp (dt < 0) is ignored and the
previous command is returned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .geometry import (
    ClosestPoints,
    arc_length,
    closest_point_on_polyline,
    drop_repeated_points,
    heading_rad,
    point_at,
    vertex_tangents,
    wrap_angle,
)

__all__ = ["FollowerLimits", "FollowerSettings", "PathFollower", "VelocityCommand",
           "path_time_law"]

# The command may change by at most this multiple of the vehicle's acceleration limit per
# second: smooth setpoints without lagging a profile that itself uses the full limit (the
# lead makes the command run tau * jerk ahead of the vehicle's own acceleration).
_COMMAND_ACCEL_MARGIN = 1.5

# Floor for the speed profile when it is integrated into a time law: a profile that is zero
# somewhere inside the path (rest at a corner) still gives a finite, increasing time.
_MIN_PROFILE_SPEED_M_S = 0.05


@dataclass(frozen=True)
class FollowerLimits:
    """Vehicle limits the command is saturated to."""

    max_horizontal_m_s: float
    max_climb_m_s: float
    max_descent_m_s: float
    max_accel_m_s2: float
    max_yaw_rate_rad_s: float


@dataclass(frozen=True)
class FollowerSettings:
    """The law's tuning and the vehicle's limits (the mission's `controller` and `vehicle`)."""

    k_rho: float
    """Reference slow-down with the distance rho to the path: v_d = v_profile / (1 + k_rho rho)."""
    gains: tuple[float, float, float, float]
    """Diagonal of K_max for x, y, z, yaw."""
    goal_tolerance_m: float
    lead_s: float
    """Feed-forward look-ahead on the time law (cancels a first-order velocity lag this long)."""
    yaw_mode: Literal["path", "fixed"]
    """path: face along the path tangent; fixed: hold the yaw of the first update."""
    search_window_m: float
    """The closest path point is searched this far behind and ahead of vehicle and reference."""
    max_reference_lead_m: float
    """Farthest the reference may run ahead of the vehicle's closest path point."""
    limits: FollowerLimits
    velocity_gain: float = 0.0
    """Command boost on the vehicle's velocity error, u += k_v (u - v): stiffens an autopilot
    velocity loop that follows its setpoint too slowly (0: off; needs the measured velocity)."""


@dataclass(frozen=True)
class VelocityCommand:
    """One setpoint. World velocity in the map frame (ENU) and the same in the body frame.

    Body (FLU, the thesis's u): forward, left, up, yaw rate counter-clockwise. For MAVLink,
    use `ned` with MAV_FRAME_LOCAL_NED or `body_frd` with MAV_FRAME_BODY_NED, and
    `yaw_rate_ned_rad_s` (clockwise positive).
    """

    east_m_s: float
    north_m_s: float
    up_m_s: float
    forward_m_s: float
    left_m_s: float
    yaw_rate_rad_s: float
    """Counter-clockwise (map frame) yaw rate."""
    yaw_ref_rad: float
    """Map-frame heading the follower steers to (for autopilots that take a yaw setpoint)."""
    s_ref_m: float
    """Arc length of the reference point along the path."""
    cross_track_m: float
    """Distance from the vehicle to the closest path point (rho)."""
    done: bool
    """Within goal tolerance of the last point with the reference at the end: velocity is 0."""

    @property
    def right_m_s(self) -> float:
        return -self.left_m_s

    @property
    def ned(self) -> tuple[float, float, float]:
        """(north, east, down) velocity for MAV_FRAME_LOCAL_NED."""
        return (self.north_m_s, self.east_m_s, -self.up_m_s)

    @property
    def body_frd(self) -> tuple[float, float, float]:
        """(forward, right, down) velocity for MAV_FRAME_BODY_NED."""
        return (self.forward_m_s, -self.left_m_s, -self.up_m_s)

    @property
    def yaw_rate_ned_rad_s(self) -> float:
        return -self.yaw_rate_rad_s


def path_time_law(s_m: np.ndarray, speed_m_s: np.ndarray) -> np.ndarray:
    """Time (N,) at each vertex when the speed varies linearly between vertices.

    Exact for constant acceleration per segment (dt = 2 ds / (v_i + v_i+1)), which is what a
    trapezoidal or curvature-limited profile is; starting at rest costs no special case.
    """
    ds = np.diff(s_m)
    mean_speed = np.maximum(speed_m_s[:-1] + speed_m_s[1:], 2 * _MIN_PROFILE_SPEED_M_S) / 2
    return np.concatenate(([0.0], np.cumsum(ds / mean_speed)))


class PathFollower:
    """Follows one path with one speed profile; create a new one for a new path.

    points: (N, 3) map-frame path (the smoothed, verified plan); speed_m_s: (N,) speed at
    each point (the time parameterisation's profile, >= 0). The reference starts moving with
    the first update, so start updating when the vehicle can follow (offboard active); until
    then stream a hold.
    """

    def __init__(
        self,
        points: np.ndarray,
        speed_m_s: np.ndarray,
        settings: FollowerSettings,
    ) -> None:
        points = np.asarray(points, dtype=np.float64)
        speed = np.asarray(speed_m_s, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2:
            raise ValueError(f"path must be (N >= 2, 3), got shape {points.shape}")
        if speed.shape != (len(points),):
            raise ValueError(f"speed profile must be ({len(points)},), got shape {speed.shape}")
        if not (np.isfinite(points).all() and np.isfinite(speed).all()) or (speed < 0).any():
            raise ValueError("path and speed profile must be finite and speeds >= 0")
        keep = drop_repeated_points(points)
        if len(keep) < 2:
            raise ValueError("path has zero length")
        self.points = points[keep]
        self.speed_m_s = speed[keep]
        self.settings = settings
        self.limits = settings.limits
        self.s_m = arc_length(self.points)
        self.length_m = float(self.s_m[-1])
        self.t_law_s = path_time_law(self.s_m, self.speed_m_s)
        self.duration_s = float(self.t_law_s[-1])
        self._tangents = vertex_tangents(self.points)
        self._heading = _vertex_headings(self._tangents)
        self._gain_xyz = np.asarray(settings.gains[:3], dtype=np.float64)
        self._gain_yaw = float(settings.gains[3])
        self._tau = 0.0  # position on the path's time law
        self._s_vehicle = 0.0
        self._last_t: float | None = None
        self._last_command: VelocityCommand | None = None
        self._last_velocity = np.zeros(3)
        self._yaw_hold: float | None = None
        self._held_until: float | None = None
        self._brake: tuple[float, float] | None = None  # (vehicle time, reference speed)
        # How fast the time law itself speeds up (the plan's timing acceleration: 1.5 m/s^2
        # on PX4 in offboard, below the vehicle's limit): a resumed reference speeds up so.
        speed_up = np.diff(self.speed_m_s**2) / (2.0 * np.maximum(np.diff(self.s_m), 1e-9))
        plan_accel = float(speed_up.max(initial=0.0))
        self._resume_accel = (min(plan_accel, self.limits.max_accel_m_s2) if plan_accel > 0.0
                              else self.limits.max_accel_m_s2)
        self._share = 1.0  # of the time law's speed the reference last moved at
        self._done = False

    @property
    def s_ref_m(self) -> float:
        return float(np.interp(self._tau, self.t_law_s, self.s_m))

    @property
    def reference_point(self) -> np.ndarray:
        """The reference's point on the path (map frame)."""
        return point_at(self.points, self.s_m, self.s_ref_m)

    @property
    def done(self) -> bool:
        return self._done

    @property
    def reference_speed_m_s(self) -> float:
        """How fast the reference moves now: the time law's speed at it, times the share
        a brake or a resume's ramp allows."""
        speed = float(np.interp(self.s_ref_m, self.s_m, self.speed_m_s))
        return speed * (self._share if self._last_t is not None else 1.0)

    @property
    def braking(self) -> bool:
        return self._brake is not None

    def take_over(self, previous: PathFollower, s_m: float) -> None:
        """Continue where `previous` (following another path) is: the reference at arc
        length s_m of this path, moving, and the command, its acceleration limit and the yaw
        held going on from the last one (a hand-over in motion: no stop, no jump)."""
        s_m = min(max(float(s_m), 0.0), self.length_m)
        self._tau = float(np.interp(s_m, self.s_m, self.t_law_s))
        self._s_vehicle = s_m
        self._last_t = previous._last_t
        self._last_velocity = previous._last_velocity.copy()
        self._last_command = previous._last_command
        self._yaw_hold = previous._yaw_hold
        self._held_until = previous._held_until
        self._share = previous._share

    def update(self, t_s: float, position: np.ndarray, yaw_rad: float,
               velocity: np.ndarray | None = None) -> VelocityCommand:
        """The command for the vehicle at `position` (map ENU, m) with map-frame `yaw_rad`,
        measured at vehicle time `t_s` (seconds, any origin), flying at `velocity` (map ENU,
        m/s; used by `velocity_gain`).

        An update older than the last accepted one, or with a non-finite value, is ignored.
        """
        position = np.asarray(position, dtype=np.float64)
        vehicle_velocity = None if velocity is None else np.asarray(velocity, dtype=np.float64)
        valid = math.isfinite(t_s) and math.isfinite(yaw_rad) and bool(np.isfinite(position).all())
        stale = self._last_t is not None and t_s < self._last_t
        if stale or not valid:
            # Ignored: the previous command stands (a hold if there is none yet).
            return self._last_command or self._command(np.zeros(3), 0.0, 0.0, 0.0, 0.0, math.nan)
        dt = 0.0 if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        if self._yaw_hold is None:
            self._yaw_hold = float(yaw_rad)

        closest = self._closest(position)
        rho = float(closest.distance_m[0])
        self._s_vehicle = float(closest.s_m[0])
        self._share = self._speed_share(t_s)
        slow = self._share / (1.0 + self.settings.k_rho * rho)
        self._advance(dt * slow)
        s_ref = self.s_ref_m

        if not self._done and s_ref >= self.length_m - 1e-9:
            goal_error = float(np.linalg.norm(position - self.points[-1]))
            self._done = goal_error <= self.settings.goal_tolerance_m
        if self._done:
            velocity, yaw_rate, yaw_ref = np.zeros(3), 0.0, self._yaw_ref(s_ref)
        else:
            velocity, yaw_rate, yaw_ref, tangent = self._law(position, yaw_rad, s_ref, slow)
            if self.settings.velocity_gain and vehicle_velocity is not None:
                velocity = velocity + self.settings.velocity_gain * (velocity - vehicle_velocity)
            velocity = _saturate(velocity, self.limits, tangent)
            step = velocity - self._last_velocity
            allowed = _COMMAND_ACCEL_MARGIN * self.limits.max_accel_m_s2 * dt
            size = float(np.linalg.norm(step))
            if size > allowed:
                velocity = self._last_velocity + step * (allowed / size)
        self._last_velocity = velocity
        command = self._command(velocity, yaw_rate, yaw_rad, yaw_ref, s_ref, rho)
        self._last_command = command
        return command

    def hold(self, t_s: float, position: np.ndarray | None) -> None:
        """The vehicle was held (a pause, a link outage) until vehicle time `t_s`, at
        `position`: that time does not advance the reference, which resumes from the vehicle's
        closest path point if the hold stopped the vehicle past it (never moving it back), and
        the next command starts from rest, not from the command before the hold."""
        if math.isfinite(t_s) and (self._last_t is None or t_s > self._last_t):
            self._last_t = t_s
        if self._last_t is not None:
            self._held_until = self._last_t
        self._brake = None
        self._last_velocity = np.zeros(3)
        if position is not None and bool(np.isfinite(position).all()):
            self._s_vehicle = float(self._closest(np.asarray(position, dtype=np.float64)).s_m[0])
            tau_vehicle = float(np.interp(self._s_vehicle, self.s_m, self.t_law_s))
            self._tau = max(self._tau, min(tau_vehicle, self.duration_s))

    def brake(self, t_s: float) -> None:
        """Stop on the path: from vehicle time `t_s` the reference slows from its speed to rest
        at max_accel_m_s2 and the vehicle is led to a stop along the verified path (a hold at
        the stopping point straight ahead would leave it on a bend: 1.36 m off on the real
        PX4, env1). `stopped` says when the reference is at rest; `release` or `hold` end it."""
        if self._brake is None:
            speed = float(np.interp(self.s_ref_m, self.s_m, self.speed_m_s))
            self._brake = (t_s, speed * self._share)

    @property
    def stopped(self) -> bool:
        """Braking, and the reference at rest."""
        return self._brake is not None and self._brake_speed(self._last_t) <= 0.0

    def release(self, t_s: float) -> None:
        """End a brake: the reference speeds up again from the speed it had slowed to."""
        if self._brake is not None:
            self._held_until = t_s - self._brake_speed(t_s) / self._resume_accel
            self._brake = None

    # -- internals ---------------------------------------------------------------------

    def _brake_speed(self, t_s: float | None) -> float:
        assert self._brake is not None
        t0, speed = self._brake
        elapsed = 0.0 if t_s is None else max(t_s - t0, 0.0)
        return max(speed - self.limits.max_accel_m_s2 * elapsed, 0.0)

    def _speed_share(self, t_s: float) -> float:
        """The share of the time law's speed the reference may move at. After a hold it starts
        from rest and speeds up as the time law does, as the vehicle can: at the time law's
        own speed at once, the reference ran ahead of the vehicle accelerating from rest, and
        the law pulled it across the bend between them (see docs/autopilots.md#px4-offboard).
        Braking, it slows to rest at max_accel_m_s2."""
        speed = float(np.interp(self.s_ref_m, self.s_m, self.speed_m_s))
        share = 1.0
        if self._held_until is not None:
            reachable = self._resume_accel * max(t_s - self._held_until, 0.0)
            if reachable >= speed:
                self._held_until = None
            else:
                share = reachable / speed
        if self._brake is not None:
            allowed = self._brake_speed(t_s)
            share = min(share, allowed / speed) if speed > 0.0 else 0.0
        return share


    def _closest(self, position: np.ndarray) -> ClosestPoints:
        window = self.settings.search_window_m
        s_ref = self.s_ref_m
        first = int(np.searchsorted(self.s_m, min(self._s_vehicle, s_ref) - window)) - 1
        last = int(np.searchsorted(self.s_m, max(self._s_vehicle, s_ref) + window))
        return closest_point_on_polyline(
            self.points, position, s_m=self.s_m, first_segment=first, last_segment=last
        )

    def _advance(self, dtau: float) -> None:
        tau = min(self._tau + max(dtau, 0.0), self.duration_s)
        # Keep the reference within reach of the vehicle (a stalled vehicle holds it back),
        # but never move it backwards.
        s_cap = self._s_vehicle + self.settings.max_reference_lead_m
        tau_cap = float(np.interp(s_cap, self.s_m, self.t_law_s))
        self._tau = max(self._tau, min(tau, tau_cap))

    def _yaw_ref(self, s: float) -> float:
        if self.settings.yaw_mode == "fixed" or self._heading is None:
            assert self._yaw_hold is not None, "set by the first valid update, before any law"
            return float(self._yaw_hold)
        return float(np.interp(s, self.s_m, self._heading))

    def _law(self, position: np.ndarray, yaw: float, s_ref: float,
             slow: float) -> tuple[np.ndarray, float, float, np.ndarray]:
        """Unsaturated world velocity, yaw rate and yaw reference: u = h_dot_d + K(h~)."""
        # Feed-forward: reference velocity read lead_s ahead on the time law (lag compensation).
        tau_ff = min(self._tau + self.settings.lead_s * slow, self.duration_s)
        s_ff = float(np.interp(tau_ff, self.t_law_s, self.s_m))
        speed_ff = float(np.interp(s_ff, self.s_m, self.speed_m_s)) * slow
        if tau_ff >= self.duration_s:
            speed_ff = 0.0
        tangent = point_at(self._tangents, self.s_m, s_ff)
        norm = float(np.linalg.norm(tangent))
        tangent = tangent / norm if norm > 0 else np.zeros(3)
        velocity = tangent * speed_ff

        error = point_at(self.points, self.s_m, s_ref) - position
        velocity = velocity + self._gain_xyz * error / (1.0 + float(np.linalg.norm(error)))

        yaw_ref = self._yaw_ref(s_ref)
        yaw_rate_ff = 0.0
        if self.settings.yaw_mode == "path" and self._heading is not None:
            # d(beta)/ds * ds/dt on the segment holding the reference.
            i = min(int(np.searchsorted(self.s_m, s_ref, side="right")) - 1, len(self.s_m) - 2)
            ds = self.s_m[i + 1] - self.s_m[i]
            yaw_rate_ff = (self._heading[i + 1] - self._heading[i]) / ds * speed_ff
        yaw_error = float(wrap_angle(yaw_ref - yaw))
        yaw_rate = yaw_rate_ff + self._gain_yaw * yaw_error / (1.0 + abs(yaw_error))
        return velocity, yaw_rate, yaw_ref, tangent

    def _command(self, velocity: np.ndarray, yaw_rate: float, yaw: float, yaw_ref: float,
                 s_ref: float, rho: float) -> VelocityCommand:
        limit = self.limits.max_yaw_rate_rad_s
        yaw_rate = min(max(yaw_rate, -limit), limit)
        c, s = math.cos(yaw), math.sin(yaw)
        east, north, up = (float(v) for v in velocity)
        return VelocityCommand(
            east_m_s=east,
            north_m_s=north,
            up_m_s=up,
            forward_m_s=c * east + s * north,  # J^-1: rotate the world velocity into the body
            left_m_s=-s * east + c * north,
            yaw_rate_rad_s=float(yaw_rate),
            yaw_ref_rad=float(wrap_angle(yaw_ref)),
            s_ref_m=s_ref,
            cross_track_m=rho,
            done=self._done,
        )


def _saturate(velocity: np.ndarray, limits: FollowerLimits, tangent: np.ndarray) -> np.ndarray:
    """Within the horizontal, climb and descent limits: the part along the unit `tangent` is
    shortened first, so the correction across the path survives a command at the vehicle's
    limit (a plan cruising at the top speed leaves it no room otherwise); if the part across
    alone is over a limit, it is scaled as a whole, keeping its direction."""
    along = tangent * float(velocity @ tangent)
    across = velocity - along
    share = min(1.0, _along_share(across, along, limits))
    if share >= 0.0:
        within: np.ndarray = across + share * along
        return within
    return _scale_within(across, limits)


def _along_share(across: np.ndarray, along: np.ndarray, limits: FollowerLimits) -> float:
    """Largest c with across + c along within the limits (negative: across alone is over)."""
    if (math.hypot(across[0], across[1]) > limits.max_horizontal_m_s
            or not -limits.max_descent_m_s <= across[2] <= limits.max_climb_m_s):
        return -1.0
    share = math.inf
    a2 = along[0] ** 2 + along[1] ** 2
    if a2 > 0:  # |across_h + c along_h| <= max: the larger root of the quadratic
        pa = across[0] * along[0] + across[1] * along[1]
        pp = across[0] ** 2 + across[1] ** 2
        share = (-pa + math.sqrt(max(pa * pa - a2 * (pp - limits.max_horizontal_m_s ** 2), 0.0))
                 ) / a2
    if along[2] > 0:
        share = min(share, (limits.max_climb_m_s - across[2]) / along[2])
    elif along[2] < 0:
        share = min(share, (limits.max_descent_m_s + across[2]) / -along[2])
    return share


def _scale_within(velocity: np.ndarray, limits: FollowerLimits) -> np.ndarray:
    """Scale the whole vector so that horizontal, climb and descent limits hold."""
    scale = 1.0
    horizontal = math.hypot(velocity[0], velocity[1])
    if horizontal > limits.max_horizontal_m_s:
        scale = limits.max_horizontal_m_s / horizontal
    up = velocity[2]
    if up > limits.max_climb_m_s:
        scale = min(scale, limits.max_climb_m_s / up)
    elif -up > limits.max_descent_m_s:
        scale = min(scale, limits.max_descent_m_s / -up)
    scaled: np.ndarray = velocity * scale
    return scaled


def _vertex_headings(tangents: np.ndarray) -> np.ndarray | None:
    """Unwrapped heading per vertex; vertical stretches carry the nearest defined heading.

    None when the whole path is vertical (no heading to face: the yaw is then held).
    """
    horizontal = np.hypot(tangents[:, 0], tangents[:, 1])
    defined = horizontal > 1e-3
    if not defined.any():
        return None
    heading = heading_rad(tangents)
    index = np.where(defined, np.arange(len(heading)), 0)
    np.maximum.accumulate(index, out=index)  # forward fill
    first = int(np.argmax(defined))
    index[:first] = first  # back fill the leading vertical stretch
    return np.unwrap(heading[index])
