"""MAVLink 2 signing end to end: the key file (private, hex or raw, refused with exit 2
otherwise; never on a command line or in a mission file), and a signed link on which an
intruder without the key changes nothing.

Fast tier: key files, the command lines, and the stub with a signed ground station and an
intruder in memory on virtual time. The whole signed flight over real UDP with an intruder on
the same port is in tests/test_hostile_frames.py (e2e).
"""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path

import pytest
from helpers import MISSIONS
from helpers.hostile import HostileSender, hostile_messages
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs_planner import cli
from gcs_planner.errors import MissionError
from gcs_planner.link import (
    MavlinkConnection,
    command_long,
    download_mission,
    get_param,
    upload_mission,
)
from gcs_planner.link.clock import run_virtual
from gcs_planner.link.connection import read_signing_key
from gcs_planner.link.mission import MissionItem
from gcs_planner.link.transport import MemoryTransport
from gcs_planner.mission import load_mission
from sitl_stub import Sitl, SitlConfig, SitlError
from sitl_stub import cli as stub_cli
from sitl_stub.transport import SIGNING_EPOCH_S, read_key_file

pytestmark = pytest.mark.timeout(120)
KEY = bytes(range(100, 132))


def key_file(tmp_path: Path, content: bytes, mode: int = 0o600, name: str = "key") -> Path:
    path = tmp_path / name
    path.write_bytes(content)
    path.chmod(mode)
    return path


@pytest.mark.parametrize("content", [KEY, KEY.hex().encode(), KEY.hex().upper().encode() + b"\n",
                                     b"  " + KEY.hex().encode() + b"\r\n"])
def test_a_private_key_file_holds_hex_or_raw_bytes(tmp_path: Path, content: bytes) -> None:
    path = key_file(tmp_path, content)
    assert read_signing_key(path) == KEY
    assert read_key_file(path) == KEY


@pytest.mark.parametrize("case, why", [
    ("group", "group or others may read it (mode 640); make it private: chmod 600"),
    ("other", "group or others may read it (mode 604)"),
    ("missing", "No such file or directory"),
    ("directory", "not a regular file"),
    ("short", "expected 64 hex digits or 32 raw bytes"),
    ("not hex", "expected 64 hex digits or 32 raw bytes"),
    ("empty", "expected 64 hex digits or 32 raw bytes"),
])
def test_a_key_file_is_refused_unless_private_and_well_formed(tmp_path: Path, case: str,
                                                              why: str) -> None:
    secret = KEY.hex()
    path = {
        "group": lambda: key_file(tmp_path, secret.encode(), 0o640),
        "other": lambda: key_file(tmp_path, secret.encode(), 0o604),
        "missing": lambda: tmp_path / "nowhere",
        "directory": lambda: tmp_path,
        "short": lambda: key_file(tmp_path, secret[:62].encode()),
        "not hex": lambda: key_file(tmp_path, ("zz" + secret[2:]).encode()),
        "empty": lambda: key_file(tmp_path, b""),
    }[case]()
    for read, error in ((read_signing_key, MissionError), (read_key_file, SitlError)):
        with pytest.raises(error) as info:
            read(path)
        message = str(info.value)
        assert why in message and "\n" not in message and secret[8:40] not in message
        assert getattr(info.value, "exit_code", 2) == 2


