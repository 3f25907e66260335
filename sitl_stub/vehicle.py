"""Pure kinematic multirotor model: the thesis's h_dot = J(psi) u with a lagged velocity response.

No I/O, no asyncio, no MAVLink. Frames: ENU metres (x east, y north, z up); yaw `psi` in
radians from east, counter-clockwise (the thesis's convention). The agent's controller tests
import this module, the SITL stub integrates it at a fixed step.

The model, per step of `dt` seconds:

- The command is a velocity (ENU), optionally with a position target that a saturated
  proportional law turns into a velocity (braking within `max_accel_m_s2`), plus a yaw target
  or a yaw rate.
- Achieved velocity follows the commanded one with a first-order lag (`tau_s`), its rate of
  change capped by `max_accel_m_s2`, the result clipped to the horizontal / climb / descent
  limits: the automatic modes, whose own position loop keeps the vehicle on the trajectory
  they generate. Offboard / guided setpoints go straight into the autopilot's velocity loop
  instead (`offboard_loop`, where set): horizontally a PI against the airframe's drag, which
  reaches a share of a step at once and creeps to the rest as its integral grows (the real
  PX4), acceleration and jerk limited (the real ArduPilot starts its steps jerk-limited).
  Yaw rate follows the same first-order lag and is clipped to `max_yaw_rate_rad_s`.
- Position integrates the achieved velocity plus the drift the part of the wind the autopilot
  has not yet compensated gives the airframe (its estimate converges to the true wind with
  `wind_rejection_s`; the drift follows that part at the drag's rate, so a gust pushes the
  vehicle and turbulence faster than the drag barely moves it), less the error of the
  autopilot's velocity estimate where it has one (the state's velocity is that estimate: what
  its loops control and its telemetry reports); a steady wind costs energy. The tilt limit
  caps the airspeed (`max_airspeed`, where the airframe's drag takes all the tilt): a headwind
  beyond it pushes the vehicle back.
- Ground contact: the vehicle does not sink below `ground_z`; while resting there it has no
  horizontal speed.
- Battery: electrical power = hover + drag term in airspeed squared + climb term, drained
  from `battery_capacity_wh`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class VelocityLoop:
    """An autopilot's horizontal velocity loop as offboard setpoints meet it: acceleration
    gain / tau_s (m/s^2 per m/s of error) plus integral_1_s2 times the integrated error,
    against drag_1_s times the velocity, capped at accel_m_s2, changing by at most jerk_m_s3."""

    tau_s: float
    drag_1_s: float = 0.0
    integral_1_s2: float = 0.0
    accel_m_s2: float = 3.0
    jerk_m_s3: float = math.inf


@dataclass(frozen=True)
class VehicleParams:
    """Limits and constants of the kinematic vehicle (SI units)."""

    tau_s: float = 0.3
    """Time constant of the achieved velocity's first-order response to the command."""
    max_accel_m_s2: float = 3.0
    max_jerk_m_s3: float = math.inf
    """The automatic modes' jerk limit, where their legs meet the velocity loop."""
    max_speed_m_s: float = 12.0
    """Horizontal speed limit."""
    max_climb_m_s: float = 3.0
    max_descent_m_s: float = 2.0
    max_yaw_rate_rad_s: float = math.radians(90.0)
    position_gain_1_s: float = 1.0
    """Proportional gain of the position-target law (m/s per m of error)."""
    yaw_gain_1_s: float = 2.0
    """Proportional gain of the yaw-target law (rad/s per rad of error)."""
    wind_rejection_s: float = 2.0
    """How fast the autopilot's wind estimate converges to the true wind."""
    drag_linear_1_s: float = 0.0
    drag_quadratic_1_m: float = 0.0
    """The airframe's drag, an acceleration against the airspeed v: linear v + quadratic v^2
    (0 and 0: none, no airspeed limit)."""
    max_tilt_rad: float = math.radians(45.0)
    """The tilt limit: the drag it holds, g tan(max_tilt), caps the airspeed (max_airspeed)."""
    offboard_loop: VelocityLoop | None = None
    """How offboard / guided velocity setpoints are followed horizontally (None: as the
    automatic modes, a first-order lag of tau_s within max_accel_m_s2)."""
    fall_speed_m_s: float = 15.0
    """Terminal vertical speed when the motors are off in the air."""
    battery_capacity_wh: float = 75.0
    battery_cells: int = 4
    hover_power_w: float = 180.0
    drag_power_w_s2_m2: float = 1.2
    """Extra power per (m/s of horizontal airspeed) squared."""
    climb_power_w_s_m: float = 60.0
    """Extra power per m/s of climb (about m g / efficiency for a 1.5 kg vehicle)."""
    idle_power_w: float = 5.0
    """Electronics' draw, armed or not."""


