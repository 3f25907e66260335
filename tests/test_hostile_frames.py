"""Hostile and absurd frames (issue 11): what an intruder on the vehicle's link can and cannot do.

Without signing, the stub refuses the absurd (a MISSION_COUNT beyond its capacity, NaN or
absurd setpoints and parameter values), an abandoned upload times out and does not block the
next, garbage never makes its sender a peer (stub and the agent's udpin), and the agent warns
when another system commands the vehicle. With signing, nothing from the intruder is obeyed
and a flight meets its usual figures (e2e over real UDP, the intruder on the same port).
"""

from __future__ import annotations

import asyncio
import os
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from helpers import MISSIONS
from helpers.hostile import PARAM, HostileSender, hostile_messages
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs_planner.link import (
    MavlinkConnection,
    MissionItem,
    MissionTransferError,
    arm,
    set_mode,
    start_mission,
    upload_mission,
)
from gcs_planner.link.clock import VehicleClock, run_virtual
from gcs_planner.link.transport import MemoryTransport
from gcs_planner.link.watch import ForeignCommandWatch
from sitl_stub import Sitl, SitlConfig
from sitl_stub.mission import CAPACITY

pytestmark = pytest.mark.timeout(120)
def _frames(data: list[bytes]) -> list[Any]:
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for chunk in data:
        out += [m for m in parser.parse_buffer(chunk) or [] if m.get_type() != "BAD_DATA"]
    return out


async def _memory_pair(config: SitlConfig) -> tuple[Sitl, MavlinkConnection, Callable, list]:
    """A stub, our connection to it in memory, and an intruder's memory link into it (its
    input, and the list of frames the stub sent it)."""
    sitl = Sitl(config)
    transport = MemoryTransport(name="sitl")
    transport.to_peer = sitl.attach_memory_link(transport.feed)
    heard: list[bytes] = []
    intruder = sitl.attach_memory_link(heard.append, name="intruder")
    conn = MavlinkConnection(transport=transport, clock=VehicleClock(config.speedup))
    return sitl, conn, intruder, heard


# --- without signing: the absurd is refused --------------------------------------------------

@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_unsigned_absurd_frames_are_refused_and_the_mission_stays(flavor: str) -> None:
    items = [MissionItem(seq=i, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                         command=M.MAV_CMD_NAV_WAYPOINT, x=int((-0.31 + 1e-4 * i) * 1e7),
                         y=int(-78.44 * 1e7), z=10.0) for i in range(4)]

    async def scenario() -> dict:
        sitl, conn, intruder, heard = await _memory_pair(
            SitlConfig(urls=(), flavor=flavor, speedup=10.0))
        codec = M.MAVLink(None, 66, 1)
        async with sitl, conn:
            await conn.wait_heartbeat(5)
            await upload_mission(conn, items)
            stored = list(sitl.autopilot.missions.items())
            param_before = sitl.autopilot.params[PARAM[flavor]]
            for msg in hostile_messages(1, flavor)[1:7]:  # the absurd ones
                intruder(msg.pack(codec))
            too_big = M.MAVLink_mission_count_message(1, 1, CAPACITY + 1, 0)
            intruder(too_big.pack(codec))
            out_of_range = M.MAVLink_param_set_message(1, 1, PARAM[flavor].encode(), 1e9,
                                                       M.MAV_PARAM_TYPE_REAL32)
            intruder(out_of_range.pack(codec))
            await asyncio.sleep(0.5)
            replies = _frames(heard)
            # Our own upload right after: not blocked by the refused COUNTs.
            await upload_mission(conn, items)
            return {
                "acks": [m.type for m in replies if m.get_type() == "MISSION_ACK"],
                "requests": [m for m in replies if m.get_type().startswith("MISSION_REQUEST")],
                "param_echo": [m.param_value for m in replies if m.get_type() == "PARAM_VALUE"
                               and m.param_id == PARAM[flavor]],
                "param": (param_before, sitl.autopilot.params[PARAM[flavor]]),
                "stored_same": list(sitl.autopilot.missions.items()) == stored,
                "refused_setpoints": sitl.autopilot.handlers.refused_setpoints,
                "position": sitl.position_enu,
            }

    r = run_virtual(scenario())
    assert r["acks"] == [M.MAV_MISSION_NO_SPACE] * 2 and not r["requests"]
    before, after = r["param"]
    assert before == after and len(r["param_echo"]) == 3, r["param_echo"]
    assert all(np.float32(v) == np.float32(before) for v in r["param_echo"])
    assert r["stored_same"]
    if flavor == "px4":  # PX4 takes setpoints in any mode; ArduPilot outside GUIDED ignores them
        assert r["refused_setpoints"] == 3
    assert np.all(np.isfinite(r["position"]))


