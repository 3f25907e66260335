"""Scripted flights that measure how an autopilot flies, the same on the SITL stub and on the
real PX4 / ArduPilot SITL (bench/autopilot_bench.py --response): no planner, no agent.

One boot: the first mission upload (and its readback), the parameters that shape the flight,
a takeoff refused while disarmed (PX4), the auto-disarm after arming without take-off, a
fence like the agent's, then airborne: offboard velocity steps with a 90 degree turn, and a
40 m square mission with sharp corners flown at 5 and then 10 m/s. The track is
LOCAL_POSITION_NED on the vehicle's own clock.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.errors import LinkError
from gcs_planner.link import (
    FENCE,
    MavlinkConnection,
    MissionItem,
    OffboardStreamer,
    Telemetry,
    VelocityNed,
    arm,
    command_long,
    download_mission,
    fence_polygon,
    get_param,
    request_intervals,
    set_mode,
    set_param,
    start_mission,
    takeoff,
    upload_mission,
)
from gcs_planner.link.commands import CommandError
from gcs_planner.link.mission import MissionTransferError, mission_result_name

ALTITUDE_M = 10.0
SQUARE_M = 40.0
SQUARE_SPEEDS_M_S = (5.0, 10.0)
OFFBOARD_STEPS = (  # (north, east m/s, vehicle seconds)
    (0.0, 0.0, 2.0), (5.0, 0.0, 8.0), (0.0, 5.0, 8.0), (0.0, 0.0, 5.0), (-8.0, 0.0, 5.0),
    (0.0, 0.0, 5.0))
VERTICAL_STEPS = ((-1.5, 5.0), (0.0, 4.0), (1.5, 5.0), (0.0, 4.0))  # (down m/s, seconds)
PARAMS = {
    "px4": ("NAV_DLL_ACT", "COM_DL_LOSS_T", "COM_DISARM_PRFLT", "NAV_ACC_RAD", "MPC_XY_CRUISE",
            "MPC_XY_VEL_MAX", "MPC_ACC_HOR", "MPC_ACC_HOR_MAX", "MPC_JERK_AUTO", "MPC_JERK_MAX",
            "MPC_XY_TRAJ_P", "MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_TKO_SPEED", "MIS_TAKEOFF_ALT",
            "GF_ACTION", "GF_PREDICT", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "GF_SOURCE",
            "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "COM_OF_LOSS_T", "COM_OBL_RC_ACT",
            "MIS_DIST_1WP"),
    "ardupilot": ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "DISARM_DELAY", "WPNAV_SPEED",
                  "WPNAV_ACCEL", "WPNAV_ACCEL_C", "WPNAV_RADIUS", "WPNAV_JERK", "PSC_JERK_XY",
                  "PSC_POSXY_P", "PSC_VELXY_P", "LOIT_SPEED", "GUID_TIMEOUT", "FENCE_ENABLE",
                  "FENCE_TYPE", "FENCE_ACTION", "FENCE_MARGIN", "FENCE_ALT_MAX", "FENCE_RADIUS",
                  "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "WP_YAW_BEHAVIOR", "ANGLE_MAX"),
}


@dataclass
class ProbeLog:
    """What a probe flight saw; plain data (JSON)."""

    flavor: str = ""
    events: dict[str, Any] = field(default_factory=dict)
    texts: list[tuple[float, int, str]] = field(default_factory=list)
    track: list[tuple[float, ...]] = field(default_factory=list)
    """(t_s, north, east, down, vn, ve, vd) of LOCAL_POSITION_NED."""
    phases: list[tuple[str, float]] = field(default_factory=list)
    """(name, vehicle time it began)."""
    square_ned: list[tuple[float, float]] = field(default_factory=list)
    """Corners of the square in the local frame, start first and last."""
    readback: list[list[float]] = field(default_factory=list)
    fence_bits: list[tuple[str, int, int, int]] = field(default_factory=list)

    def as_json(self) -> dict:
        return dict(self.__dict__)


class Probe:
    def __init__(self, conn: MavlinkConnection, telemetry: Telemetry, log: ProbeLog) -> None:
        self.conn, self.telemetry, self.log = conn, telemetry, log
        self.sys_status: Any = None
        conn.add_listener(self._on_local, "LOCAL_POSITION_NED")
        conn.add_listener(self._on_text, "STATUSTEXT")
        conn.add_listener(self._on_sys_status, "SYS_STATUS")

    def now(self) -> float:
        return self.telemetry.vehicle_time_s or 0.0

    def _on_local(self, m: Any) -> None:
        if self.conn.is_from_target(m):
            self.log.track.append((m.time_boot_ms / 1000.0, m.x, m.y, m.z, m.vx, m.vy, m.vz))

    def _on_text(self, m: Any) -> None:
        if self.conn.is_from_target(m):
            text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
            self.log.texts.append((self.now(), m.severity, text))

    def _on_sys_status(self, m: Any) -> None:
        self.sys_status = m

    def fence_bits(self, label: str) -> None:
        m, bit = self.sys_status, mavlink.MAV_SYS_STATUS_GEOFENCE
        if m is not None:
            self.log.fence_bits.append((label, int(bool(m.onboard_control_sensors_present & bit)),
                                        int(bool(m.onboard_control_sensors_enabled & bit)),
                                        int(bool(m.onboard_control_sensors_health & bit))))

    async def sleep(self, vehicle_s: float) -> None:
        await self.conn.clock.sleep(vehicle_s)

    async def wait(self, predicate: Any, vehicle_s: float) -> bool:
        deadline = self.conn.clock.deadline(vehicle_s)
        while not predicate():
            if self.conn.clock.left(deadline) <= 0:
                return False
            await self.conn.clock.sleep(0.1)
        return True

    def phase(self, name: str) -> None:
        self.log.phases.append((name, self.now()))

    def here_ned(self) -> tuple[float, float, float]:
        _, n, e, d, *_ = self.log.track[-1]
        return n, e, d

    def global_of(self, north: float, east: float) -> tuple[float, float]:
        """Lat, lon of a local point (flat earth around the current position)."""
        g = self.telemetry.global_position
        n0, e0, _ = self.here_ned()
        lat = g.lat_deg + (north - n0) / 111_319.5
        lon = g.lon_deg + (east - e0) / (111_319.5 * math.cos(math.radians(g.lat_deg)))
        return lat, lon

    # -- the flight ------------------------------------------------------------------------
    async def run(self) -> None:
        flavor = self.log.flavor = self.conn.flavor or "px4"
        await request_intervals(self.conn, {
            "LOCAL_POSITION_NED": 50.0, "GLOBAL_POSITION_INT": 10.0, "SYS_STATUS": 2.0,
            "HOME_POSITION": 1.0, "EXTENDED_SYS_STATE": 5.0, "MISSION_CURRENT": 2.0,
            "GPS_RAW_INT": 2.0, "ATTITUDE": 10.0})
        await self.first_upload(flavor)
        await self.read_params(flavor)
        await self.wait(lambda: self.telemetry.home is not None and self.log.track, 120.0)
        self.fence_bits("before fence")
        if flavor == "px4":
            await self.takeoff_disarmed()
        await self.idle_disarm(flavor)
        await self.fence(flavor)
        await self.take_off(flavor)
        await self.offboard_steps(flavor)
        await self.square(flavor)

    async def first_upload(self, flavor: str) -> None:
        """ArduPilot answered the first MISSION_COUNT after boot with NO_SPACE: when, and why."""
        attempts: list[tuple[float, str]] = []
        for _ in range(30):
            await self.wait(lambda: self.telemetry.global_position is not None, 30.0)
            g = self.telemetry.global_position
            items = readback_items(flavor, g.lat_deg, g.lon_deg)
            try:
                await upload_mission(self.conn, items)
                attempts.append((self.now(), "accepted"))
                break
            except MissionTransferError as exc:
                reason = "timeout" if exc.result is None else mission_result_name(exc.result)
                attempts.append((self.now(), reason))
                await self.sleep(0.5)
        self.log.events["first_uploads"] = attempts
        back = await download_mission(self.conn)
        self.log.readback = [[i.seq, i.frame, i.command, i.param1, i.param2, i.param3, i.param4,
                              i.x, i.y, i.z] for i in back]
        self.log.events["uploaded"] = [[i.seq, i.frame, i.command, i.param1, i.param2, i.param3,
                                        i.param4, i.x, i.y, i.z] for i in items]

    async def read_params(self, flavor: str) -> None:
        values: dict[str, float | None] = {}
        for name in PARAMS[flavor]:
            try:
                values[name] = (await get_param(self.conn, name, retries=1))[0]
            except LinkError:
                values[name] = None
        self.log.events["params"] = values

    async def takeoff_disarmed(self) -> None:
        home = self.telemetry.home
        try:
            await command_long(self.conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan,
                               math.nan, math.nan, home.alt_amsl_m + ALTITUDE_M)
            result = "ACCEPTED"
        except CommandError as exc:
            result = str(exc.result)
        await self.sleep(1.0)
        self.log.events["takeoff_disarmed"] = {"result": result, "mode": self.telemetry.mode,
                                               "armed": self.telemetry.armed}

    async def idle_disarm(self, flavor: str) -> None:
        """Armed on the ground without a take-off: when does it disarm by itself?"""
        await set_mode(self.conn, "GUIDED" if flavor == "ardupilot" else "hold")
        await arm(self.conn, timeout_s=120.0)
        armed_at = self.now()
        await self.wait(lambda: not self.telemetry.armed, 30.0)
        self.log.events["idle_disarm_s"] = self.now() - armed_at

    async def fence(self, flavor: str) -> None:
        """A 400 m square around the vehicle and a 50 m ceiling, as the agent uploads them."""
        corners = [self.global_of(n, e) for n, e in ((-200, -200), (-200, 200), (200, 200),
                                                    (200, -200))]
        t0 = self.now()
        await upload_mission(self.conn, fence_polygon(corners), mission_type=FENCE)
        params = ({"FENCE_ALT_MAX": 50.0, "FENCE_TYPE": 5.0, "FENCE_ENABLE": 1.0}
                  if flavor == "ardupilot" else {"GF_MAX_VER_DIST": 50.0})
        for name, value in params.items():
            try:
                await set_param(self.conn, name, value)
            except LinkError as exc:
                self.log.events[f"set {name}"] = str(exc)
        await self.sleep(2.0)
        self.log.events["fence_texts"] = [t for t in self.log.texts if t[0] >= t0]
        self.fence_bits("after fence")

    async def take_off(self, flavor: str) -> None:
        if flavor == "ardupilot":
            await set_mode(self.conn, "GUIDED")
        await arm(self.conn, timeout_s=120.0)
        self.phase("takeoff")
        await takeoff(self.conn, ALTITUDE_M, home_amsl_m=self.telemetry.home.alt_amsl_m)
        await self.wait(lambda: -self.here_ned()[2] >= ALTITUDE_M - 0.3, 60.0)
        await self.sleep(3.0)

    async def offboard_steps(self, flavor: str) -> None:
        stream = OffboardStreamer(self.conn, rate_hz=20.0, initial=VelocityNed(0.0, 0.0, 0.0))
        async with stream:
            await self.sleep(1.0)
            await set_mode(self.conn, "offboard")
            for north, east, seconds in OFFBOARD_STEPS:
                self.phase(f"offboard {north:g},{east:g}")
                stream.update(VelocityNed(north, east, 0.0))
                await self.sleep(seconds)
            self.phase("offboard end")
            for down, seconds in VERTICAL_STEPS:  # climb first: it starts 10 m up
                self.phase(f"vertical {down:g}")
                stream.update(VelocityNed(0.0, 0.0, down))
                await self.sleep(seconds)
            self.phase("vertical end")
            await set_mode(self.conn, "hold" if flavor == "px4" else "GUIDED")

    async def square(self, flavor: str) -> None:
        n0, e0, _ = self.here_ned()
        corners = [(n0, e0), (n0 + SQUARE_M, e0), (n0 + SQUARE_M, e0 + SQUARE_M),
                   (n0, e0 + SQUARE_M), (n0, e0)]
        self.log.square_ned = corners
        lat0, lon0 = self.global_of(n0, e0)
        items: list[MissionItem] = []
        if flavor == "ardupilot":
            items.append(MissionItem.at(0, mavlink.MAV_CMD_NAV_WAYPOINT, lat0, lon0, 0.0))
            items.append(MissionItem.at(1, mavlink.MAV_CMD_NAV_TAKEOFF, lat0, lon0, ALTITUDE_M))
        for speed in SQUARE_SPEEDS_M_S:
            items.append(MissionItem(len(items), mavlink.MAV_FRAME_MISSION,
                                     mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=speed,
                                     param3=-1.0))
            for n, e in corners[1:]:
                lat, lon = self.global_of(n, e)
                items.append(MissionItem.at(len(items), mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon,
                                            ALTITUDE_M))
        await upload_mission(self.conn, items)
        await self.sleep(1.5)
        self.phase("square")
        if flavor == "px4":
            await start_mission(self.conn)
        else:
            await set_mode(self.conn, "mission")
        last = len(items) - 1
        done = await self.wait(lambda: last in self.telemetry.reached, 120.0)
        await self.sleep(4.0)
        self.phase("square end")
        self.log.events["square_done"] = done
        self.log.events["reached"] = list(self.telemetry.reached)


def readback_items(flavor: str, lat: float, lon: float) -> list[MissionItem]:
    """A mission like the agent's (env2's kinds of items) to see what is read back."""
    nan = float("nan")
    items: list[MissionItem] = []
    if flavor == "ardupilot":
        items.append(MissionItem.at(0, mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon, 584.0,
                                    frame=mavlink.MAV_FRAME_GLOBAL))
    items.append(MissionItem.at(len(items), mavlink.MAV_CMD_NAV_TAKEOFF, lat, lon, 12.3456,
                                params=(0.0, 0.0, 0.0, nan)))
    items.append(MissionItem(len(items), mavlink.MAV_FRAME_MISSION,
                             mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=4.321,
                             param3=-1.0))
    items.append(MissionItem.at(len(items), mavlink.MAV_CMD_NAV_WAYPOINT, lat + 2e-4, lon,
                                12.3456, params=(0.0, 1.0, 0.0, nan)))
    items.append(MissionItem.at(len(items), mavlink.MAV_CMD_NAV_WAYPOINT, lat + 3e-4, lon,
                                -0.0049, params=(1.5, 2.5, 0.0, 45.0)))
    items.append(MissionItem.at(len(items), mavlink.MAV_CMD_NAV_LAND, lat + 3e-4, lon, 0.0,
                                params=(0.0, 0.0, 0.0, nan)))
    return items


# -- what the tracks say -------------------------------------------------------------------
def _distance_to_polyline(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Horizontal distance of each point (K, 2) to a polyline (M, 2)."""
    best = np.full(len(points), np.inf)
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        ab = b - a
        length2 = float(ab @ ab)
        s = np.clip(((points - a) @ ab) / length2, 0.0, 1.0) if length2 > 0 else 0.0
        closest = a + np.outer(s, ab) if length2 > 0 else a
        best = np.minimum(best, np.linalg.norm(points - closest, axis=1))
    return best