@dataclass
class VehicleState:
    """True state of the vehicle. Arrays are (3,) float64 in ENU."""

    position_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    on_ground: bool = True
    energy_used_wh: float = 0.0
    power_w: float = 0.0
    acceleration_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wind_estimate_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """The autopilot's current compensation of the wind (converges to the true wind)."""
    velocity_integral_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """The offboard velocity loop's integral term (m/s^2), horizontal."""
    drift_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """The velocity the wind not yet compensated gives the airframe, beside the velocity its
    loops control (invisible to them)."""


@dataclass(frozen=True)
class Command:
    """What the autopilot asks of the vehicle for one step.

    With `position_enu`, the velocity is the saturated pull towards it plus `velocity_enu` as
    feed-forward; otherwise `velocity_enu` alone (None: stop). `yaw_rad` (a heading to turn
    to) wins over `yaw_rate_rad_s` (None: keep the heading). `speed_m_s` caps the horizontal
    speed below the vehicle's limit. `powered=False` is motors off: the vehicle falls.
    """

    velocity_enu: tuple[float, float, float] | None = None
    position_enu: tuple[float, float, float] | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    speed_m_s: float | None = None
    powered: bool = True
    offboard: bool = False
    """An offboard / guided setpoint: into VehicleParams.offboard_loop, where there is one."""
    auto_limits: bool = False
    """With offboard: at the automatic modes' acceleration and jerk limits (a mission leg
    that the flavor flies through its velocity loop)."""


HOLD = Command()
MOTORS_OFF = Command(powered=False)


def wrap_angle(angle_rad: float) -> float:
    """Angle in (-pi, pi]."""
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


def body_to_enu(forward: float, left: float, up: float, yaw_rad: float) -> np.ndarray:
    """J(psi) applied to a body velocity u = (forward, left, up): the ENU velocity."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([c * forward - s * left, s * forward + c * left, up])


def enu_to_body(velocity_enu: np.ndarray, yaw_rad: float) -> np.ndarray:
    """J(psi)^-1: (forward, left, up) body velocity of an ENU velocity."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    vx, vy, vz = (float(v) for v in velocity_enu)
    return np.array([c * vx + s * vy, -s * vx + c * vy, vz])


def battery_remaining(state: VehicleState, params: VehicleParams) -> float:
    """Fraction of the battery's energy left, 0..1."""
    return max(0.0, 1.0 - state.energy_used_wh / params.battery_capacity_wh)


def battery_voltage_v(state: VehicleState, params: VehicleParams) -> float:
    """Pack voltage: a LiPo's roughly linear 4.2 -> 3.5 V per cell, minus sag under load."""
    cell = 3.5 + 0.7 * battery_remaining(state, params) - 0.0004 * state.power_w
    return params.battery_cells * max(cell, 3.0)