def test_an_abandoned_upload_times_out_and_a_new_count_restarts_it() -> None:
    items = [MissionItem(seq=i, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                         command=M.MAV_CMD_NAV_WAYPOINT, x=int(-0.31e7) + i, y=int(-78.44e7),
                         z=10.0) for i in range(3)]

    async def scenario() -> dict:
        sitl, conn, intruder, heard = await _memory_pair(
            SitlConfig(urls=(), flavor="px4", speedup=10.0))
        other = M.MAVLink(None, 66, 1)
        async with sitl, conn:
            await conn.wait_heartbeat(5)
            loop = asyncio.get_running_loop()
            intruder(M.MAVLink_mission_count_message(1, 1, 5, 0).pack(other))  # then silence
            started = loop.time()
            with pytest.raises(MissionTransferError, match="DENIED"):
                await upload_mission(conn, items)  # one transfer at a time
            while sitl.autopilot.missions.uploading:
                await asyncio.sleep(0.05)
            abandoned_after = (loop.time() - started) * sitl.config.speedup
            cancelled = [m for m in _frames(heard) if m.get_type() == "MISSION_ACK"]
            await upload_mission(conn, items)  # now free
            ok = len(sitl.autopilot.missions.items()) == 3
            # The same sender's new COUNT restarts its transfer from seq 0.
            heard.clear()
            intruder(M.MAVLink_mission_count_message(1, 1, 5, 0).pack(other))
            await asyncio.sleep(0.05)
            item = M.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0,
                                                      int(-0.31e7), int(-78.44e7), 5.0, 0)
            intruder(item.pack(other))
            await asyncio.sleep(0.05)
            intruder(M.MAVLink_mission_count_message(1, 1, 2, 0).pack(other))
            await asyncio.sleep(0.05)
            requested = [m.seq for m in _frames(heard) if m.get_type().startswith(
                "MISSION_REQUEST")]
            return {"abandoned_after": abandoned_after, "cancelled": cancelled, "ok": ok,
                    "requested": requested}

    r = run_virtual(scenario())
    assert 8.0 <= r["abandoned_after"] <= 10.0, r  # 1.5 s x (5 retries + 1), MAVLink guide
    assert [m.type for m in r["cancelled"]] == [M.MAV_MISSION_OPERATION_CANCELLED]
    assert r["ok"]
    assert r["requested"][:3] == [0, 1, 0], r["requested"]