def test_command_lines_take_a_key_file_never_a_key(tmp_path: Path, capsys) -> None:
    shared = key_file(tmp_path, KEY.hex().encode(), 0o644)
    mission = str(MISSIONS / "env3.yaml")
    assert cli.main(["fly", "--mission", mission, "--signing-key-file", str(shared)]) == 2
    assert stub_cli.main(["--signing-key-file", str(shared)]) == 2
    assert cli.main(["sitl", "--signing-key-file", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all("signing key file" in line for line in err), err
    assert "gcs-planner fly: error:" in err[0] and "chmod 600" in err[0]
    # A key on the command line (--signing-key abbreviates --signing-key-file) is refused
    # without being repeated.
    assert stub_cli.main(["--signing-key", KEY.hex()]) == 2
    assert cli.main(["fly", "--mission", mission, "--signing-key-file", KEY.hex()]) == 2
    err = capsys.readouterr().err
    assert err.count("that is a key, not a file name") == 2 and KEY.hex() not in err


def test_a_mission_names_a_key_file_relative_to_itself_never_a_key(tmp_path: Path) -> None:
    text = (MISSIONS / "env3.yaml").read_text().replace("image: env3.png",
                                                        f"image: {MISSIONS / 'env3.png'}")
    assert f"image: {MISSIONS / 'env3.png'}" in text
    with_file = tmp_path / "signed.yaml"
    with_file.write_text(text + "\nlink:\n  signing_key_file: keys/uav1\n"
                         if "\nlink:" not in text else
                         text.replace("\nlink:\n", "\nlink:\n  signing_key_file: keys/uav1\n"))
    assert load_mission(with_file).link.signing_key_file == tmp_path / "keys" / "uav1"
    in_clear = tmp_path / "clear.yaml"
    in_clear.write_text(text.replace("\nlink:\n", f"\nlink:\n  signing_key_hex: {KEY.hex()}\n"))
    with pytest.raises(MissionError) as info:
        load_mission(in_clear)
    assert KEY.hex() not in str(info.value)
    mavsdk = tmp_path / "mavsdk.yaml"
    mavsdk.write_text(text.replace("\nlink:\n",
                                   "\nlink:\n  backend: mavsdk\n  signing_key_file: k\n"))
    with pytest.raises(MissionError, match="signing needs backend pymavlink"):
        load_mission(mavsdk)


def _signed_codec(key: bytes, system: int = 255, component: int = 190) -> M.MAVLink:
    codec = M.MAVLink(None, srcSystem=system, srcComponent=component)
    codec.signing.secret_key = key
    codec.signing.sign_outgoing = True
    codec.signing.timestamp = int((time.time() - SIGNING_EPOCH_S) * 1e5)
    return codec


def test_signed_stub_obeys_nothing_from_an_intruder_and_the_owner_still_flies_it() -> None:
    """Unsigned, wrongly signed, spoofing our ids, a forged far-future timestamp (which made
    pymavlink take every later genuine frame of our stream for a replay) and replays of our
    own frames: none is obeyed, each is counted and announced; afterwards the key holder's
    mission, parameter and command exchanges work."""
    mission = [MissionItem(seq=i, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                           command=M.MAV_CMD_NAV_WAYPOINT, x=int((-0.31 + 1e-4 * i) * 1e7),
                           y=int(-78.44 * 1e7), z=10.0) for i in range(4)]

    async def scenario() -> dict:
        sitl = Sitl(SitlConfig(urls=(), flavor="px4", speedup=10.0, signing_key=KEY))
        transport = MemoryTransport(name="sitl")
        ours: list[bytes] = []
        to_stub = sitl.attach_memory_link(transport.feed)
        transport.to_peer = lambda frame: (ours.append(frame), to_stub(frame))
        heard: list[bytes] = []
        intruder = sitl.attach_memory_link(heard.append, name="intruder")
        async with sitl, MavlinkConnection(transport=transport, signing_key=KEY) as conn:
            await conn.wait_heartbeat(5)
            await upload_mission(conn, mission)
            params_before = dict(sitl.autopilot.params.values)
            mode_before, stored = sitl.mode, list(sitl.autopilot.missions.items())
            sender = HostileSender(intruder, sitl.config.system_id, "px4")
            sent = 0
            forged = _signed_codec(os.urandom(32))
            forged.signing.timestamp = (1 << 48) - 10  # far future, on our stream 255/190/0
            for codec in (M.MAVLink(None, 255, 190), M.MAVLink(None, 66, 1),
                          _signed_codec(os.urandom(32)), _signed_codec(os.urandom(32), 66, 1),
                          forged):
                sent += sender.send_all(codec)
            replayed = list(ours)
            for frame in replayed:  # accepted once from us: replays are refused
                intruder(frame)
            sent += len(replayed)
            await asyncio.sleep(1.0)
            replies = [m.get_type() for m in M.MAVLink(None).parse_buffer(b"".join(heard)) or []]
            after = {
                "armed": sitl.armed, "mode": sitl.mode, "mode_before": mode_before,
                "params_changed": {k for k, v in sitl.autopilot.params.values.items()
                                   if params_before[k] != v},
                "stored_same": list(sitl.autopilot.missions.items()) == stored,
                "uploading": sitl.autopilot.missions.uploading,
                "rejected": sitl.rejected_frames, "sent": sent,
                "refused_setpoints": sitl.autopilot.handlers.refused_setpoints,
                "answers": [k for k in replies if k in ("COMMAND_ACK", "MISSION_ACK",
                                                        "MISSION_REQUEST_INT",
                                                        "MISSION_REQUEST")],
                "intruder_accepted": sitl.endpoints[1].accepted["memory"],
                "announced": [t for _, _, t in conn.statustexts if "rejected" in t],
            }
            # The key holder: mission, parameter and command exchanges all work.
            after["readback_ok"] = len(await download_mission(conn)) == len(mission)
            value, _ = await get_param(conn, "MPC_XY_VEL_MAX")
            after["param_ok"] = value == params_before["MPC_XY_VEL_MAX"]
            ack = await command_long(conn, M.MAV_CMD_REQUEST_MESSAGE,
                                     M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            after["command_ok"] = ack.result == M.MAV_RESULT_ACCEPTED
            return after

    r = run_virtual(scenario())
    assert r["sent"] >= 5 * len(hostile_messages(1, "px4")) + 5, r
    assert not r["armed"] and r["mode"] == r["mode_before"] and not r["params_changed"]
    assert r["stored_same"] and not r["uploading"] and r["refused_setpoints"] == 0
    assert r["intruder_accepted"] == 0 and r["answers"] == []
    assert r["rejected"] == r["sent"], r
    assert r["announced"], "the stub announces rejected frames (STATUSTEXT)"
    assert r["readback_ok"] and r["param_ok"] and r["command_ok"]


@pytest.mark.e2e
def test_fly_signed_on_the_built_in_sitl_child_process(tmp_path: Path) -> None:
    """`fly --signing-key-file` hands the same file to the built-in SITL (a child process over
    UDP): the flight succeeds only if both sides sign with the one key."""
    import subprocess
    import sys

    from helpers import REPO

    key = key_file(tmp_path, os.urandom(32))  # raw bytes this time
    proc = subprocess.run(
        [sys.executable, "-m", "gcs_planner", "fly", "--mission", str(MISSIONS / "env3.yaml"),
         "--speedup", "10", "--signing-key-file", str(key)],
        capture_output=True, text=True, cwd=REPO, timeout=240)
    assert proc.returncode == 0, proc.stdout[-800:] + proc.stderr[-800:]
    assert "goal reached, 0 collisions" in proc.stdout
