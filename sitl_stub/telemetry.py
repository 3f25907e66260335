"""Telemetry: each link's stream schedule and the encoders of everything the vehicle reports.

LOCAL_POSITION_NED reports the map's ENU as NED (north = y, east = x, down = -z) with the
geodetic origin (GPS_GLOBAL_ORIGIN) at the map origin. HOME_POSITION is where the vehicle was
when its estimator became ready or it last armed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .core import AutopilotCore, LinkState
from .flavors import LAND, MANUAL, MISSION, RTL, TAKEOFF
from .navigation import Guidance, MissionExecutor
from .vehicle import battery_remaining, battery_voltage_v, drag_accel_enu, wrap_angle

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)


class Telemetry:
    """Streams what is due on every link each step; builds each message once per step."""

    def __init__(self, core: AutopilotCore, guidance: Guidance, mission: MissionExecutor) -> None:
        self.core = core
        self.guidance = guidance
        self.mission = mission
        self.boot_epoch_s = time.time()
        self._built: dict[int, Any] = {}

    def add_link(self, link: Any) -> None:
        core = self.core
        if link not in core.links:
            streams = core.flavor.default_streams_hz
            core.links[link] = LinkState({m: 1.0 / hz for m, hz in streams.items()},
                                         {m: core.t for m in streams}, core.t)

    def begin_step(self) -> None:
        """Messages are built afresh for every physics step."""
        self._built.clear()

    def stream(self, link: Any, msg_id: int, interval_s: float) -> None:
        state = self.core.links[link]
        state.intervals[msg_id] = interval_s
        state.due[msg_id] = self.core.t

    def stop_stream(self, link: Any, msg_id: int) -> None:
        state = self.core.links[link]
        state.intervals.pop(msg_id, None)
        state.due.pop(msg_id, None)

    def send_due(self) -> None:
        core = self.core
        t = core.t + 1e-9
        for link, state in core.links.items():
            if state.heartbeat_due <= t:
                core.send(self.build(mavlink.MAVLINK_MSG_ID_HEARTBEAT), link)
                state.heartbeat_due = max(state.heartbeat_due + 1.0, core.t)
            for msg_id, due in state.due.items():
                if due <= t:
                    msg = self.build(msg_id)
                    if msg is not None:
                        core.send(msg, link)
                    interval = state.intervals[msg_id]
                    state.due[msg_id] = due + interval if due + interval > core.t else \
                        core.t + interval

    def build(self, msg_id: int) -> Any:
        """The message of this step (None: nothing to report, such as home before it is set)."""
        msg = self._built.get(msg_id)
        if msg is None:
            msg = self._BUILDERS[msg_id](self)
            self._built[msg_id] = msg
        return msg

    def set_home(self, enu: tuple[float, float, float]) -> None:
        self.core.home_enu = enu
        self.core.send(self.home_position(), None)

    # -- encoders ---------------------------------------------------------------------
    def _time_boot_ms(self) -> int:
        return int(self.core.t * 1000) & 0xFFFFFFFF

    def _heartbeat(self) -> Any:
        core = self.core
        behaviour = core.behaviour
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if behaviour != MANUAL:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if behaviour in (MISSION, RTL, LAND, TAKEOFF):
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if core.flavor.manual_input_in_every_mode or behaviour == MANUAL:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if core.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if core.failsafe is not None:
            status = mavlink.MAV_STATE_CRITICAL
        elif core.armed:
            status = mavlink.MAV_STATE_ACTIVE
        elif core.flavor.boot_state_until_ready and not core.estimator_ready:
            status = mavlink.MAV_STATE_BOOT
        else:
            status = mavlink.MAV_STATE_STANDBY
        return core.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, core.flavor.autopilot, base,
                                         core.flavor.custom_mode(core.mode), status, 3)

    def _sys_status(self) -> Any:
        core = self.core
        health = SENSORS
        if not core.estimator_ready:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        elif not core.armed:
            health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        present, enabled = SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK, SENSORS
        if core.flavor.fence_in_sys_status:  # MAVProxy says "fence breach" without health
            fence = mavlink.MAV_SYS_STATUS_GEOFENCE
            present |= fence
            if core.flavor.fence_rule(core.params) is not None:
                enabled |= fence
            if not core.fence_breached:
                health |= fence
        st, vp = core.vehicle, core.vparams
        volts = battery_voltage_v(st, vp)
        return core.mav.sys_status_encode(
            present, enabled, health, 150,
            int(volts * 1000), int(st.power_w / volts * 100),
            int(round(100 * battery_remaining(st, vp))), 0, 0, 0, 0, 0, 0)

    def _gps_raw_int(self) -> Any:
        core = self.core
        vx, vy, _ = core.vehicle.velocity_enu
        if core.t < min(1.0, core.estimator_delay_s):  # no fix yet
            return core.mav.gps_raw_int_encode(int(core.t * 1e6), mavlink.GPS_FIX_TYPE_NO_FIX,
                                               0, 0, 0, 9999, 9999, 0, 0, 3)
        lat, lon, alt = core.global_now()
        cog = math.degrees(math.atan2(vx, vy)) % 360.0
        return core.mav.gps_raw_int_encode(
            int(core.t * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
            int(round(lon * 1e7)), int(round(alt * 1000)), 80, 120,
            int(math.hypot(vx, vy) * 100), int(cog * 100) % 36000, 12,
            int(round(alt * 1000)), 500, 800, 200, 0, 0)

    def _attitude_angles(self) -> tuple[float, float, float]:
        st = self.core.vehicle
        drag_x, drag_y = drag_accel_enu(st, self.core.vparams) if not st.on_ground else (0, 0)
        ax, ay = st.acceleration_enu[0] - drag_x, st.acceleration_enu[1] - drag_y  # tilt holds both
        c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
        forward, left = c * ax + s * ay, -s * ax + c * ay
        pitch = -math.atan2(forward, 9.81)  # nose down to speed up
        roll = math.atan2(-left, 9.81)      # right wing down to go right
        return roll, pitch, wrap_angle(math.pi / 2 - st.yaw_rad)

    def _attitude(self) -> Any:
        roll, pitch, yaw = self._attitude_angles()
        return self.core.mav.attitude_encode(self._time_boot_ms(), roll, pitch, yaw, 0.0, 0.0,
                                             -self.core.vehicle.yaw_rate_rad_s)

    def _attitude_quaternion(self) -> Any:
        roll, pitch, yaw = self._attitude_angles()
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
        return self.core.mav.attitude_quaternion_encode(self._time_boot_ms(), *q, 0.0, 0.0,
                                                        -self.core.vehicle.yaw_rate_rad_s)

    def _local_position_ned(self) -> Any:
        st = self.core.vehicle
        x, y, z = st.position_enu
        vx, vy, vz = st.velocity_enu
        return self.core.mav.local_position_ned_encode(self._time_boot_ms(), y, x, -z, vy, vx,
                                                       -vz)

    def _global_position_int(self) -> Any:
        core = self.core
        vx, vy, vz = core.vehicle.velocity_enu
        hdg = int(math.degrees(wrap_angle(math.pi / 2 - core.vehicle.yaw_rad)) * 100) % 36000
        if core.flavor.zero_position_until_ready and not core.estimator_ready:
            return core.mav.global_position_int_encode(self._time_boot_ms(), 0, 0, 0, 0,
                                                       0, 0, 0, hdg)
        lat, lon, alt = core.global_now()
        relative = alt - core.home_amsl() if core.home_enu is not None else 0.0
        return core.mav.global_position_int_encode(
            self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000)), int(round(relative * 1000)),
            int(round(vy * 100)), int(round(vx * 100)), int(round(-vz * 100)), hdg)

    def home_position(self) -> Any:
        core = self.core
        hx, hy, hz = core.home_enu if core.home_enu is not None else (0.0, 0.0, 0.0)
        lat, lon, alt = core.geo.to_global(hx, hy, hz)
        return core.mav.home_position_encode(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            hy, hx, -hz, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(core.t * 1e6))

    def _home_position_streamed(self) -> Any:
        return self.home_position() if self.core.home_enu is not None else None

    def _battery_status(self) -> Any:
        st, vp = self.core.vehicle, self.core.vparams
        volts = battery_voltage_v(st, vp)
        cell_mv = int(volts / vp.battery_cells * 1000)
        cells = [cell_mv] * vp.battery_cells + [65535] * (10 - vp.battery_cells)
        remaining = battery_remaining(st, vp)
        current = st.power_w / volts
        used_mah = st.energy_used_wh / volts * 1000
        time_left = int(remaining * vp.battery_capacity_wh * 3600 / max(st.power_w, 1.0))
        return self.core.mav.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            int(current * 100), int(used_mah), int(st.energy_used_wh * 36),
            int(round(remaining * 100)), time_left, mavlink.MAV_BATTERY_CHARGE_STATE_OK)

    def _vfr_hud(self) -> Any:
        core = self.core
        st = core.vehicle
        vx, vy, vz = st.velocity_enu
        wx, wy, _ = core.wind_now
        heading = int(math.degrees(wrap_angle(math.pi / 2 - st.yaw_rad))) % 360
        throttle = 0 if not core.armed else int(min(100.0, st.power_w / core.vparams.hover_power_w
                                                    * 50.0))
        return core.mav.vfr_hud_encode(math.hypot(vx - wx, vy - wy), math.hypot(vx, vy), heading,
                                       throttle, core.global_now()[2], vz)

    def _wind(self) -> Any:
        """ArduPilot's (GCS_Common send_wind) in the air, the direction it comes from: its
        copter estimates no wind without drag fusion, and then sends speed 0, direction -180
        (its SITL in 8 m/s of SIM_WIND); nothing on the ground."""
        core = self.core
        if core.vehicle.on_ground:
            return None
        if not core.flavor.estimates_wind(core.params):
            return core.mav.wind_encode(-180.0, 0.0, 0.0)
        ex, ey, ez = core.vehicle.wind_estimate_enu
        return core.mav.wind_encode(math.degrees(math.atan2(-ex, -ey)),
                                    math.sqrt(ex * ex + ey * ey + ez * ez), -ez)

    def _wind_cov(self) -> Any:
        """PX4's: never sent (accepted by SET_MESSAGE_INTERVAL, then silent in flight: EKF2
        estimates no wind without drag fusion or an airspeed sensor, as shipped)."""
        return None

    def _extended_sys_state(self) -> Any:
        core = self.core
        if core.vehicle.on_ground:
            landed = mavlink.MAV_LANDED_STATE_ON_GROUND
        elif core.behaviour == LAND or self.guidance.land is not None:
            landed = mavlink.MAV_LANDED_STATE_LANDING
        elif self.guidance.takeoff_z is not None:
            landed = mavlink.MAV_LANDED_STATE_TAKEOFF
        else:
            landed = mavlink.MAV_LANDED_STATE_IN_AIR
        return core.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def _mission_current(self) -> Any:
        return self.mission.current_message()

    def _system_time(self) -> Any:
        return self.core.mav.system_time_encode(int((self.boot_epoch_s + self.core.t) * 1e6),
                                                self._time_boot_ms())

    def _gps_global_origin(self) -> Any:
        core = self.core
        return core.mav.gps_global_origin_encode(int(round(core.geo.lat_deg * 1e7)),
                                                 int(round(core.geo.lon_deg * 1e7)),
                                                 int(round(core.geo.alt_m * 1000)),
                                                 int(core.t * 1e6))

    def autopilot_version(self) -> Any:
        core, f = self.core, self.core.flavor
        return core.mav.autopilot_version_encode(
            f.capabilities, f.firmware_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            f.vendor_id, f.product_id, 0x51715A0000 + core.sysid)

    _BUILDERS: dict[int, Callable[[Telemetry], Any]] = {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: _attitude,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: _mission_current,
        mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _gps_global_origin,
        mavlink.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: _home_position_streamed,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
        mavlink.MAVLINK_MSG_ID_WIND: _wind,
        mavlink.MAVLINK_MSG_ID_WIND_COV: _wind_cov,
    }