def test_the_agent_warns_when_another_system_commands_the_vehicle() -> None:
    async def scenario() -> tuple[list[str], str]:
        sitl, conn, intruder, _ = await _memory_pair(
            SitlConfig(urls=(), flavor="px4", speedup=10.0, estimator_delay_s=1.0))
        other = M.MAVLink(None, 66, 1)
        warnings: list[str] = []
        async with sitl, conn:
            await conn.wait_heartbeat(5)
            watch = ForeignCommandWatch(conn, warnings.append)
            await asyncio.sleep(0.5)
            intruder(hostile_messages(1, "px4")[0].pack(other))  # force-arm, not ours
            await asyncio.sleep(0.5)
            armed_by_intruder = list(warnings)
            intruder(M.MAVLink_command_long_message(
                1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0).pack(other))
            await asyncio.sleep(0.5)
            await arm(conn)
            await set_mode(conn, "hold")  # ours: no warning
            quiet = list(warnings)
            # Past the grace after our last command (3 vehicle s), before PX4's auto-disarm
            # on the ground (COM_DISARM_PRFLT, 10 s).
            await asyncio.sleep(0.4)
            intruder(hostile_messages(1, "px4")[7].pack(other))  # DO_SET_MODE land
            await asyncio.sleep(0.2)
            watch.close()
            return armed_by_intruder, quiet, warnings, sitl.mode

    armed_by_intruder, quiet, warnings, mode = run_virtual(scenario())
    # PX4 acknowledges on every link: the intruder's ARM is seen, then the arming itself.
    assert armed_by_intruder == [
        "another ground station, system 66, commands this vehicle: the vehicle acknowledged "
        "its MAV_CMD_COMPONENT_ARM_DISARM (result 0)",
        "another ground station, system 66, commands this vehicle: the vehicle armed without "
        "a command from us"]
    assert quiet == armed_by_intruder  # our own arming and mode change raised nothing
    assert mode == "AUTO.LAND"  # without signing the intruder's command is obeyed ...
    assert "left AUTO.LOITER for AUTO.LAND without a command from us" in warnings[-1]  # ... seen


def test_the_agent_warns_when_another_system_takes_the_vehicle_out_of_its_mission() -> None:
    items = [MissionItem(seq=0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                         command=M.MAV_CMD_NAV_TAKEOFF, z=10.0)] + \
        [MissionItem(seq=i, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     command=M.MAV_CMD_NAV_WAYPOINT, x=int(-0.3142e7) + 3000 * i,
                     y=int(-78.4437e7), z=10.0) for i in range(1, 4)]

    async def scenario() -> tuple[list[str], list[str], str]:
        sitl, conn, intruder, _ = await _memory_pair(SitlConfig(
            urls=(), flavor="px4", speedup=10.0, estimator_delay_s=1.0,
            home=(-0.3142, -78.4437, 2500.0)))
        warnings: list[str] = []
        async with sitl, conn:
            await conn.wait_heartbeat(5)
            ForeignCommandWatch(conn, warnings.append)
            await upload_mission(conn, items)
            await start_mission(conn)  # arms and flies: ours, no warning
            await asyncio.sleep(1.0)
            quiet = list(warnings)
            hold = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                                  M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3,
                                                  0, 0, 0, 0)
            intruder(hold.pack(M.MAVLink(None, 66, 1)))
            await asyncio.sleep(0.3)
            return quiet, warnings, sitl.mode

    quiet, warnings, mode = run_virtual(scenario())
    assert quiet == [] and mode == "AUTO.LOITER"
    assert len(warnings) == 2 and "system 66, commands this vehicle" in warnings[0] and \
        "DO_SET_MODE" in warnings[0]  # the ack PX4 sends on every link
    assert "left AUTO.MISSION for AUTO.LOITER" in warnings[1]


# --- garbage never makes its sender a peer ---------------------------------------------------