def _velocity_toward(
    px: float, py: float, pz: float, vx: float, vy: float, vz: float,
    target: tuple[float, float, float], horizontal_cap: float, params: VehicleParams,
) -> tuple[float, float, float]:
    """Saturated P law that can still brake within the acceleration limit.

    The error is taken from where the vehicle will be one time constant ahead, which
    compensates the velocity lag (no overshoot from braking late)."""
    tau = params.tau_s
    dx, dy, dz = target[0] - px - vx * tau, target[1] - py - vy * tau, target[2] - pz - vz * tau
    dist_h = math.hypot(dx, dy)
    cx = cy = 0.0
    if dist_h > 1e-6:
        # sqrt(2 a d) keeps the stopping distance inside the remaining distance.
        speed = min(horizontal_cap, params.position_gain_1_s * dist_h,
                    math.sqrt(2.0 * params.max_accel_m_s2 * dist_h))
        cx, cy = dx / dist_h * speed, dy / dist_h * speed
    return cx, cy, params.position_gain_1_s * dz


def step(
    state: VehicleState,
    command: Command,
    dt: float,
    params: VehicleParams,
    wind_enu: tuple[float, float, float] | np.ndarray | None = None,
    ground_z: float = 0.0,
    velocity_error_enu: np.ndarray | None = None,
) -> VehicleState:
    """Integrate one step of `dt` seconds; returns the new state (the input is not changed).
    velocity_error_enu: how far the autopilot's velocity estimate (the state's velocity, which
    its loops control and its telemetry reports) is off the true one: the position moves by
    the true one."""
    px, py, pz = (float(v) for v in state.position_enu)
    vx, vy, vz = (float(v) for v in state.velocity_enu)
    wx, wy, wz = (0.0, 0.0, 0.0) if wind_enu is None else (float(w) for w in wind_enu)
    ex, ey, ez = (float(v) for v in state.wind_estimate_enu)
    yaw, yaw_rate = state.yaw_rad, state.yaw_rate_rad_s
    cap = params.max_speed_m_s if command.speed_m_s is None else min(
        params.max_speed_m_s, max(command.speed_m_s, 0.0))

    if command.powered:
        cx = cy = cz = 0.0
        if command.position_enu is not None:
            cx, cy, cz = _velocity_toward(px, py, pz, vx, vy, vz, command.position_enu, cap,
                                          params)
        if command.velocity_enu is not None:
            cx += command.velocity_enu[0]
            cy += command.velocity_enu[1]
            cz += command.velocity_enu[2]
        ch = math.hypot(cx, cy)
        if ch > cap:
            cx, cy = cx * cap / ch, cy * cap / ch
        cz = min(max(cz, -params.max_descent_m_s), params.max_climb_m_s)
        # First-order lag, rate of change capped by the acceleration limit (offboard: the
        # velocity loop's PI against drag, jerk-limited).
        loop = params.offboard_loop if command.offboard else None
        ix, iy = (float(v) for v in state.velocity_integral_enu[:2])
        if loop is None:
            tau, accel_cap = params.tau_s, params.max_accel_m_s2
            ax, ay = (cx - vx) / tau, (cy - vy) / tau
            ix = iy = 0.0
        else:
            tau, accel_cap = loop.tau_s, loop.accel_m_s2
            jerk_cap = params.max_jerk_m_s3 if command.auto_limits else loop.jerk_m_s3
            if command.auto_limits:
                accel_cap = params.max_accel_m_s2
            ax = (cx - vx) / tau + ix - loop.drag_1_s * (vx - ex)  # drag on the airspeed
            ay = (cy - vy) / tau + iy - loop.drag_1_s * (vy - ey)
        az = (cz - vz) / params.tau_s
        ah = math.hypot(ax, ay)
        if ah > accel_cap:
            ax, ay = ax * accel_cap / ah, ay * accel_cap / ah
        if loop is not None:
            if ah <= accel_cap:  # no integral windup while the acceleration is capped
                ix += loop.integral_1_s2 * (cx - vx) * dt
                iy += loop.integral_1_s2 * (cy - vy) * dt
            was_x, was_y = (float(v) for v in state.acceleration_enu[:2])
            change = math.hypot(ax - was_x, ay - was_y)
            if change > jerk_cap * dt:
                scale = jerk_cap * dt / change
                ax, ay = was_x + (ax - was_x) * scale, was_y + (ay - was_y) * scale
        az = min(max(az, -params.max_accel_m_s2), params.max_accel_m_s2)
        # Never step past the command (keeps the lag stable for any dt).
        k, kz = min(1.0, tau / dt), min(1.0, params.tau_s / dt)
        vx, vy, vz = vx + ax * dt * k, vy + ay * dt * k, vz + az * dt * kz
        if command.yaw_rad is not None:
            cr = params.yaw_gain_1_s * wrap_angle(command.yaw_rad - yaw)
        elif command.yaw_rate_rad_s is not None:
            cr = command.yaw_rate_rad_s
        else:
            cr = 0.0
        cr = min(max(cr, -params.max_yaw_rate_rad_s), params.max_yaw_rate_rad_s)
        yaw_rate += (cr - yaw_rate) * min(1.0, dt / params.tau_s)
        # The autopilot learns the wind and cancels it.
        blend = min(1.0, dt / params.wind_rejection_s)
        ex, ey, ez = ex + (wx - ex) * blend, ey + (wy - ey) * blend, ez + (wz - ez) * blend
        # The tilt limit: no faster through the air than the drag it can hold allows.
        air, fastest = math.hypot(vx - ex, vy - ey), max_airspeed(params)
        if air > fastest:
            keep = fastest / air
            vx, vy = ex + (vx - ex) * keep, ey + (vy - ey) * keep
    else:
        # Motors off: horizontal drag towards the wind, free fall to a terminal speed.
        decay = min(1.0, dt / 1.0)
        vx, vy = vx + (wx - vx) * decay, vy + (wy - vy) * decay
        vz = max(vz - GRAVITY_M_S2 * dt, -params.fall_speed_m_s)
        ax, ay, az = (0.0, 0.0, -GRAVITY_M_S2)
        yaw_rate = 0.0
        ex = ey = ez = ix = iy = 0.0

    drift_x, drift_y, drift_z = wx - ex, wy - ey, wz - ez
    rate = params.drag_linear_1_s + 2.0 * params.drag_quadratic_1_m * math.hypot(vx - ex, vy - ey)
    if not command.powered:
        drift_x = drift_y = drift_z = 0.0  # its velocity is the true one: the wind's already
    elif rate > 0.0:  # the airframe answers the wind through its drag (linearised here)
        k = min(1.0, rate * dt)
        was_x, was_y, was_z = (float(v) for v in state.drift_enu)
        drift_x = was_x + (drift_x - was_x) * k
        drift_y = was_y + (drift_y - was_y) * k
        drift_z = was_z + (drift_z - was_z) * k
    drift = (drift_x, drift_y, drift_z)
    if velocity_error_enu is not None:
        drift_x, drift_y, drift_z = (drift_x - float(velocity_error_enu[0]),
                                     drift_y - float(velocity_error_enu[1]),
                                     drift_z - float(velocity_error_enu[2]))
    nx = px + (vx + drift_x) * dt
    ny = py + (vy + drift_y) * dt
    nz = pz + (vz + drift_z) * dt
    on_ground = False
    if state.on_ground and vz <= 0.0:
        nz = ground_z  # idling on the ground: no climb asked, so gusts do not lift it
    if nz <= ground_z:
        nz = ground_z
        if vz <= 0.0:
            on_ground = True
    if on_ground:
        # Resting on a surface: no sliding, no sinking, no turning.
        nx, ny = px, py
        vx = vy = 0.0
        vz = max(vz, 0.0)
        yaw_rate = 0.0
        ex = ey = ez = ix = iy = 0.0
        ax = ay = 0.0

    power = params.idle_power_w
    if command.powered:
        air_h2 = (vx + drift_x - wx) ** 2 + (vy + drift_y - wy) ** 2
        power += params.hover_power_w + params.drag_power_w_s2_m2 * air_h2
        power += params.climb_power_w_s_m * max(vz, 0.0)
        if on_ground and cz <= 0.0:
            power = params.idle_power_w + 0.1 * params.hover_power_w  # armed, idling
    return VehicleState(
        position_enu=np.array((nx, ny, nz)),
        velocity_enu=np.array((vx, vy, vz)),
        yaw_rad=wrap_angle(yaw + yaw_rate * dt),
        yaw_rate_rad_s=yaw_rate,
        on_ground=on_ground,
        energy_used_wh=state.energy_used_wh + power * dt / 3600.0,
        power_w=power,
        acceleration_enu=np.array((ax, ay, az)),
        wind_estimate_enu=np.array((ex, ey, ez)),
        velocity_integral_enu=np.array((ix, iy, 0.0)),
        drift_enu=np.zeros(3) if on_ground else np.array(drift),
    )