def phase_window(log: dict, name: str) -> tuple[float, float]:
    phases = log["phases"]
    for k, (label, t) in enumerate(phases):
        if label == name:
            end = phases[k + 1][1] if k + 1 < len(phases) else math.inf
            return t, end
    raise KeyError(name)


def square_metrics(log: dict) -> list[dict]:
    """Per loop of the square: traverse time, max cross-track, corner deviation (least
    distance from each inside corner to the track) and time at the corners."""
    track = np.array(log["track"])
    t0, t1 = phase_window(log, "square")
    track = track[(track[:, 0] >= t0) & (track[:, 0] <= t1)]
    xy = track[:, 1:3]
    corners = np.array(log["square_ned"])
    # Successive closest approaches to the corners, in flying order: 4 per loop.
    visits: list[int] = []
    start = int(np.argmax(np.linalg.norm(xy - corners[0], axis=1) > 1.0))  # leaves the start
    k = start
    for _ in SQUARE_SPEEDS_M_S:
        for corner in corners[1:]:
            d = np.linalg.norm(xy[k:] - corner, axis=1)
            # The first local minimum after having come within 8 m of it.
            near = np.nonzero(d < 8.0)[0]
            if len(near) == 0:
                return []
            first = near[0]
            end = first + int(np.argmax(d[first:] > 8.0)) if (d[first:] > 8.0).any() \
                else len(d)
            k = k + first + int(np.argmin(d[first:end]))
            visits.append(k)
    rows = []
    t_start = track[start, 0]
    for loop, speed in enumerate(SQUARE_SPEEDS_M_S):
        idx = visits[4 * loop: 4 * loop + 4]
        a = start if loop == 0 else visits[4 * loop - 1]
        window = xy[a: idx[-1] + 1]
        rows.append({
            "speed_m_s": speed,
            "time_s": float(track[idx[-1], 0] - (t_start if loop == 0 else track[a, 0])),
            "max_cross_track_m": float(_distance_to_polyline(window, corners).max()),
            "corner_deviation_m": [float(np.linalg.norm(xy[i] - c))
                                   for i, c in zip(idx[:3], corners[1:4], strict=True)],
        })
    return rows