def _garbage(rng: np.random.Generator, valid: bytes) -> list[bytes]:
    """Random bytes, truncated and bit-flipped copies of a valid frame (none with a good CRC)."""
    out = [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes()
           for n in rng.integers(1, 300, 60)]
    out += [valid[:n] for n in range(1, len(valid))]
    for _ in range(60):
        flipped = bytearray(valid)
        bit = int(rng.integers(0, len(valid) * 8))
        flipped[bit // 8] ^= 1 << (bit % 8)
        out.append(bytes(flipped))
    return out


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


def _drain(sock: socket.socket) -> int:
    count = 0
    while True:
        try:
            sock.recv(65536)
        except BlockingIOError:
            return count
        count += 1


def test_garbage_never_makes_its_sender_a_peer_of_the_stub() -> None:
    rng = np.random.default_rng(11)
    valid = bytes(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(M.MAVLink(None, 255, 190)))

    async def scenario() -> tuple[list, int, int]:
        sitl = Sitl(SitlConfig(urls=("udpin://127.0.0.1:0",), flavor="px4", speedup=10.0))
        async with sitl:
            port = int(sitl.bound_urls[0].rsplit(":", 1)[1])
            junk, gcs = _udp_socket(), _udp_socket()
            for chunk in _garbage(rng, valid):
                junk.sendto(chunk, ("127.0.0.1", port))
            await asyncio.sleep(0.5)
            peers = list(sitl.endpoints[0].peers)
            gcs.sendto(valid, ("127.0.0.1", port))  # a valid frame: now a peer
            await asyncio.sleep(0.3)
            heard = _drain(junk), _drain(gcs)
            junk.close()
            gcs.close()
            return peers, *heard

    peers, junk_heard, gcs_heard = asyncio.run(scenario())
    assert peers == [] and junk_heard == 0
    assert gcs_heard > 0


def test_garbage_and_other_systems_never_take_the_vehicles_place_on_our_udpin() -> None:
    rng = np.random.default_rng(12)
    autopilot = M.MAVLink(None, 1, 1)
    beat = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)

    async def scenario() -> dict:
        async with MavlinkConnection("udpin://127.0.0.1:0", heartbeat_interval_s=100) as conn:
            port = conn.local_address[1]
            vehicle, junk = _udp_socket(), _udp_socket()
            vehicle.sendto(beat.pack(autopilot), ("127.0.0.1", port))
            await conn.wait_heartbeat(5)
            garbage = _garbage(rng, bytes(beat.pack(autopilot)))
            stranger = bytes(beat.pack(M.MAVLink(None, 66, 1)))  # valid, another system
            for chunk in (*garbage, stranger):
                junk.sendto(chunk, ("127.0.0.1", port))
            while conn.stats["received"] < 2 or "HEARTBEAT" not in conn.received_types:
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.3)  # all of it read
            received = conn.stats
            conn.send(M.MAVLink_param_request_list_message(1, 1))
            await asyncio.sleep(0.2)
            heard = {"junk": _drain(junk), "vehicle": _drain(vehicle), "stats": received}
            vehicle.close()
            junk.close()
            return heard

    r = asyncio.run(scenario())
    assert r["stats"]["skipped_bytes"] > 0 and r["stats"]["received"] == 2  # ours + system 66
    assert r["junk"] == 0 and r["vehicle"] >= 1, r


# --- with signing: a flight over real UDP with an intruder on the same port ------------------

class Intruder(threading.Thread):
    """Sends the hostile frames, unsigned and wrongly signed (with our ids and its own), to the
    vehicle's UDP port every `period_s` until stopped; counts what comes back to it."""

    def __init__(self, port: int, flavor: str, key: bytes | None, period_s: float = 0.05) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(period_s)
        self.address = self.sock.getsockname()
        self.sender = HostileSender(lambda f: self.sock.sendto(f, ("127.0.0.1", port)), 1,
                                    flavor)
        self.codecs = [M.MAVLink(None, 255, 190), M.MAVLink(None, 66, 1)]
        if key is not None:
            for system, component in ((255, 190), (66, 1)):
                codec = M.MAVLink(None, system, component)
                codec.signing.secret_key, codec.signing.sign_outgoing = key, True
                codec.signing.timestamp = int((time.time() - 1420070400) * 1e5)
                self.codecs.append(codec)
        self.sent = 0
        self.replies = 0
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            for codec in self.codecs:
                self.sent += self.sender.send_all(codec)
            try:
                while self.sock.recv(65536):
                    self.replies += 1
            except (TimeoutError, OSError):
                pass

    def close(self) -> None:
        self.stop.set()
        self.join(5)
        self.sock.close()


