"""Where the vehicle is told to go each physics step: `Guidance` (hold, goto, takeoff, land,
RTL, offboard / guided setpoints, the straight-leg follower) and the `MissionExecutor` that
flies the stored mission through it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .core import AutopilotCore
from .flavors import ARDUPILOT_CORNER_RADIUS_M, LAND, MISSION, OFFBOARD, TAKEOFF
from .mission import Item, MissionServer
from .vehicle import HOLD as HOLD_COMMAND
from .vehicle import Command, wrap_angle

SETPOINT_WALL_FLOOR_S = 0.25
"""Wall seconds without a setpoint a sped-up stub needs before offboard counts as lost (see
Guidance.setpoints_lost); the real autopilots run at speedup 1, where 0.5 s is 0.5 s."""
STOPPED_M_S = 0.6
"""Where a mission stops (a hold, a reversal, its end), a waypoint counts as reached once
within its acceptance radius and slower than this."""
CORNER_RADIUS_M = ARDUPILOT_CORNER_RADIUS_M
"""The arc a flavor that sweeps its corners turns on."""
TURN_RADIUS_SHARE = 0.3
"""Share of the acceptance radius at which a flavor that turns within it (PX4) starts the next
leg: its trajectory setpoint reaches the radius first, ahead of the vehicle (fitted to the
real one's turns: docs/autopilots.md#px4-mission-mode)."""
LEG_CROSS_TRACK_GAIN_1_S = 1.5
"""How hard the waypoint follower pulls back onto the line between waypoints."""
NAV_WITH_POSITION = {mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_UNLIM,
                     mavlink.MAV_CMD_NAV_LOITER_TURNS, mavlink.MAV_CMD_NAV_LOITER_TIME,
                     mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TO_ALT}


@dataclass
class Setpoint:
    """The last offboard / guided setpoint (ENU; None: not set by it)."""

    position: tuple[float, float, float] | None
    velocity: tuple[float, float, float] | None
    yaw: float | None
    yaw_rate: float | None
    t: float


@dataclass
class Leg:
    """The mission (or RTL / land) leg being flown."""

    kind: str  # goto | takeoff | land | rtl | wait
    seq: int
    target: tuple[float, float, float] | None = None
    radius_m: float = 1.0
    hold_s: float = 0.0
    forever: bool = False
    yaw: float | None = None
    phase: str = ""
    arrived_t: float | None = None
    altitude: float = 0.0
    origin: tuple[float, float, float] | None = None
    """Start of a waypoint leg: autopilots fly the straight line from the previous waypoint."""
    end_speed_m_s: float = 0.0
    """Speed to arrive with: 0 before a stop, more where the next leg goes on straight."""
    sweep_m: float = 0.0
    """How far before (and after) the waypoint a flavor that sweeps its corners leaves the
    legs for its arc."""
    ref_speed: float | None = None
    ref_accel: float = 0.0
    ref_lead_m: float = 0.0
    """The leg's S-curve: speed and acceleration along it (None: not begun), how far ahead of
    the vehicle it is."""


class Guidance:
    """Hold, goto, takeoff, land, RTL and setpoint following, with what they remember."""

    def __init__(self, core: AutopilotCore) -> None:
        self.core = core
        self.hold_point: tuple[float, float, float] | None = None
        self.hold_yaw = 0.0
        self.takeoff_z: float | None = None
        self.rtl: Leg | None = None
        self.land: Leg | None = None
        self.setpoint: Setpoint | None = None
        self.last_setpoint_t: float | None = None
        self.last_setpoint_gcs_t: float | None = None
        """When it came on the ground stations' clock (core.gcs_now: wall time when sped up)."""
        self.speed_override: float | None = None
        """DO_CHANGE_SPEED's, until the mission changes."""

    def hold_here(self) -> None:
        self.hold_point = self.core.here()
        self.hold_yaw = self.core.vehicle.yaw_rad

    def hold_setpoint(self) -> None:
        """A setpoint that holds the hold point (GUIDED with nothing else to do)."""
        self.setpoint = Setpoint(self.hold_point, None, None, None, self.core.t)

    def stop(self) -> None:
        """Disarmed: forget every leg."""
        self.takeoff_z = None
        self.land = None
        self.rtl = None
        self.hold_point = None

    def mode_changed(self, previous: str, behaviour: str) -> None:
        """Leave the previous behaviour's legs and hold here until the new one says more."""
        self.hold_here()
        self.rtl = None
        if behaviour != LAND or previous == MISSION:
            self.land = None
        if behaviour != TAKEOFF:
            self.takeoff_z = None
        if behaviour == OFFBOARD and self.core.flavor.offboard_holds_on_entry:
            self.hold_setpoint()

    def reposition(self, target: tuple[float, float, float], yaw: float | None) -> None:
        """DO_REPOSITION: a GUIDED position target, else the loiter point moves."""
        if self.core.behaviour == OFFBOARD:
            self.setpoint = Setpoint(target, None, yaw, None, self.core.t)
        else:
            self.hold_point = target
            self.hold_yaw = self.core.vehicle.yaw_rad if yaw is None else yaw

    def change_speed(self, speed_type: float, speed: float) -> None:
        if speed_type in (2.0, 3.0):  # climb / descent speed: the vertical limits stay
            return
        if math.isfinite(speed) and speed > 0:
            self.speed_override = min(speed, self.core.vparams.max_speed_m_s)
        elif speed == -1 or speed == -2:
            self.speed_override = None

    def store_setpoint(self, position: tuple | None, velocity: tuple | None, mask: int,
                       yaw_ned: float, yaw_rate_ned: float) -> None:
        yaw = None
        if not mask & 1024 and math.isfinite(yaw_ned):
            yaw = wrap_angle(math.pi / 2 - yaw_ned)
        yaw_rate = None
        if not mask & 2048 and math.isfinite(yaw_rate_ned):
            yaw_rate = -yaw_rate_ned
        self.setpoint = Setpoint(position, velocity, yaw, yaw_rate, self.core.t)
        self.last_setpoint_t = self.core.t
        self.last_setpoint_gcs_t = self.core.gcs_now()
        if self.core.flavor.takeoff_mode is None:  # a setpoint ends a GUIDED takeoff
            self.takeoff_z = None

    def setpoints_lost(self, timeout_s: float) -> bool:
        """No setpoint for timeout_s of simulated time and, when sped up, for at least
        SETPOINT_WALL_FLOOR_S of the ground station's own clock: at speedup 10, PX4's 0.5 s is
        50 ms of wall time, which a busy ground station's loop stalls for without losing
        anything (its stream runs in vehicle time)."""
        last, last_gcs = self.last_setpoint_t, self.last_setpoint_gcs_t
        if last is None or last_gcs is None:
            return True
        if self.core.t - last <= timeout_s:
            return False
        return self.core.gcs_clock is None or \
            self.core.gcs_now() - last_gcs > SETPOINT_WALL_FLOOR_S

    def finish_takeoff(self) -> None:
        """At the takeoff altitude: hold there (TAKEOFF: in the hold mode)."""
        core = self.core
        if not (self.takeoff_z is not None and core.behaviour in (TAKEOFF, OFFBOARD) and
                core.vehicle.position_enu[2] >= self.takeoff_z - 0.3):
            return
        x, y, z = core.here()
        self.hold_point = (x, y, max(z, self.takeoff_z))
        self.takeoff_z = None
        if core.behaviour == TAKEOFF:
            core.mode = core.flavor.hold_mode
        else:  # ArduPilot GUIDED: hold the takeoff altitude until told otherwise
            self.hold_setpoint()

    # -- commands ---------------------------------------------------------------------
    def hold_command(self) -> Command:
        if self.hold_point is None:
            self.hold_here()
        return Command(position_enu=self.hold_point, yaw_rad=self.hold_yaw)

    def cruise_m_s(self) -> float:
        if self.speed_override is not None:
            return self.speed_override
        return self.core.flavor.cruise_m_s(self.core.params)

    def goto(self, target: tuple[float, float, float], yaw: float | None = None,
             speed: float | None = None) -> Command:
        """Fly to a point facing the direction of travel (unless given a yaw)."""
        x, y, _ = self.core.vehicle.position_enu
        if yaw is None:
            dx, dy = target[0] - x, target[1] - y
            yaw = math.atan2(dy, dx) if math.hypot(dx, dy) > 2.0 else self.hold_yaw
            self.hold_yaw = yaw
        return Command(position_enu=target, yaw_rad=yaw,
                       speed_m_s=self.cruise_m_s() if speed is None else speed)

    def takeoff_command(self) -> Command:
        if self.takeoff_z is None:
            self.takeoff_z = self.core.home_z() + \
                self.core.flavor.default_takeoff_alt_m(self.core.params)
        if self.hold_point is None:
            self.hold_here()
        assert self.hold_point is not None  # set by hold_here
        x, y, _ = self.hold_point
        return Command(position_enu=(x, y, self.takeoff_z), yaw_rad=self.hold_yaw)

    def offboard_command(self) -> Command:
        core = self.core
        if self.takeoff_z is not None:  # a GUIDED takeoff, until a setpoint comes
            return self.takeoff_command()
        sp = self.setpoint
        hold_s = core.flavor.velocity_hold_s(core.params)
        if hold_s is not None and sp is not None and sp.position is None and \
                core.t - sp.t > hold_s:
            self.hold_here()
            self.hold_setpoint()
            sp = self.setpoint
        if sp is None:
            return self.hold_command()
        yaw, yaw_rate = sp.yaw, sp.yaw_rate
        if yaw is None and yaw_rate is None:
            if core.flavor.faces_travel_without_yaw:
                vx, vy = (sp.velocity or (0.0, 0.0, 0.0))[:2]
                if sp.position is not None and math.hypot(vx, vy) < 0.5:
                    x, y, _ = core.vehicle.position_enu
                    vx, vy = sp.position[0] - x, sp.position[1] - y
                if math.hypot(vx, vy) > 0.5:
                    self.hold_yaw = math.atan2(vy, vx)
            yaw = self.hold_yaw
        else:
            self.hold_yaw = core.vehicle.yaw_rad
        return Command(velocity_enu=sp.velocity, position_enu=sp.position, yaw_rad=yaw,
                       yaw_rate_rad_s=yaw_rate, offboard=sp.position is None)

    def land_leg(self) -> Leg:
        if self.land is None:
            self.land = Leg("land", -1, self.core.here(), phase="descend")
        return self.land

    def land_command(self, leg: Leg) -> Command:
        core = self.core
        x, y, z = core.here()
        assert leg.target is not None  # a land leg has one (land_leg, rtl_command)
        tx, ty, tz = leg.target
        if leg.phase == "approach":
            if math.hypot(tx - x, ty - y) > 1.0:
                return self.goto((tx, ty, tz))
            leg.phase = "descend"
        height = z - core.grid.height_at(x, y)
        slow, fast = core.flavor.land_speeds_m_s(core.params)
        speed = fast if height > 10.0 else slow
        return Command(position_enu=(tx, ty, z), velocity_enu=(0.0, 0.0, -speed),
                       yaw_rad=self.hold_yaw)

    def rtl_leg(self) -> Leg:
        core = self.core
        if self.rtl is None:
            x, y, z = core.here()
            hx, hy, hz = core.home_enu or (x, y, z)
            climb_to = hz + core.flavor.return_altitude_m(core.params, math.hypot(hx - x, hy - y),
                                                          z - hz)
            self.rtl = Leg("rtl", -1, (hx, hy, hz), altitude=climb_to, phase="climb")
            if core.vehicle.on_ground or math.hypot(hx - x, hy - y) < 1.0:
                self.rtl.phase = "land"
        return self.rtl

    def rtl_command(self, leg: Leg) -> Command:
        x, y, z = self.core.here()
        assert leg.target is not None  # an rtl leg has one (rtl_leg)
        hx, hy, _ = leg.target
        if leg.phase == "climb":
            if z < leg.altitude - 0.5:
                return Command(position_enu=(x, y, leg.altitude), yaw_rad=self.hold_yaw)
            leg.phase = "return"
            self.hold_point = None
        if leg.phase == "return":
            if math.hypot(hx - x, hy - y) > 1.0 or \
                    math.hypot(*self.core.vehicle.velocity_enu[:2]) > 0.5:
                return self.goto((hx, hy, leg.altitude))
            leg.phase = "land"
            self.land = Leg("land", -1, (hx, hy, leg.altitude), phase="descend")
        return self.land_command(self.land_leg())

    def follow_leg(self, leg: Leg) -> Command:
        """Fly the straight line origin -> target at cruise speed (horizontal, as
        DO_CHANGE_SPEED sets it), within the vertical limits, braking to the end speed, with
        a cross-track correction back onto the line."""
        assert leg.target is not None and leg.origin is not None
        p = self.core.vehicle.position_enu
        a = np.asarray(leg.origin, dtype=float)
        b = np.asarray(leg.target, dtype=float)
        line = b - a
        length = float(np.linalg.norm(line))
        if length < 1e-6:
            return self.goto(leg.target, leg.yaw)
        u = line / length
        along = float(np.clip(np.dot(p - a, u), 0.0, length))
        # The trajectory's point never runs past the waypoint (it converges there): a vehicle
        # that overshot a short leg is led back to it, not held past it (district-21: 4 m past
        # a 1 m leg, frozen by MPC_XY_ERR_MAX's stretch for 500 s).
        leg.ref_lead_m = min(leg.ref_lead_m, length - float(np.dot(p - a, u)))
        closest = a + along * u
        run = math.hypot(u[0], u[1])
        speed = self.cruise_m_s() / run if run > 1e-6 else math.inf
        vp = self.core.vparams
        if abs(u[2]) > 1e-9:
            speed = min(speed, (vp.max_climb_m_s if u[2] > 0 else vp.max_descent_m_s) / abs(u[2]))
        remaining = max(length - along - leg.sweep_m, 0.0)  # to where its arc begins
        flavor, params = self.core.flavor, self.core.params
        accel = vp.max_accel_m_s2 / run if run > 1e-6 else math.inf
        if abs(u[2]) > 1e-9:  # along a climb or descent, the vertical acceleration limit too
            accel = min(accel, flavor.vertical_accel_m_s2(params, u[2] > 0) / abs(u[2]))
        speed = min(speed, flavor.leg_speed_cap_m_s(params, length, accel))
        flown = float(np.dot(self.core.vehicle.velocity_enu, u))
        speed = self._s_curve(leg, speed, remaining, flown, flavor.leg_jerk_m_s3(params), accel)
        speed = max(speed, min(0.5, remaining))  # creep the last metres onto the waypoint
        if not flavor.legs_through_velocity_loop:  # its position loop keeps it on the S-curve
            speed += leg.ref_accel * vp.tau_s  # (the acceleration fed past the vehicle's lag)
        else:  # the position loop pulls it towards the trajectory's point, ahead or behind
            speed += flavor.trajectory_gain_1_s(params) * leg.ref_lead_m
        velocity = speed * u + LEG_CROSS_TRACK_GAIN_1_S * (closest - p)
        yaw = leg.yaw
        if yaw is None:
            yaw = math.atan2(u[1], u[0]) if run > 0.1 else self.hold_yaw
            self.hold_yaw = yaw
        vx, vy, vz = velocity
        return Command(velocity_enu=(float(vx), float(vy), float(vz)), yaw_rad=yaw,
                       offboard=self.core.flavor.legs_through_velocity_loop, auto_limits=True)

    def _s_curve(self, leg: Leg, cruise: float, remaining: float, flown: float, jerk: float,
                 accel: float) -> float:
        """The leg's speed one step on, its acceleration changing by at most `jerk` (PX4's
        VelocitySmoothing, ArduPilot's SCurve): towards cruise or the flavor's braking speed,
        aiming less what the acceleration it has adds while ramped down (no overshoot). It
        begins at the speed flown along the leg."""
        dt = self.core.dt
        if leg.ref_speed is None:
            leg.ref_speed, leg.ref_accel = max(flown, 0.0), 0.0
        v, a = leg.ref_speed, leg.ref_accel
        # PX4 stretches its trajectory's time while the vehicle trails it (MPC_XY_ERR_MAX)
        err_max = self.core.flavor.trajectory_error_max_m(self.core.params)
        if err_max is not None and err_max > 0:
            dt *= 1.0 - min(max(leg.ref_lead_m / err_max, 0.0), 1.0)
        leg.ref_lead_m += v * dt - flown * self.core.dt
        target = min(cruise, self.core.flavor.brake_speed_m_s(
            self.core.params, remaining, leg.end_speed_m_s, accel, v, a))
        error = target - v - a * abs(a) / (2.0 * jerk)
        wanted = math.copysign(min(accel, math.sqrt(2.0 * jerk * abs(error))), error)
        a += min(max(wanted - a, -jerk * dt), jerk * dt)
        leg.ref_accel = a
        leg.ref_speed = max(v + a * dt, 0.0)
        return leg.ref_speed


class MissionExecutor:
    """Flies the stored mission item by item and reports its progress (MISSION_CURRENT,
    MISSION_ITEM_REACHED)."""

    def __init__(self, core: AutopilotCore, guidance: Guidance, missions: MissionServer) -> None:
        self.core = core
        self.guidance = guidance
        self.missions = missions
        self.seq = self.first_seq()
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self.leg: Leg | None = None
        self._total_shown = 0
        self.ready_t = 0.0
        """When the last uploaded mission becomes active (PX4: about 1 s after its ACK)."""
        self._jumps_done: dict[int, int] = {}
        self._reached_repeat: tuple[int, int, float] | None = None
        self._carried: tuple[float, float] | None = None
        """The S-curve of a leg left in motion (a corner passed), for the next leg."""

    def first_seq(self) -> int:
        return 1 if self.core.flavor.home_at_seq0 else 0

    def items(self) -> list[Item]:
        return self.missions.items()

    def has_mission(self) -> bool:
        return len(self.items()) > self.first_seq()

    def total(self) -> int:
        count = len(self.items())
        return max(count - 1, 0) if self.core.flavor.home_at_seq0 else count

    # -- progress messages ------------------------------------------------------------
    def current_message(self) -> Any:
        core = self.core
        if core.t >= self.ready_t:
            self._total_shown = self.total()
        total = self._total_shown
        if total == 0:
            total = core.flavor.no_mission_total
        mission_mode = 1 if core.behaviour == MISSION else 2
        return core.mav.mission_current_encode(self.seq, total, self.mission_state, mission_mode)

    def send_current(self) -> None:
        self.core.send(self.current_message(), None)

    def repeat_reached(self) -> None:
        """PX4 repeats MISSION_ITEM_REACHED about once a second."""
        core = self.core
        if self._reached_repeat is not None and core.t >= self._reached_repeat[2]:
            seq, left, _ = self._reached_repeat
            core.send(core.mav.mission_item_reached_encode(seq), None)
            self._reached_repeat = (seq, left - 1, core.t + 1.0) if left > 1 else None

    # -- mission changes from outside -------------------------------------------------
    def changed(self) -> None:
        """A new mission (or none) was uploaded."""
        self.ready_t = self.core.t + self.core.flavor.mission_activation_s
        flying = self.mission_state == mavlink.MISSION_STATE_ACTIVE and \
            self.core.behaviour == MISSION
        if flying and self.core.flavor.keeps_seq_on_upload and self.seq < len(self.items()):
            self.leg = None
            # Copter re-initialises its waypoint controller: the leg's S-curve starts from rest
            # while the vehicle still flies (the real one slowed 8.06 -> 2.54 m/s, env2).
            self._carried = (0.0, 0.0)
            self.guidance.speed_override = None
            self.send_current()
            return
        self.seq = self.first_seq()
        self.leg = None
        self._jumps_done.clear()
        self.guidance.speed_override = None
        self.mission_state = (mavlink.MISSION_STATE_NOT_STARTED if self.has_mission()
                              else mavlink.MISSION_STATE_NO_MISSION)

    def set_current(self, seq: int) -> bool:
        items = self.items()
        if not 0 <= seq < len(items):
            return False
        if self.core.flavor.home_at_seq0:
            seq = max(seq, 1)
        self.seq = seq
        self.leg = None
        self._jumps_done.clear()
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
            self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self.send_current()
        return True

    def restart_if_done(self) -> None:
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
            self.rewind()
        self.leg = None
        self.guidance.land = None
        self.core.landing_done = False

    def rewind(self) -> None:
        self.seq = self.first_seq()
        self._jumps_done.clear()
        self.mission_state = mavlink.MISSION_STATE_NOT_STARTED

    def pause(self) -> None:
        if self.mission_state == mavlink.MISSION_STATE_ACTIVE:
            self.mission_state = mavlink.MISSION_STATE_PAUSED
            self.leg = None

    def touchdown(self) -> None:
        """Landed: a land or RTL item is reached, and the mission is over."""
        self.core.landing_done = True
        leg = self.leg
        if leg is not None and leg.kind in ("land", "rtl"):
            self.core.send(self.core.mav.mission_item_reached_encode(leg.seq), None)
            self.leg = None
            self.seq = leg.seq
            self.complete()

    # -- flying it ----------------------------------------------------------------------
    def command(self) -> Command:
        core, g = self.core, self.guidance
        if self.mission_state in (mavlink.MISSION_STATE_COMPLETE,
                                  mavlink.MISSION_STATE_NO_MISSION):
            if g.land is not None:
                return g.land_command(g.land)
            return g.hold_command()
        if self.mission_state != mavlink.MISSION_STATE_ACTIVE:
            self.mission_state = mavlink.MISSION_STATE_ACTIVE
        if self.leg is None:
            self._load_leg()
            if self.leg is None:
                return g.hold_command()
        leg = self.leg
        x, y, z = core.here()
        ground = core.vehicle.on_ground
        if ground and leg.kind not in ("takeoff", "land") and not core.landing_done:
            if not core.flavor.mission_climbs_by_itself:
                return HOLD_COMMAND  # it leaves the ground only with a takeoff item
            if g.takeoff_z is None:
                g.takeoff_z = core.home_z() + core.flavor.default_takeoff_alt_m(core.params)
        if g.takeoff_z is not None and leg.kind != "takeoff":
            if z < g.takeoff_z - 0.5:
                g.hold_point = g.hold_point or (x, y, z)
                return Command(position_enu=(g.hold_point[0], g.hold_point[1], g.takeoff_z),
                               yaw_rad=g.hold_yaw)
            g.takeoff_z = None
        if leg.kind == "takeoff":
            if g.hold_point is None or ground:
                g.hold_point = (x, y, z)
            if z >= leg.altitude - 0.5:
                g.hold_point = (x, y, leg.altitude)
                self._reached(leg)
            return Command(position_enu=(g.hold_point[0], g.hold_point[1],
                                         max(leg.altitude, z)), yaw_rad=g.hold_yaw)
        if leg.kind == "goto":
            assert leg.target is not None
            speed = math.hypot(*core.vehicle.velocity_enu[:2])
            if leg.arrived_t is None and self._arrived(leg, (x, y, z)) and \
                    (leg.end_speed_m_s > 0 or speed < STOPPED_M_S):
                leg.arrived_t = core.t
            if leg.arrived_t is not None and not leg.forever and \
                    core.t - leg.arrived_t >= leg.hold_s:
                self._reached(leg)
                if leg.end_speed_m_s > 0 and self.mission_state == mavlink.MISSION_STATE_ACTIVE:
                    # Passing through: the next leg flies this very step (a step of the
                    # automatic modes' position law would drop the velocity loop's integral).
                    return self.command()
            if leg.origin is not None and leg.arrived_t is None:
                return g.follow_leg(leg)
            return g.goto(leg.target, leg.yaw)
        if leg.kind == "wait":
            leg.arrived_t = core.t if leg.arrived_t is None else leg.arrived_t
            if core.t - leg.arrived_t >= leg.hold_s:
                self._reached(leg)
            return g.hold_command()
        if leg.kind == "land":
            g.land = leg
            return g.land_command(leg)
        return g.rtl_command(g.rtl_leg())

    def _load_leg(self) -> None:
        """Execute DO items up to the next NAV item and make it the current leg."""
        core = self.core
        items = self.items()
        for _ in range(4 * len(items) + 4):
            if self.seq < self.first_seq():
                self.seq = self.first_seq()
            if self.seq >= len(items):
                self.complete()
                return
            item = items[self.seq]
            cmd = item.command
            if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
                self.guidance.change_speed(item.param1, item.param2)
            elif cmd == mavlink.MAV_CMD_DO_JUMP:
                done = self._jumps_done.get(item.seq, 0)
                if item.param2 < 0 or done < item.param2:
                    self._jumps_done[item.seq] = done + 1
                    self.seq = int(item.param1)
                    continue
            elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
                z = core.item_position(item)[2]
                self.leg = Leg("takeoff", item.seq, altitude=z, yaw=self._item_yaw(item))
            elif cmd == mavlink.MAV_CMD_NAV_LAND:
                target = core.item_position(item)
                self.leg = Leg("land", item.seq, (target[0], target[1],
                                                 float(core.vehicle.position_enu[2])),
                               phase="approach")
            elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self.guidance.rtl = None
                self.leg = Leg("rtl", item.seq)
            elif cmd in NAV_WITH_POSITION:
                hold = item.param1 if cmd in (mavlink.MAV_CMD_NAV_WAYPOINT,
                                              mavlink.MAV_CMD_NAV_LOITER_TIME) else 0.0
                target = core.item_position(item)
                self.leg = Leg("goto", item.seq, target, self._acceptance_m(item),
                               max(hold, 0.0), forever=cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM,
                               yaw=self._item_yaw(item), origin=self._leg_origin(),
                               end_speed_m_s=0.0 if hold > 0 else
                               self._corner_speed(target, item.seq))
                if self.leg.end_speed_m_s > 0 and core.flavor.sweeps_corners:
                    self.leg.sweep_m = self._sweep_m(target, item.seq)
                if self._carried is not None:  # the corner's speed goes on into this leg
                    self.leg.ref_speed, self.leg.ref_accel = self._carried
            elif cmd == mavlink.MAV_CMD_NAV_DELAY:
                self.leg = Leg("wait", item.seq, hold_s=max(item.param1, 0.0))
            if self.leg is not None:
                self._carried = None
                self.send_current()
                return
            self.seq += 1
        self.complete()  # a jump loop without any NAV item

    def _arrived(self, leg: Leg, here: tuple[float, float, float]) -> bool:
        """Within the leg's arrival distance, or (passing through) within its acceptance
        radius and past the waypoint: a vehicle off the line still turns there."""
        assert leg.target is not None
        distance = math.dist(here, leg.target)
        if distance <= self._arrival_m(leg):
            return True
        if leg.origin is None or leg.end_speed_m_s <= 0 or distance > leg.radius_m:
            return False
        return float(np.dot(np.subtract(here, leg.target),
                            np.subtract(leg.target, leg.origin))) >= 0.0

    def _arrival_m(self, leg: Leg) -> float:
        """Where a leg ends: its arc's start, its acceptance radius, or, where the flavor turns
        on within it, the vehicle's place when its own setpoint, ahead, reaches that."""
        if leg.sweep_m > 0:
            return max(leg.radius_m, leg.sweep_m)
        if leg.end_speed_m_s > 0 and not self.core.flavor.sweeps_corners:
            return leg.radius_m * TURN_RADIUS_SHARE
        return leg.radius_m

    def _acceptance_m(self, item: Item) -> float:
        if item.param2 > 0 and item.command == mavlink.MAV_CMD_NAV_WAYPOINT:
            return item.param2
        return self.core.flavor.acceptance_m(self.core.params)

    def _item_yaw(self, item: Item) -> float | None:
        yaw_deg = item.param4
        if item.command != mavlink.MAV_CMD_NAV_WAYPOINT or not math.isfinite(yaw_deg) \
                or not self.core.flavor.follows_item_yaw:
            return None
        return wrap_angle(math.pi / 2 - math.radians(yaw_deg))

    def _leg_origin(self) -> tuple[float, float, float]:
        """The previous waypoint if the vehicle is near it (it was just accepted), else here."""
        here = self.core.here()
        held = self.guidance.hold_point
        if held is not None and math.dist(held, here) <= 5.0 + CORNER_RADIUS_M:
            return held
        return here

    def _corner_speed(self, target: tuple[float, float, float], seq: int) -> float:
        """Speed at `target`: as the flavor turns there (cruise straight on, 0 for a stop)."""
        items = self.items()
        origin = self._leg_origin()
        for item in items[seq + 1:]:
            if item.command in NAV_WITH_POSITION:
                after = self.core.item_position(item)
                incoming = np.subtract(target, origin)
                outgoing = np.subtract(after, target)
                norms = np.linalg.norm(incoming) * np.linalg.norm(outgoing)
                if norms < 1e-9:
                    return 0.0
                turn = math.acos(max(-1.0, min(1.0, float(np.dot(incoming, outgoing) / norms))))
                flavor, params = self.core.flavor, self.core.params
                accel = self.core.vparams.max_accel_m_s2
                return min(flavor.corner_speed_m_s(params, turn, self.guidance.cruise_m_s(), accel),
                           flavor.leg_speed_cap_m_s(params, float(np.linalg.norm(incoming)), accel),
                           flavor.leg_speed_cap_m_s(params, float(np.linalg.norm(outgoing)), accel))
            if item.command >= 16 and item.command < 100:  # another NAV item: land, RTL...
                return 0.0
        return 0.0

    def _next_position(self, seq: int) -> tuple[float, float, float] | None:
        for item in self.items()[seq + 1:]:
            if item.command in NAV_WITH_POSITION:
                return self.core.item_position(item)
            if 16 <= item.command < 100:
                return None
        return None

    def _sweep_m(self, target: tuple[float, float, float], seq: int) -> float:
        """Where the arc of CORNER_RADIUS_M between the legs at target leaves them: R tan of
        half the turn, at most half of either leg."""
        after = self._next_position(seq)
        if after is None:
            return 0.0
        incoming = np.subtract(target, self._leg_origin())
        outgoing = np.subtract(after, target)
        a, b = float(np.linalg.norm(incoming)), float(np.linalg.norm(outgoing))
        if a < 1e-6 or b < 1e-6:
            return 0.0
        turn = math.acos(max(-1.0, min(1.0, float(np.dot(incoming, outgoing)) / (a * b))))
        return min(CORNER_RADIUS_M * math.tan(0.5 * min(turn, math.radians(150))), 0.5 * a, 0.5 * b)

    def _reached(self, leg: Leg) -> None:
        core, g = self.core, self.guidance
        core.send(core.mav.mission_item_reached_encode(leg.seq), None)
        if core.flavor.reached_repeats:
            self._reached_repeat = (leg.seq, core.flavor.reached_repeats, core.t + 1.0)
        g.hold_here()
        self._carried = (leg.ref_speed, leg.ref_accel) if leg.end_speed_m_s > 0 and \
            leg.ref_speed is not None else None
        if leg.kind == "goto" and leg.target is not None:
            g.hold_point = leg.target  # loiter at the item, not where it was accepted
            after = self._next_position(leg.seq) if leg.sweep_m > 0 else None
            if after is not None:  # the next leg begins where the arc meets it
                way = np.subtract(after, leg.target)
                hx, hy, hz = np.add(leg.target, way * leg.sweep_m / float(np.linalg.norm(way)))
                g.hold_point = (float(hx), float(hy), float(hz))
        self.leg = None
        self.seq += 1
        if self.seq >= len(self.items()):
            self.seq = len(self.items()) - 1
            self.complete()
        else:
            self.send_current()

    def complete(self) -> None:
        core, g = self.core, self.guidance
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
            return
        self.mission_state = mavlink.MISSION_STATE_COMPLETE
        self.seq = max(len(self.items()) - 1, self.first_seq())
        self.leg = None
        self.send_current()
        if g.land is not None or core.vehicle.on_ground:
            return
        if g.hold_point is None:
            g.hold_here()
        if core.flavor.mission_finished_text is not None:
            core.statustext(mavlink.MAV_SEVERITY_INFO, core.flavor.mission_finished_text)
            core.mode = core.flavor.hold_mode