def vertical_metrics(log: dict) -> dict:
    """Vertical velocity steps: the fraction of each step reached 1, 2 and 4 s into it, and
    the height lost or gained behind the commanded one by its end."""
    track = np.array(log["track"])
    steps = [(name, t) for name, t in log["phases"] if name.startswith("vertical ")]
    out = {}
    for (name, t), (_, t_next) in zip(steps[:-1], steps[1:], strict=True):
        down = float(name.split()[1])
        if down == 0:
            continue
        inside = track[(track[:, 0] >= t) & (track[:, 0] < t_next)]
        fraction = [round(float(np.interp(t + s, inside[:, 0], inside[:, 6])) / down, 2)
                    for s in (1.0, 2.0, 4.0)]
        lag = down * (t_next - t) - float(inside[-1, 3] - inside[0, 3])
        out[f"{down:g}"] = {"fraction_1_2_4_s": fraction, "lag_m": round(lag, 2)}
    return out


def offboard_metrics(log: dict) -> dict:
    """Velocity steps: the path a perfect vehicle would fly (the integrated command) against
    the track: max cross-track from it, how far inside the turn's corner the track passes,
    the time to 90 % of each step and the lag behind the commanded path at the end."""
    track = np.array(log["track"])
    steps = [(name, t) for name, t in log["phases"] if name.startswith("offboard ")]
    t_begin, t_end = steps[0][1], steps[-1][1]
    seg = track[(track[:, 0] >= t_begin) & (track[:, 0] <= t_end)]
    commanded = []
    for (name, t), (_, t_next) in zip(steps[:-1], steps[1:], strict=True):
        n, e = (float(v) for v in name.split()[1].split(","))
        commanded.append((t, t_next, n, e))
    # The ideal path: integrated commanded velocity from where the steps began.
    corners = [seg[0, 1:3]]
    for t, t_next, n, e in commanded:
        corners.append(corners[-1] + np.array([n, e]) * (t_next - t))
    corners = np.array(corners)
    cross = _distance_to_polyline(seg[:, 1:3], corners)
    rise = {}
    for t, t_next, n, e in commanded:
        if n == 0 and e == 0:
            continue
        inside = seg[(seg[:, 0] >= t) & (seg[:, 0] < t_next)]
        along = (inside[:, 4] * n + inside[:, 5] * e) / math.hypot(n, e)
        reached = np.nonzero(along >= 0.9 * math.hypot(n, e))[0]
        rise[f"{n:g},{e:g}"] = float(inside[reached[0], 0] - t) if len(reached) else None
    turn = corners[2]  # north leg -> east leg
    return {"max_cross_track_m": float(cross.max()),
            "turn_corner_deviation_m": float(np.linalg.norm(seg[:, 1:3] - turn, axis=1).min()),
            "rise_90_s": rise}