def _fly_with_intruder(tmp_path, signed: bool, broker: Any = None) -> dict:
    """`gcs-planner fly` (the real CLI, its own process) to a stub in this process over UDP;
    the intruder starts once the path is being followed."""
    import json
    import subprocess
    import sys

    from helpers import REPO
    from helpers.flight import Watcher

    from sitl_stub import ThreadedSitl

    key = os.urandom(32)
    key_file = tmp_path / "key"
    key_file.write_text(key.hex())
    key_file.chmod(0o600)
    mission = MISSIONS / "env3.yaml"
    config = SitlConfig(urls=("udpin://127.0.0.1:0",), flavor="px4", speedup=10.0,
                        mission=mission, signing_key=key if signed else None)
    watcher = None if broker is None else Watcher(broker.port)
    with ThreadedSitl(config) as sitl:
        port = int(sitl.bound_urls[0].rsplit(":", 1)[1])
        intruder = Intruder(port, "px4", os.urandom(32) if signed else None)
        args = [sys.executable, "-m", "gcs_planner", "fly", "--mission", str(mission),
                "--connect", f"udpout://127.0.0.1:{port}", "--speedup", "10",
                "--report", str(tmp_path / "report")]
        args += ["--signing-key-file", str(key_file)] if signed else []
        args += ["--mqtt", broker.url] if broker is not None else []
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, cwd=REPO)
        lines = []
        try:
            for line in proc.stdout:
                lines.append(line.rstrip())
                if "following the path" in line and not intruder.is_alive():
                    time.sleep(1.0)  # mid-flight, well after our last command
                    intruder.start()
            proc.wait(timeout=240)
        finally:
            if proc.poll() is None:
                proc.kill()
            intruder.close()
        report_file = tmp_path / "report" / "report.json"
        statuses = [] if watcher is None else watcher.on("status")
        if watcher is not None:
            watcher.close()
        return {"code": proc.returncode, "lines": lines, "sent": intruder.sent,
                "report": json.loads(report_file.read_text()) if report_file.exists() else None,
                "status_errors": [s.get("error") for s in statuses if s.get("error")],
                "replies": intruder.replies, "rejected": sitl.rejected_frames,
                "obeyed": sitl.endpoints[0].accepted[intruder.address],
                "announced": [s.text for s in sitl.autopilot.statustexts if "rejected" in s.text]}


@pytest.mark.e2e
def test_signed_flight_with_an_intruder_on_its_port_changes_nothing(tmp_path) -> None:
    r = _fly_with_intruder(tmp_path, signed=True)
    report = r["report"]
    assert r["code"] == 0, r["lines"][-5:]
    assert report["reached_goal"] and report["collisions"] == 0
    assert report["max_cross_track_m"] <= 1.0 and report["goal_error_m"] <= 1.0
    assert report["traverse_time_s"] <= 1.15 * report["planned_duration_s"]
    print(f"\nsigned: hostile frames sent {r['sent']}, obeyed {r['obeyed']}, "
          f"rejected {r['rejected']}, replies to the intruder {r['replies']}")
    assert r["sent"] > 100 and r["obeyed"] == 0 and r["replies"] == 0
    assert r["rejected"] == r["sent"]
    assert r["announced"]
    assert not any("WARNING" in line for line in r["lines"])


@pytest.mark.e2e
def test_unsigned_flight_with_an_intruder_is_disturbed_and_says_so(tmp_path, broker) -> None:
    """The reason for signing: without it the intruder's plausible commands are obeyed (here
    its DO_SET_MODE lands the vehicle); the absurd ones are refused, and the agent warns on
    stdout and in its MQTT status."""
    r = _fly_with_intruder(tmp_path, signed=False, broker=broker)
    print(f"\nunsigned: hostile frames sent {r['sent']}, handled {r['obeyed']}, "
          f"replies to the intruder {r['replies']}")
    assert r["code"] == 5 and r["obeyed"] == r["sent"] and r["replies"] > 0
    assert any("WARNING: the vehicle left OFFBOARD for AUTO.LAND" in line for line in r["lines"])
    assert any(e.startswith("warning: the vehicle left OFFBOARD") for e in r["status_errors"])