@dataclass(frozen=True)
class WindProfile:
    """How the mean wind grows with height above home, as ArduPilot's SITL shapes it
    (SIM_WIND_T): "sqrt" (below alt_m: times sqrt(height / alt_m)), "linear" (plus
    coef_1_s per metre above alt_m, never negative) or "none"."""

    kind: str = "none"
    alt_m: float = 60.0
    coef_1_s: float = 0.01

    def scale(self, speed_m_s: float, height_m: float) -> float:
        if self.kind == "sqrt" and height_m < self.alt_m:
            return speed_m_s * math.sqrt(max(height_m / self.alt_m, 0.0))
        if self.kind == "linear":
            return max(speed_m_s + (height_m - self.alt_m) * self.coef_1_s, 0.0)
        return speed_m_s


@dataclass(frozen=True)
class WindField:
    """The wind an autopilot's simulator parameters set (see WindModel)."""

    mean_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_m_s: float = 0.0
    change_tc_s: float = 0.0
    profile: WindProfile = field(default_factory=WindProfile)


def wind_towards_enu(speed_m_s: float, from_deg: float, up_deg: float = 0.0
                     ) -> tuple[float, float, float]:
    """ENU velocity of a wind of this speed coming from this compass bearing (0 north, 90
    east), tilted up_deg above the horizontal (an updraft)."""
    b, u = math.radians(from_deg), math.radians(up_deg)
    horizontal = speed_m_s * math.cos(u)
    return (-horizontal * math.sin(b), -horizontal * math.cos(b), speed_m_s * math.sin(u))