async def probe_connection(conn: MavlinkConnection) -> ProbeLog:
    """Run the probe on an open connection (its vehicle just booted)."""
    log = ProbeLog()
    await conn.wait_heartbeat(60)
    with Telemetry(conn) as telemetry:
        probe = Probe(conn, telemetry, log)
        try:
            await probe.run()
        except (TimeoutError, LinkError) as exc:
            log.events["error"] = f"{type(exc).__name__}: {exc}"
    return log


async def probe_url(url: str, speedup: float) -> ProbeLog:
    from gcs_planner.link.clock import VehicleClock

    async with MavlinkConnection(url, clock=VehicleClock(speedup)) as conn:
        return await probe_connection(conn)


async def probe_stub(flavor: str, speedup: float = 10.0, **config: Any) -> ProbeLog:
    """The probe against the stub in memory (run it on virtual time)."""
    from gcs_planner.link.clock import VehicleClock
    from gcs_planner.link.transport import MemoryTransport
    from sitl_stub import Sitl, SitlConfig

    sitl = Sitl(SitlConfig(urls=(), flavor=flavor, speedup=speedup, **config))
    transport = MemoryTransport(name="stub")
    transport.to_peer = sitl.attach_memory_link(transport.feed)
    async with sitl, MavlinkConnection(transport=transport, clock=VehicleClock(speedup)) as conn:
        return await probe_connection(conn)


def main() -> None:
    import argparse
    import json
    import sys

    parser = argparse.ArgumentParser(description="run the response probe on one vehicle")
    parser.add_argument("--url")
    parser.add_argument("--stub", choices=("px4", "ardupilot"))
    parser.add_argument("--speedup", type=float, default=1.0)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    if args.stub:
        from gcs_planner.link.clock import run_virtual
        log = run_virtual(probe_stub(args.stub))
    else:
        log = asyncio.run(asyncio.wait_for(probe_url(args.url, args.speedup), 900))
    with open(args.out, "w") as f:
        json.dump(log.as_json(), f)
    print(json.dumps(log.events, default=str)[:3000], file=sys.stderr)


if __name__ == "__main__":
    main()
