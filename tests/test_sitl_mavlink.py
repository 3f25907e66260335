"""The SITL stub against pymavlink's mavutil as an independent client, over real sockets.

The stub runs in a background thread (ThreadedSitl) so its true state can be checked, or as
the real `python -m sitl_stub` subprocess. Modes are set with pymavlink's own mode tables
(px4_map, mode_mapping_acm), not the stub's.
"""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest
from helpers import REPO, write_png
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_stub import FaultSettings, SitlConfig, ThreadedSitl

M = mavutil.mavlink
HOME = (-0.3142, -78.4437, 2500.0)
NAN = float("nan")


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def client_url(stub_url: str) -> str:
    """mavutil's URL for talking to a stub endpoint."""
    scheme, rest = stub_url.split("://")
    return {"udpin": "udpout:", "udpout": "udpin:", "tcpin": "tcp:"}[scheme] + rest


def latlon(x: float, y: float) -> tuple[int, int]:
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, *HOME)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


class Gcs:
    """A small blocking ground station on mavutil: heartbeats every simulated second."""

    def __init__(self, url: str, speedup: float = 1.0, sysid: int = 255) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=sysid, source_component=190)
        # MAVLink 2 from the start (mavutil speaks 1 unless MAVLINK20 is set at import).
        self.m.mav = mavlink2.MAVLink(self.m, srcSystem=sysid, srcComponent=190)
        self.m.mav.robust_parsing = True
        self.sysid = sysid
        self.heartbeat_s = 1.0 / speedup
        self._next_heartbeat = 0.0
        self.log: list[Any] = []

    def close(self) -> None:
        self.m.close()

    def heartbeat(self) -> None:
        self.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self._next_heartbeat = time.monotonic() + self.heartbeat_s

    def recv(self, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while True:
            if time.monotonic() >= self._next_heartbeat:
                self.heartbeat()
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            msg = self.m.recv_match(blocking=True, timeout=min(left, self.heartbeat_s))
            if msg is not None and msg.get_type() != "BAD_DATA":
                self.log.append(msg)
                return msg

    def pump(self, seconds: float) -> None:
        """Receive (and heartbeat) for a while."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.recv(end - time.monotonic())

    def wait(self, kind: str | tuple[str, ...], cond: Callable[[Any], bool] = lambda m: True,
             timeout: float = 10.0) -> Any:
        kinds = (kind,) if isinstance(kind, str) else kind
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.recv(deadline - time.monotonic())
            if msg is not None and msg.get_type() in kinds and cond(msg):
                return msg
        raise AssertionError(f"no {kinds} within {timeout} s")

    def seen(self, kind: str, cond: Callable[[Any], bool] = lambda m: True) -> list[Any]:
        """Messages of a kind received so far."""
        return [m for m in self.log if m.get_type() == kind and cond(m)]

    def first(self, kind: str, cond: Callable[[Any], bool] = lambda m: True,
              timeout: float = 10.0) -> Any:
        """The first matching message, already received or still to come."""
        old = self.seen(kind, cond)
        return old[0] if old else self.wait(kind, cond, timeout)

    def command(self, command: int, *params: float, use_int: bool = False,
                frame: int = M.MAV_FRAME_GLOBAL, timeout: float = 2.0, tries: int = 3) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(tries):
            if use_int:
                self.m.mav.command_int_send(1, 1, frame, command, 0, 0, *p[:4],
                                            int(p[4]), int(p[5]), p[6])
            else:
                self.m.mav.command_long_send(1, 1, command, 0, *p)
            try:
                return self.wait("COMMAND_ACK", lambda a: a.command == command, timeout).result
            except AssertionError:
                continue
        raise AssertionError(f"no COMMAND_ACK for {command}")

    def set_mode(self, name: str) -> int:
        heartbeats = self.seen("HEARTBEAT") or [self.wait("HEARTBEAT")]
        if heartbeats[-1].autopilot == M.MAV_AUTOPILOT_PX4:
            base, main, sub = mavutil.px4_map[name]
            return self.command(M.MAV_CMD_DO_SET_MODE, base, main, sub)
        number = {v: k for k, v in mavutil.mode_mapping_acm.items()}[name]
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)

    def mode_now(self) -> str:
        self.wait("HEARTBEAT")
        return self.m.flightmode

    def upload(self, items: list[tuple], mission_type: int = 0, timeout: float = 30.0,
               seen: list[str] | None = None) -> int:
        """Items are (frame, command, p1, p2, p3, p4, x, y, z); returns MISSION_ACK type.

        Like a real GCS: without news for a while, repeat the COUNT (nothing requested yet)
        or the last item sent (its ACK may be lost; the vehicle acknowledges it again)."""
        def send_item(seq: int) -> None:
            frame, cmd, p1, p2, p3, p4, x, y, z = items[seq]
            self.m.mav.mission_item_int_send(1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, p4,
                                             x, y, z, mission_type)

        self.m.mav.mission_count_send(1, 1, len(items), mission_type)
        deadline = time.monotonic() + timeout
        last_sent, news = None, time.monotonic()
        while time.monotonic() < deadline:
            if time.monotonic() - news > 2.0 * self.heartbeat_s:
                if last_sent is None:
                    self.m.mav.mission_count_send(1, 1, len(items), mission_type)
                else:
                    send_item(last_sent)
                news = time.monotonic()
            msg = self.recv(0.1)
            kind = msg.get_type() if msg is not None else ""
            if kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT") and \
                    msg.mission_type == mission_type and msg.target_system == self.sysid:
                if seen is not None:
                    seen.append(kind)
                send_item(msg.seq)
                last_sent, news = msg.seq, time.monotonic()
            elif kind == "MISSION_ACK" and msg.mission_type == mission_type:
                return msg.type
        raise AssertionError("mission upload did not finish")

    def download(self, mission_type: int = 0, timeout: float = 30.0) -> list[Any]:
        deadline = time.monotonic() + timeout
        count = None
        patience = max(0.1, 2.0 * self.heartbeat_s)
        while count is None and time.monotonic() < deadline:
            self.m.mav.mission_request_list_send(1, 1, mission_type)
            msg = self.recv(patience)
            if msg is not None and msg.get_type() == "MISSION_COUNT" and \
                    msg.mission_type == mission_type:
                count = msg.count
        items = []
        for seq in range(count or 0):
            while time.monotonic() < deadline:
                self.m.mav.mission_request_int_send(1, 1, seq, mission_type)
                got = None
                until = time.monotonic() + patience
                while got is None and time.monotonic() < until:
                    msg = self.recv(until - time.monotonic())
                    if msg is not None and msg.get_type() == "MISSION_ITEM_INT" and \
                            msg.seq == seq and msg.mission_type == mission_type:
                        got = msg
                if got is not None:
                    items.append(got)
                    break
        self.m.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
        assert count is not None and len(items) == count, "mission download did not finish"
        return items

    def request_streams(self, hz: float, *ids: int) -> None:
        for msg_id in ids:
            assert self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz) == \
                M.MAV_RESULT_ACCEPTED

    def arm(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED:
                return
            self.recv(0.2)
        raise AssertionError("could not arm")


def stub(flavor: str = "px4", speedup: float = 20.0, url: str = "udpin://127.0.0.1:0",
         **kwargs: Any) -> ThreadedSitl:
    return ThreadedSitl(SitlConfig(urls=(url,), flavor=flavor, speedup=speedup, **kwargs))


@contextmanager
def session(flavor: str = "px4", speedup: float = 20.0, **kwargs: Any) -> Iterator[tuple]:
    """A threaded stub on udpin and a Gcs talking to it: yields (sitl, gcs)."""
    with stub(flavor, speedup, **kwargs) as sitl:
        gcs = Gcs(client_url(sitl.bound_urls[0]), speedup)
        try:
            yield sitl, gcs
        finally:
            gcs.close()


def mission_items(flavor: str) -> list[tuple]:
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [
        (rel, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, *latlon(0, 0), 10.0),
        (rel, M.MAV_CMD_NAV_WAYPOINT, 0, 1.0, 0, NAN, *latlon(20, 0), 10.0),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, 8.0, -1, 0, 0, 0, 0.0),
        (rel, M.MAV_CMD_NAV_WAYPOINT, 0, 1.0, 0, NAN, *latlon(20, 30), 15.0),
        (rel, M.MAV_CMD_NAV_WAYPOINT, 0, 1.0, 0, NAN, *latlon(0, 30), 15.0),
    ]
    if flavor == "ardupilot":  # seq 0 is home: a placeholder the vehicle replaces
        items.insert(0, (M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0.0))
    return items


def nav_seqs(items: list[tuple]) -> list[int]:
    return [i for i, it in enumerate(items) if it[1] != M.MAV_CMD_DO_CHANGE_SPEED and i > 0
            or (i == 0 and it[1] == M.MAV_CMD_NAV_TAKEOFF)]


# ======================================================================================
# Connections
# ======================================================================================
@pytest.mark.parametrize("kind", ["udpin", "udpout", "tcpin"])
def test_each_url_kind_connects_and_arms(kind: str):
    port = free_port(socket.SOCK_STREAM if kind == "tcpin" else socket.SOCK_DGRAM)
    url = f"{kind}://127.0.0.1:{port}"
    gcs = Gcs(client_url(url), speedup=10.0) if kind == "udpout" else None
    with stub("px4", speedup=10.0, url=url) as sitl:
        gcs = gcs or Gcs(client_url(sitl.bound_urls[0]), speedup=10.0)
        try:
            hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
            assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
            gcs.wait("LOCAL_POSITION_NED")
            gcs.arm()
            assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == 0
            gcs.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 2300, timeout=10)
            assert sitl.armed and sitl.position_enu[2] == pytest.approx(2.5, abs=0.3)
        finally:
            gcs.close()


def test_several_ground_stations_at_once():
    with stub("px4") as sitl:
        a = Gcs(client_url(sitl.bound_urls[0]), 20.0, sysid=245)
        b = Gcs(client_url(sitl.bound_urls[0]), 20.0, sysid=246)
        try:
            a.wait("HEARTBEAT")
            b.wait("HEARTBEAT")
            assert a.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
            a.wait("AUTOPILOT_VERSION")
            b.wait("ATTITUDE")
            assert not b.seen("COMMAND_ACK") and not b.seen("AUTOPILOT_VERSION")
            assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) in (0, 1)
        finally:
            a.close()
            b.close()


# ======================================================================================
# Mission: upload, download, fly (both flavors)
# ======================================================================================
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mission_upload_download_and_flight(flavor: str):
    items = mission_items(flavor)
    with session(flavor, speedup=10.0, estimator_delay_s=3.0) as (sitl, gcs):
        gcs.wait("HEARTBEAT")
        if flavor == "ardupilot":
            time.sleep(0.3)
            assert {m.get_type() for m in gcs.log} == {"HEARTBEAT"}  # nothing unasked
            gcs.request_streams(10, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                M.MAVLINK_MSG_ID_MISSION_CURRENT,
                                M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
        seen: list[str] = []
        assert gcs.upload(items, seen=seen) == M.MAV_MISSION_ACCEPTED
        if flavor == "px4":
            assert seen[0] == "MISSION_REQUEST" and set(seen[1:]) == {"MISSION_REQUEST_INT"}
        else:
            assert set(seen) == {"MISSION_REQUEST"}
        back = gcs.download()
        assert len(back) == len(items)
        for got, sent in list(zip(back, items, strict=True))[1 if flavor == "ardupilot" else 0:]:
            assert (got.command, got.x, got.y, got.z) == (sent[1], sent[6], sent[7], sent[8])
            if got.command != M.MAV_CMD_DO_CHANGE_SPEED:
                expected = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT if flavor == "ardupilot"
                            else sent[0])
                assert got.frame == expected
        if flavor == "ardupilot":
            home = back[0]
            assert (home.x, home.y) == latlon(0, 0) and home.frame == M.MAV_FRAME_GLOBAL
            assert gcs.set_mode("AUTO") == 0
            assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
            assert gcs.set_mode("GUIDED") == 0
            gcs.arm()
            assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == 0
            gcs.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 4500)
            assert gcs.set_mode("AUTO") == 0
        else:
            gcs.wait("MISSION_CURRENT", lambda m: m.total == len(items))
            assert not sitl.armed
            gcs.arm()  # MISSION_START arms too; arming first checks the estimator wait
            assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0) == 0
        reached: list[int] = []
        last = len(items) - 1
        deadline = time.monotonic() + 30
        while last not in reached and time.monotonic() < deadline:
            msg = gcs.wait("MISSION_ITEM_REACHED", timeout=30)
            if msg.seq not in reached:
                reached.append(msg.seq)
        assert reached == nav_seqs(items)
        speeds = [math.hypot(m.vx, m.vy) / 100 for m in gcs.seen("GLOBAL_POSITION_INT")]
        # The DO_CHANGE_SPEED item: faster than the 5 m/s cruise, within its 8 m/s (PX4, as
        # the real one, stops at the 90 degree corners and lags on 30 m legs: about 6 m/s).
        assert 5.5 < max(speeds) <= 8.05
        gcs.wait("MISSION_CURRENT", lambda m: m.mission_state == M.MISSION_STATE_COMPLETE)
        lat, lon = latlon(0, 30)
        final = gcs.wait("GLOBAL_POSITION_INT",  # hovering at the last item (0.2 m)
                         lambda m: abs(m.lat - lat) < 20 and abs(m.lon - lon) < 20)
        assert final.relative_alt == pytest.approx(15000, abs=300)
        assert sitl.position_enu == pytest.approx([0.0, 30.0, 15.0], abs=0.5)
        if flavor == "px4":
            assert gcs.mode_now() == "LOITER"
            assert gcs.seen("STATUSTEXT", lambda m: "Mission finished" in m.text)
            gcs.wait("MISSION_ITEM_REACHED", lambda m: m.seq == last, timeout=5)
            assert len(gcs.seen("MISSION_ITEM_REACHED", lambda m: m.seq == last)) >= 2
        else:
            assert gcs.mode_now() == "AUTO" and sitl.armed


def test_px4_mission_start_waits_for_activation_and_arms():
    items = mission_items("px4")[:2]
    with session("px4", speedup=2.0, estimator_delay_s=0.5) as (sitl, gcs):
        gcs.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health
                 & M.MAV_SYS_STATUS_PREARM_CHECK, timeout=5)
        assert gcs.upload(items) == M.MAV_MISSION_ACCEPTED
        assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_DENIED
        gcs.wait("MISSION_CURRENT", lambda m: m.total == len(items), timeout=5)
        assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
        gcs.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert sitl.mode == "AUTO.MISSION"


def test_ardupilot_refuses_local_frames_and_waits_for_its_estimator():
    with session("ardupilot", speedup=10.0, estimator_delay_s=5.0) as (sitl, gcs):
        gcs.wait("HEARTBEAT")
        gcs.request_streams(5, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
        early = gcs.wait("GLOBAL_POSITION_INT")
        assert early.lat == 0 and early.lon == 0 and sitl.sim_time_s < 5.0
        assert gcs.set_mode("GUIDED") != 0  # needs a position estimate
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        assert gcs.seen("STATUSTEXT", lambda m: "Need Position Estimate" in m.text)
        local = [(M.MAV_FRAME_GLOBAL, 16, 0, 0, 0, 0, 0, 0, 0.0),
                 (M.MAV_FRAME_LOCAL_NED, 16, 0, 0, 0, 0, 10000, 0, -10.0)]
        assert gcs.upload(local) == M.MAV_MISSION_UNSUPPORTED_FRAME
        gcs.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0, timeout=5)
        gcs.arm(timeout=5)
        gcs.wait("STATUSTEXT", lambda m: "Disarming" in m.text, timeout=5)  # 10 s, no takeoff
        assert not sitl.armed and 14.0 < sitl.sim_time_s < 25.0


# ======================================================================================
# Offboard / guided
# ======================================================================================
VELOCITY_ONLY = 0b110111000111  # 3527: ignore position, acceleration and yaw


def send_velocity(gcs: Gcs, frame: int, vn: float, ve: float, vd: float) -> None:
    gcs.m.mav.set_position_target_local_ned_send(0, 1, 1, frame, VELOCITY_ONLY, 0, 0, 0,
                                                 vn, ve, vd, 0, 0, 0, 0, 0)


def test_px4_offboard_entry_rule_following_and_failsafe():
    with session("px4", speedup=5.0, estimator_delay_s=0.5) as (sitl, gcs):
        gcs.wait("HEARTBEAT")
        gcs.arm()
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 2510.0) == 0
        gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -9.5, timeout=10)
        assert gcs.set_mode("OFFBOARD") == M.MAV_RESULT_TEMPORARILY_REJECTED
        send_velocity(gcs, M.MAV_FRAME_LOCAL_NED, 0, 0, 0)
        assert gcs.set_mode("OFFBOARD") == M.MAV_RESULT_ACCEPTED
        start, t0 = sitl.position_enu, sitl.sim_time_s
        t_end = time.monotonic() + 1.0  # ~5 s simulated at 2 m/s north
        while time.monotonic() < t_end:
            send_velocity(gcs, M.MAV_FRAME_LOCAL_NED, 2.0, 0.0, 0.0)
            gcs.recv(0.02)
        moved, elapsed = sitl.position_enu - start, sitl.sim_time_s - t0
        # The lag costs under two seconds of travel (PX4's velocity loop against drag, as
        # measured on the real PX4 SITL: 72-86 % of a step over its first 8 s).
        assert 2.0 * (elapsed - 2.0) < moved[1] < 2.0 * elapsed and abs(moved[0]) < 0.3
        yaw = sitl.autopilot.state.yaw_rad  # px4 keeps its heading (yaw ignored)
        start, t0 = sitl.position_enu, sitl.sim_time_s
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            send_velocity(gcs, M.MAV_FRAME_BODY_NED, 0.0, 2.0, 0.0)  # to the right
            gcs.recv(0.02)
        moved, elapsed = sitl.position_enu - start, sitl.sim_time_s - t0
        right = np.array([math.sin(yaw), -math.cos(yaw)])
        # Right of an east heading is south: a reversal of the northward leg, whose integral
        # the velocity loop unwinds first (about 2.5 s of travel lost).
        assert 2.0 * (elapsed - 3.0) < moved[:2] @ right < 2.0 * elapsed
        assert sitl.autopilot.state.yaw_rad == pytest.approx(yaw, abs=1e-6)
        assert sitl.mode == "OFFBOARD"
        gcs.wait("STATUSTEXT", lambda m: "offboard" in m.text, timeout=3)  # ~1 s sim
        assert gcs.mode_now() == "LOITER"
        hb = gcs.wait("HEARTBEAT")
        assert hb.system_status == M.MAV_STATE_CRITICAL  # in failsafe until a new mode
        stopped = sitl.position_enu
        gcs.pump(0.6)  # 3 s simulated holding
        assert np.linalg.norm(sitl.position_enu - stopped) < 1.0 and sitl.armed


def test_ardupilot_guided_velocity_stops_after_three_seconds():
    with session("ardupilot", speedup=5.0, estimator_delay_s=0.5) as (sitl, gcs):
        gcs.wait("HEARTBEAT")
        gcs.request_streams(10, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        gcs.first("STATUSTEXT", lambda m: "is using GPS" in m.text)  # estimator ready
        assert gcs.set_mode("GUIDED") == 0
        gcs.arm()
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8.0) == 0
        gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -7.5, timeout=10)
        send_velocity(gcs, M.MAV_FRAME_BODY_OFFSET_NED, 3.0, 0.0, 0.0)
        sent_t = sitl.sim_time_s
        gcs.wait("LOCAL_POSITION_NED", lambda m: math.hypot(m.vx, m.vy) > 2.5, timeout=3)
        gcs.wait("LOCAL_POSITION_NED", lambda m: math.hypot(m.vx, m.vy) < 0.2, timeout=5)
        assert 3.0 < sitl.sim_time_s - sent_t < 5.5
        assert sitl.armed and sitl.mode == "GUIDED"


# ======================================================================================
# Commands, telemetry, parameters, failsafes
# ======================================================================================
def test_commands_acks_capabilities_rates_and_params():
    with session("px4", speedup=10.0, estimator_delay_s=0.5) as (sitl, gcs):
        gcs.wait("HEARTBEAT")
        assert gcs.command(31999) == M.MAV_RESULT_UNSUPPORTED
        assert gcs.command(31999, use_int=True) == M.MAV_RESULT_UNSUPPORTED
        assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                           use_int=True) == 0
        caps = gcs.wait("AUTOPILOT_VERSION").capabilities
        for bit in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                    M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
            assert caps & bit
        gcs.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health
                 & M.MAV_SYS_STATUS_PREARM_CHECK)
        assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
        home = gcs.wait("HOME_POSITION")
        assert (home.latitude, home.longitude) == latlon(0, 0)
        gps = gcs.wait("GPS_RAW_INT")
        assert gps.fix_type >= 3 and gps.satellites_visible >= 8
        # Rates are in simulated time: 2 Hz asked (PX4's default is 0.5 Hz).
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_BATTERY_STATUS,
                           500_000) == 0
        gcs.wait("BATTERY_STATUS")
        n0, t0 = len(gcs.log), sitl.sim_time_s
        gcs.pump(1.0)
        elapsed = sitl.sim_time_s - t0
        count = sum(1 for m in gcs.log[n0:] if m.get_type() == "BATTERY_STATUS")
        assert 2.0 * elapsed - 2 <= count <= 2.0 * elapsed + 1
        # Parameters: list, set; the speed limit changes how fast the vehicle goes.
        gcs.m.mav.param_request_list_send(1, 1)
        names = {gcs.wait("PARAM_VALUE").param_id}
        while len(names) < len(sitl.autopilot.params.values):
            names.add(gcs.wait("PARAM_VALUE").param_id)
        assert {"MPC_XY_VEL_MAX", "NAV_ACC_RAD", "COM_OBL_RC_ACT", "NAV_DLL_ACT"} <= names
        gcs.m.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 3.0, M.MAV_PARAM_TYPE_REAL32)
        echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_VEL_MAX")
        assert echo.param_value == pytest.approx(3.0)
        gcs.m.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
        value = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OBL_RC_ACT")
        assert value.param_type == M.MAV_PARAM_TYPE_INT32
        assert int.from_bytes(np.float32(value.param_value).tobytes(), "little") == 5
        gcs.arm()
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 2505.0) == 0
        gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -4.5)
        assert gcs.set_mode("POSCTL") == M.MAV_RESULT_TEMPORARILY_REJECTED  # no RC
        for _ in range(5):
            send_velocity(gcs, M.MAV_FRAME_LOCAL_NED, 10.0, 0.0, 0.0)
        assert gcs.set_mode("OFFBOARD") == 0
        t_end = time.monotonic() + 0.8
        while time.monotonic() < t_end:
            send_velocity(gcs, M.MAV_FRAME_LOCAL_NED, 10.0, 0.0, 0.0)
            gcs.recv(0.02)
        speed = gcs.wait("LOCAL_POSITION_NED").vx
        # Within MPC_XY_VEL_MAX 3 m/s; PX4's velocity loop against drag reaches about 86 % of
        # it at first (measured on the real PX4 SITL), then creeps up.
        assert 2.0 < speed <= 3.05


# ======================================================================================
# Faults, garbage, collisions
# ======================================================================================
@pytest.mark.e2e  # 8 s of resends on a socket; the transfer's loss tests: test_link_mission
def test_mission_upload_survives_20_percent_loss_both_ways():
    faults = FaultSettings(loss=0.2, duplicate=0.05, reorder=0.05, latency_ms=20.0)
    items = mission_items("px4") * 4  # 20 items
    with session("px4", speedup=5.0, faults=faults, seed=3) as (sitl, gcs):
        gcs.wait("HEARTBEAT")
        assert gcs.upload(items, timeout=60) == M.MAV_MISSION_ACCEPTED
        stored = sitl.autopilot.missions.items()
        assert [(i.command, round(i.x * 1e7), round(i.y * 1e7), i.z) for i in stored] == \
            [(it[1], it[6], it[7], it[8]) for it in items]
        back = gcs.download(timeout=60)
        assert [(b.command, b.x, b.y, b.z) for b in back] == \
            [(it[1], it[6], it[7], it[8]) for it in items]


def test_signed_link_answers_signed_frames_only():
    key = bytes(range(32))
    with stub("ardupilot", speedup=10.0, signing_key=key) as sitl:
        signed = Gcs(client_url(sitl.bound_urls[0]), speedup=10.0, sysid=250)
        signed.m.setup_signing(key, sign_outgoing=True)
        plain = Gcs(client_url(sitl.bound_urls[0]), speedup=10.0, sysid=251)
        try:
            assert signed.command(M.MAV_CMD_REQUEST_MESSAGE,
                                  M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
            hb = signed.wait("HEARTBEAT")
            assert hb._signed  # pymavlink verified the stub's signature
            with pytest.raises(AssertionError):
                plain.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                              tries=1)  # unsigned: dropped, never answered
        finally:
            signed.close()
            plain.close()


def test_garbage_bytes_do_not_disturb_the_stub():
    rng = np.random.default_rng(0)
    with stub("px4", speedup=10.0) as sitl:
        host, port = sitl.bound_urls[0].removeprefix("udpin://").split(":")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            for size in (1, 3, 17, 280, 1500):
                raw.sendto(rng.integers(0, 256, size, dtype=np.uint8).tobytes(), (host, int(port)))
            raw.sendto(b"\xfd\x09\x00\x00\x00\xff\xbe\x00\x00", (host, int(port)))  # truncated
            raw.sendto(b"\xfe" * 300, (host, int(port)))
        gcs = Gcs(client_url(sitl.bound_urls[0]), speedup=10.0)
        try:
            gcs.m.write(rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
            assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
            gcs.wait("AUTOPILOT_VERSION")
        finally:
            gcs.close()


def test_collision_with_a_building_is_reported_and_ends_the_flight(tmp_path: Path):
    image = np.full((60, 80), 255, np.uint8)  # white: ground
    image[20:40, 40:60] = 0                   # a 30 m block: x 40..59 m, y 20..39 m
    write_png(tmp_path / "block.png", image)
    (tmp_path / "m.yaml").write_text(
        "map: {image: block.png, resolution_m: 1.0, max_height_m: 30.0}\n"
        "start: [20.0, 30.0, 10.0]\ngoal: [70.0, 30.0, 10.0]\n")
    with session("px4", speedup=10.0, mission=tmp_path / "m.yaml",
                 estimator_delay_s=0.5) as (sitl, gcs):
        assert sitl.position_enu == pytest.approx([20.0, 30.0, 0.0])
        gcs.wait("HEARTBEAT")
        gcs.arm()
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 2510.0) == 0
        gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -9.5)
        send_velocity(gcs, M.MAV_FRAME_LOCAL_NED, 0, 4.0, 0)
        assert gcs.set_mode("OFFBOARD") == 0
        deadline = time.monotonic() + 3
        while sitl.collisions == 0 and time.monotonic() < deadline:
            send_velocity(gcs, M.MAV_FRAME_LOCAL_NED, 0, 4.0, 0)  # east, into the block
            gcs.recv(0.02)
        text = gcs.first("STATUSTEXT", lambda m: "Collision" in m.text, timeout=2)
        assert text.severity == M.MAV_SEVERITY_CRITICAL
        gcs.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert sitl.collisions == 1 and not sitl.armed
        # Stopped at the wall (x 39.5), then fell to the ground.
        assert 39.0 < sitl.position_enu[0] < 39.6
        gcs.wait("LOCAL_POSITION_NED", lambda m: m.z > -0.01, timeout=5)
        assert sitl.collisions == 1


# ======================================================================================
# The real command line
# ======================================================================================
def launch(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "sitl_stub", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.startswith("sitl_stub ready: "), (line, proc.stderr.read() if proc.poll() else "")
    return proc, line


def stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("kind", ["udpout", "tcpin"])
def test_cli_subprocess_serves_and_stops_cleanly(tmp_path: Path, kind: str):
    port = free_port(socket.SOCK_STREAM if kind == "tcpin" else socket.SOCK_DGRAM)
    url = f"{kind}://127.0.0.1:{port}"
    gcs = Gcs(client_url(url), speedup=20.0) if kind == "udpout" else None
    proc, line = launch("--mavlink", url, "--flavor", "ardupilot", "--speedup", "20",
                        "--home=-0.9333,-78.6167,2800", "--log", str(tmp_path / "f.csv"),
                        "--estimator-delay", "0")
    try:
        assert f"{url} flavor=ardupilot sysid=1 speedup=20" in line
        gcs = gcs or Gcs(client_url(url), speedup=20.0)
        assert gcs.wait("HEARTBEAT").autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        gcs.request_streams(5, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
        pos = gcs.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0)
        assert (pos.lat, pos.lon) == (-9333000, -786167000) and pos.alt == 2800000
        gcs.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > 5000)
    finally:
        gcs.close()
        stop(proc)
    rows = [r.split(",") for r in (tmp_path / "f.csv").read_text().splitlines()]
    assert rows[0][:4] == ["t_s", "x_m", "y_m", "z_m"]
    times = [float(r[0]) for r in rows[1:]]
    # The GCS saw a position stamped after 5 s; the log's last row is the last 0.05 s step
    # written before the stop, which may be exactly the 5.0 s one.
    assert times[-1] >= 5.0 and np.allclose(np.diff(times), 0.05, atol=0.006)
    assert {r[rows[0].index("mode")] for r in rows[1:]} == {"STABILIZE"}


def test_cli_bad_input_is_one_line_and_nonzero():
    bad = subprocess.run([sys.executable, "-m", "sitl_stub", "--mavlink", "udp://nowhere"],
                         cwd=REPO, capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        url = f"udpin://127.0.0.1:{taken.getsockname()[1]}"
        busy = subprocess.run([sys.executable, "-m", "gcs_planner", "sitl", "--mavlink", url],
                              cwd=REPO, capture_output=True, text=True, timeout=30)
    finally:
        taken.close()
    assert busy.returncode == 4 and "cannot bind" in busy.stderr and "Traceback" not in busy.stderr
    missing = subprocess.run([sys.executable, "-m", "sitl_stub", "--mission", "/nonexistent.yaml"],
                             cwd=REPO, capture_output=True, text=True, timeout=30)
    assert missing.returncode == 2 and "cannot read mission file" in missing.stderr


def test_cli_sigint_also_exits_cleanly():
    proc, _ = launch("--mavlink", "udpin://127.0.0.1:0", "--speedup", "5")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "Traceback" not in err

