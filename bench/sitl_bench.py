"""How light the SITL stub is: CPU of the real `python -m sitl_stub` process, read from
/proc/PID/stat, while a ground station on UDP reads everything it streams.

1. Real time (speedup 1, physics 100 Hz), each flavor flying a mission with PX4-like
   telemetry (ArduPilot: the same rates requested), sampled over
   `--seconds` (default 20): target under 5 % of one core.
2. A 10-minute mission (three 232 m laps via DO_JUMP at 5 m/s, then land) at --speedup 20,
   and again at a higher speedup to show the margin: simulated flight time, wall time, the
   speedup actually achieved, and CPU. Target: 10 simulated minutes in under 30 s of wall time.

    .venv/bin/python bench/sitl_bench.py [--seconds 20] [--fast-speedup 60]
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink

REPO = Path(__file__).resolve().parents[1]
LAP_SIDE_M = 232.0
"""Three laps of this square at 5 m/s, plus takeoff and landing: about 600 simulated s."""
HOME = (-0.3142, -78.4437, 2500.0)
DECODED = {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
           mavlink.MAVLINK_MSG_ID_COMMAND_ACK, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
           mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT, mavlink.MAVLINK_MSG_ID_MISSION_ACK,
           mavlink.MAVLINK_MSG_ID_MISSION_CURRENT}
TELEMETRY_HZ = {  # what an ArduPilot ground station would ask for, roughly PX4's defaults
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 50, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 25,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 25, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 4, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 4,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
}


class Stub:
    """The stub as a subprocess on udpin, and a lean ground station on a UDP socket."""

    def __init__(self, flavor: str, speedup: float) -> None:
        self.speedup = speedup
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_stub", "--mavlink", "udpin://127.0.0.1:0",
             "--flavor", flavor, "--speedup", str(speedup), "--estimator-delay", "2"],
            cwd=REPO, stdout=subprocess.PIPE, text=True)
        ready = self.proc.stdout.readline()
        port = int(ready.split()[2].rsplit(":", 1)[1])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.connect(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.received = 0
        self.last: dict[str, object] = {}
        self._last_position = b""
        self._next_heartbeat = 0.0
        self.heartbeat()

    def cpu_s(self) -> float:
        with open(f"/proc/{self.proc.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def send(self, msg) -> None:
        self.sock.send(msg.pack(self.mav))

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, 0))
        self._next_heartbeat = time.monotonic() + 1.0 / self.speedup  # 1 Hz simulated

    def pump(self, seconds: float) -> list:
        """Read everything for a while (heartbeating); returns the messages that matter.

        Only the message ids a ground station acts on are decoded (the id is in the MAVLink 2
        header), so this client keeps up with the stub at high speedups; the latest
        GLOBAL_POSITION_INT is kept raw and decoded on demand."""
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if time.monotonic() >= self._next_heartbeat:
                self.heartbeat()
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, ConnectionRefusedError):
                continue
            self.received += 1
            msg_id = data[7] | data[8] << 8 | data[9] << 16 if data[:1] == b"\xfd" else -1
            if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                self._last_position = data
                continue
            if msg_id not in DECODED:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                self.last[msg.get_type()] = msg
                out.append(msg)
        return out

    def position(self):
        """The latest GLOBAL_POSITION_INT received."""
        return mavlink.MAVLink(None).parse_buffer(self._last_position)[0]

    def wait(self, kind: str, cond=lambda m: True, timeout: float = 20.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for msg in self.pump(0.05):
                if msg.get_type() == kind and cond(msg):
                    return msg
        raise RuntimeError(f"no {kind} within {timeout} s")

    def command(self, command: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(5):
            self.send(self.mav.command_long_encode(1, 1, command, 0, *p))
            try:
                return self.wait("COMMAND_ACK", lambda a: a.command == command, 1.0).result
            except RuntimeError:
                pass
        raise RuntimeError(f"no ACK for command {command}")

    def upload(self, items: list[tuple]) -> None:
        self.send(self.mav.mission_count_encode(1, 1, len(items), 0))
        end = time.monotonic() + 20.0
        while time.monotonic() < end:
            for m in self.pump(0.05):
                kind = m.get_type()
                if kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                    frame, cmd, p1, p2, x, y, z = items[m.seq]
                    self.send(self.mav.mission_item_int_encode(
                        1, 1, m.seq, frame, cmd, 0, 1, p1, p2, 0, math.nan, x, y, z))
                elif kind == "MISSION_ACK":
                    if m.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise RuntimeError(f"mission refused ({m.type})")
                    return
        raise RuntimeError("mission upload did not finish")

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)
        self.sock.close()


def lap_mission(side_m: float, laps: int, altitude_m: float) -> list[tuple]:
    def wp(x: float, y: float, command: int = mavlink.MAV_CMD_NAV_WAYPOINT) -> tuple:
        lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, *HOME)
        return (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0.0, 2.0,
                int(round(lat * 1e7)), int(round(lon * 1e7)), altitude_m)

    items = [wp(0, 0, mavlink.MAV_CMD_NAV_TAKEOFF),
             (mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, 5.0, 0, 0, 0.0)]
    first = len(items)
    items += [wp(side_m, 0), wp(side_m, side_m), wp(0, side_m), wp(0, 0)]
    items.append((mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_JUMP, float(first),
                  float(laps - 1), 0, 0, 0.0))
    items.append(wp(0, 0, mavlink.MAV_CMD_NAV_LAND))
    return items


def start_mission(stub: Stub, flavor: str, items: list[tuple]) -> None:
    """Upload and fly `items` the way each autopilot wants it."""
    if flavor == "px4":
        stub.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health
                  & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        stub.upload(items)
        stub.wait("MISSION_CURRENT", lambda m: m.total == len(items))
        if stub.command(mavlink.MAV_CMD_MISSION_START, 0, 0) != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError("MISSION_START refused")
        return
    stub.wait("HEARTBEAT")
    for msg_id, hz in TELEMETRY_HZ.items():  # ArduPilot streams nothing unasked
        stub.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
    stub.upload([(mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0.0)]
                + items)  # seq 0: the home placeholder
    guided = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)  # ArduPilot Copter GUIDED
    end = time.monotonic() + 30.0
    while stub.command(mavlink.MAV_CMD_DO_SET_MODE, *guided) != 0 or \
            stub.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0:
        if time.monotonic() > end:
            raise RuntimeError("could not arm in GUIDED")
        stub.pump(0.2)  # the position estimate is not ready yet
    stub.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20.0)
    stub.pump(1.0)
    while stub.position().relative_alt < 19000:
        stub.pump(0.1)
    if stub.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3):
        raise RuntimeError("AUTO refused")


def realtime_row(flavor: str, seconds: float) -> tuple:
    stub = Stub(flavor, 1.0)
    try:
        start_mission(stub, flavor, lap_mission(100.0, 5, 20.0))
        stub.pump(2.0)
        cpu0, n0, t0 = stub.cpu_s(), stub.received, time.monotonic()
        stub.pump(seconds)
        wall = time.monotonic() - t0
        return (f"{flavor}, real time, flying a mission", f"{wall:.0f} s", f"{wall:.0f} s",
                f"{100 * (stub.cpu_s() - cpu0) / wall:.1f} %",
                f"{(stub.received - n0) / wall:.0f}", "1.0x")
    finally:
        stub.close()


def flight_row(speedup: float) -> tuple:
    stub = Stub("px4", speedup)
    try:
        start_mission(stub, "px4", lap_mission(LAP_SIDE_M, 3, 20.0))
        cpu0, n0, t0 = stub.cpu_s(), stub.received, time.monotonic()
        boot0 = stub.position().time_boot_ms
        stub.wait("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        stub.wait("HEARTBEAT", lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                  timeout=3 * 700 / speedup + 30)
        wall = time.monotonic() - t0
        sim = (stub.position().time_boot_ms - boot0) / 1000.0
        return (f"px4, 10-min mission, speedup {speedup:g}", f"{wall:.1f} s", f"{sim:.0f} s",
                f"{100 * (stub.cpu_s() - cpu0) / wall:.1f} %",
                f"{(stub.received - n0) / wall:.0f}", f"{sim / wall:.1f}x")
    finally:
        stub.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="real-time sample length")
    parser.add_argument("--fast-speedup", type=float, default=60.0,
                        help="a second, higher speedup for the mission (0: skip)")
    args = parser.parse_args()
    rows = [realtime_row("px4", args.seconds), realtime_row("ardupilot", args.seconds),
            flight_row(20.0)]
    if args.fast_speedup > 0:
        rows.append(flight_row(args.fast_speedup))
    header = ("run", "wall", "simulated", "stub CPU (1 core)", "msgs/s to GCS", "achieved")
    rows = [r + ("",) * (len(header) - len(r)) for r in rows]
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    for r in [header, tuple("-" * w for w in widths), *rows]:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)))
    print("targets: real time under 5 % of a core; 10 simulated minutes in under 30 s "
          "at speedup 20")


if __name__ == "__main__":
    main()