TURBULENCE_CORRELATION_S = 50.0 / 1200.0
"""ArduPilot's SITL turbulence: an IIR of 0.98 per physics step at 1200 Hz (its std is
SIM_WIND_TURB), a new random azimuth every step: close to white noise."""


@dataclass
class WindModel:
    """Mean wind (ENU m/s, at full strength) shaped by a height profile, with changes taking
    effect over change_tc_s, plus ArduPilot-like turbulence (turbulence_m_s) and slower seeded
    gusts (a first-order Gauss-Markov process per axis, gust_m_s)."""

    mean_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0
    """Standard deviation of the gust on each horizontal axis (vertical: a third of it)."""
    correlation_s: float = 3.0
    seed: int = 0
    turbulence_m_s: float = 0.0
    change_tc_s: float = 0.0
    """Time constant over which a new mean takes effect (ArduPilot's SIM_WIND_TC)."""
    profile: WindProfile = field(default_factory=WindProfile)
    _gust: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)
    _turbulence: np.ndarray = field(default_factory=lambda: np.zeros(2), repr=False)
    _active: tuple[float, float, float] | None = field(default=None, repr=False)
    _rng: np.random.Generator | None = field(default=None, repr=False)

    def set_field(self, wind: WindField) -> None:
        """A new mean wind and its shaping: reached over change_tc_s from the current one."""
        self.mean_enu, self.turbulence_m_s = wind.mean_enu, wind.turbulence_m_s
        self.change_tc_s, self.profile = wind.change_tc_s, wind.profile

    def sample(self, dt: float, height_m: float = math.inf) -> np.ndarray:
        """Wind for the next step of `dt` seconds at this height above home."""
        tx, ty, tz = (float(v) for v in self.mean_enu)  # plain floats: called every step
        if self._active is None or self.change_tc_s <= 0.0:
            ax, ay, az = tx, ty, tz
        else:
            k = min(1.0, dt / self.change_tc_s)
            px, py, pz = self._active
            ax, ay, az = px + (tx - px) * k, py + (ty - py) * k, pz + (tz - pz) * k
        self._active = (ax, ay, az)
        if self.profile.kind != "none":
            speed = math.sqrt(ax * ax + ay * ay + az * az)
            if speed > 0.0:
                k = self.profile.scale(speed, height_m) / speed
                ax, ay, az = ax * k, ay * k, az * k
        wind = np.array((ax, ay, az))
        if self.gust_m_s <= 0.0 and self.turbulence_m_s <= 0.0:
            return wind
        if self._rng is None:
            self._rng = np.random.default_rng(self.seed)
        if self.gust_m_s > 0.0:
            a = math.exp(-dt / self.correlation_s)
            sigma = self.gust_m_s * np.array((1.0, 1.0, 1.0 / 3.0))
            self._gust = a * self._gust + math.sqrt(1.0 - a * a) * sigma * \
                self._rng.standard_normal(3)
            wind = wind + self._gust
        if self.turbulence_m_s > 0.0:
            a = math.exp(-dt / TURBULENCE_CORRELATION_S)
            self._turbulence = a * self._turbulence + math.sqrt(1.0 - a * a) * \
                self.turbulence_m_s * self._rng.standard_normal(2)
            azimuth = self._rng.uniform(0.0, 2.0 * math.pi)
            horizontal, vertical = self._turbulence
            wind = wind + np.array((math.cos(azimuth) * horizontal,
                                    math.sin(azimuth) * horizontal, vertical))
        return wind


@dataclass
class GaussMarkov:
    """A seeded first-order Gauss-Markov process per ENU axis (std, correlation time)."""

    std: tuple[float, float, float]
    correlation_s: tuple[float, float, float]
    seed: int = 0
    high_pass_s: float | None = None
    """Less its own low-pass over this time: no lasting bias (its integral stays bounded)."""
    _value: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)
    _low: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)
    _rng: np.random.Generator | None = field(default=None, repr=False)

    def sample(self, dt: float) -> np.ndarray:
        if self._rng is None:
            self._rng = np.random.default_rng(self.seed)
        a = np.exp(-dt / np.asarray(self.correlation_s))
        noise = np.sqrt(1.0 - a * a) * np.asarray(self.std) * self._rng.standard_normal(3)
        self._value = a * self._value + noise
        if self.high_pass_s is None:
            return self._value
        self._low = self._low + (self._value - self._low) * min(1.0, dt / self.high_pass_s)
        return self._value - self._low


def max_airspeed(params: VehicleParams) -> float:
    """The fastest airspeed: where the drag takes all the tilt limit allows (a headwind
    beyond it pushes the vehicle back); inf without drag."""
    a, b = params.drag_linear_1_s, params.drag_quadratic_1_m
    pull = GRAVITY_M_S2 * math.tan(params.max_tilt_rad)
    if b > 0.0:
        return (-a + math.sqrt(a * a + 4.0 * b * pull)) / (2.0 * b)
    return pull / a if a > 0.0 else math.inf


def drag_accel_enu(state: VehicleState, params: VehicleParams) -> tuple[float, float]:
    """The horizontal acceleration the drag takes from the vehicle (its tilt holds it),
    against the airspeed (the state's velocity less the wind its autopilot compensates)."""
    air_x = float(state.velocity_enu[0] - state.wind_estimate_enu[0])
    air_y = float(state.velocity_enu[1] - state.wind_estimate_enu[1])
    air = math.hypot(air_x, air_y)
    if air < 1e-9:
        return 0.0, 0.0
    drag = params.drag_linear_1_s * air + params.drag_quadratic_1_m * air * air
    return -drag * air_x / air, -drag * air_y / air


def with_limits(params: VehicleParams, **limits: float | VelocityLoop | None) -> VehicleParams:
    """A copy with some limits replaced (ignores None values)."""
    changes: dict[str, Any] = {k: v for k, v in limits.items() if v is not None}
    return replace(params, **changes)
